//! FAST-9/16 corner detection with OpenCV's score and non-maximum suppression, run by RIFT2
//! (Li et al.) on the uint8 phase-congruency map.
//!
//! Input: a row-major `H × W` u8 map. Output: corners `(x, y, score)` in row-major order, with
//! `score` = the largest threshold at which the pixel is still a corner (OpenCV's
//! `cornerScore<16>`). Candidates lie at rows `3..H−3` and columns `3..W−3` (exclusive ends).

use rayon::prelude::*;

/// Circle of 16 pixels at radius 3, as `(dx, dy)` in circular order (OpenCV's `offsets16`).
pub const CIRCLE: [(isize, isize); 16] = [
    (0, 3),
    (1, 3),
    (2, 2),
    (3, 1),
    (3, 0),
    (3, -1),
    (2, -2),
    (1, -3),
    (0, -3),
    (-1, -3),
    (-2, -2),
    (-3, -1),
    (-3, 0),
    (-3, 1),
    (-2, 2),
    (-1, 3),
];

/// A FAST corner: integer pixel position and score.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct FastCorner {
    /// Column.
    pub x: usize,
    /// Row.
    pub y: usize,
    /// Corner score (≥ the threshold for every returned corner).
    pub score: i32,
}

/// `(max over arcs of min d, max over arcs of min −d)`: the largest `min` over 9 contiguous
/// circle pixels (circularly) of the darker and of the brighter differences, i.e. how far the
/// most uniform arc sits on either side of the centre. The windowed minima and maxima are built by doubling
/// (2, 4, 8, then 9 wide) over the circle unrolled twice, which the compiler vectorises.
fn best_arcs(d: &[i32; 16]) -> (i32, i32) {
    let mut dd = [0i32; 32];
    dd[..16].copy_from_slice(d);
    dd[16..].copy_from_slice(d);
    let mut mn2 = [0i32; 24];
    let mut mx2 = [0i32; 24];
    for i in 0..24 {
        mn2[i] = dd[i].min(dd[i + 1]);
        mx2[i] = dd[i].max(dd[i + 1]);
    }
    let mut mn4 = [0i32; 20];
    let mut mx4 = [0i32; 20];
    for i in 0..20 {
        mn4[i] = mn2[i].min(mn2[i + 2]);
        mx4[i] = mx2[i].max(mx2[i + 2]);
    }
    let mut dark = i32::MIN;
    let mut bright = i32::MIN;
    for i in 0..16 {
        let mn9 = mn4[i].min(mn4[i + 4]).min(dd[i + 8]);
        let mx9 = mx4[i].max(mx4[i + 4]).max(dd[i + 8]);
        dark = dark.max(mn9);
        bright = bright.max(-mx9);
    }
    (dark, bright)
}

/// Score of the pixel at `(x, y)`: `max over arcs of min |I_q − I_p| (one sign) − 1`; a pixel
/// is a corner at threshold `t` exactly when this is `≥ t`.
fn corner_score(map: &[u8], w: usize, x: usize, y: usize) -> i32 {
    let centre = i32::from(map[y * w + x]);
    let mut darker = [0i32; 16];
    for (k, &(dx, dy)) in CIRCLE.iter().enumerate() {
        let q = ((y as isize + dy) as usize) * w + (x as isize + dx) as usize;
        darker[k] = centre - i32::from(map[q]);
    }
    let (dark, bright) = best_arcs(&darker);
    dark.max(bright) - 1
}

/// Sub-pixel offset `(dx, dy)` of the corner at `(x, y)`: the peak of the quadratic through the
/// FAST scores of its 3×3 neighbourhood. `(0, 0)` where the fit has no maximum, moves by more
/// than half a pixel, or the neighbourhood's circles leave the map.
pub fn subpixel_offset(map: &[u8], w: usize, h: usize, x: usize, y: usize) -> (f64, f64) {
    if x < 4 || y < 4 || x + 4 >= w || y + 4 >= h {
        return (0.0, 0.0);
    }
    let s = |dx: isize, dy: isize| {
        let (px, py) = ((x as isize + dx) as usize, (y as isize + dy) as usize);
        f64::from(corner_score(map, w, px, py))
    };
    let c = s(0, 0);
    let (gx, gy) = ((s(1, 0) - s(-1, 0)) / 2.0, (s(0, 1) - s(0, -1)) / 2.0);
    let dxx = s(1, 0) + s(-1, 0) - 2.0 * c;
    let dyy = s(0, 1) + s(0, -1) - 2.0 * c;
    let dxy = (s(1, 1) - s(1, -1) - s(-1, 1) + s(-1, -1)) / 4.0;
    let det = dxx * dyy - dxy * dxy;
    if dxx >= 0.0 || det <= 0.0 {
        return (0.0, 0.0);
    }
    let ox = -(dyy * gx - dxy * gy) / det;
    let oy = -(dxx * gy - dxy * gx) / det;
    if ox.abs() > 0.5 || oy.abs() > 0.5 {
        (0.0, 0.0)
    } else {
        (ox, oy)
    }
}

/// A quick rejection used by OpenCV too: a 9-arc must contain one of each opposite pair
/// among the 4 compass pixels, so at least 2 adjacent compass pixels must pass.
fn may_be_corner(map: &[u8], w: usize, x: usize, y: usize, t: i32) -> bool {
    let c = i32::from(map[y * w + x]);
    let at = |k: usize| {
        let (dx, dy) = CIRCLE[k];
        i32::from(map[((y as isize + dy) as usize) * w + (x as isize + dx) as usize])
    };
    let v = [at(0), at(4), at(8), at(12)];
    let bright = v.iter().filter(|&&q| q > c + t).count();
    let dark = v.iter().filter(|&&q| q < c - t).count();
    bright >= 2 || dark >= 2
}

/// Scores of every pixel (0 where not a corner at threshold `t`), row-major `H × W`; rows in
/// parallel, 32 pixels at a time where the CPU has AVX-512 BW.
pub fn score_map(map: &[u8], w: usize, h: usize, t: u8) -> Vec<i32> {
    score_map_with(map, w, h, t, true)
}

/// [`score_map`] one pixel at a time.
#[cfg(test)]
pub(super) fn score_map_scalar(map: &[u8], w: usize, h: usize, t: u8) -> Vec<i32> {
    score_map_with(map, w, h, t, false)
}

fn score_map_with(map: &[u8], w: usize, h: usize, t: u8, vector: bool) -> Vec<i32> {
    let mut scores = vec![0i32; w * h];
    if w < 7 || h < 7 || map.len() < w * h {
        return scores;
    }
    let map = &map[..w * h];
    let t = i32::from(t);
    scores
        .par_chunks_mut(w)
        .enumerate()
        .skip(3)
        .take(h - 6)
        .for_each(|(y, row)| {
            if vector && super::fast_rows::score_row(map, w, y, t, row) {
                return;
            }
            for (x, out) in row.iter_mut().enumerate().take(w - 3).skip(3) {
                if !may_be_corner(map, w, x, y, t) {
                    continue;
                }
                let s = corner_score(map, w, x, y);
                if s >= t {
                    *out = s;
                }
            }
        });
    scores
}

/// FAST-9/16 at threshold `t`; with `nms`, a corner survives only if its score is strictly
/// greater than all 8 neighbours' (non-corners count as 0). Row-major order.
pub fn fast_9_16(map: &[u8], w: usize, h: usize, t: u8, nms: bool) -> Vec<FastCorner> {
    let scores = score_map(map, w, h, t);
    let mut out = Vec::new();
    if w < 7 || h < 7 {
        return out;
    }
    for y in 3..h - 3 {
        for x in 3..w - 3 {
            let s = scores[y * w + x];
            if s == 0 && !(t == 0 && is_corner_at_zero(map, w, x, y)) {
                continue;
            }
            if nms {
                let mut keep = true;
                'n: for ny in y - 1..=y + 1 {
                    for nx in x - 1..=x + 1 {
                        if (nx, ny) != (x, y) && scores[ny * w + nx] >= s {
                            keep = false;
                            break 'n;
                        }
                    }
                }
                if !keep {
                    continue;
                }
            }
            out.push(FastCorner { x, y, score: s });
        }
    }
    out
}

/// At threshold 0 a corner may have score 0, which the score map cannot tell from "none".
fn is_corner_at_zero(map: &[u8], w: usize, x: usize, y: usize) -> bool {
    may_be_corner(map, w, x, y, 0) && corner_score(map, w, x, y) >= 0
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    /// The definition, one arc at a time.
    fn naive_best_arc(d: &[i32; 16]) -> i32 {
        (0..16)
            .map(|start| {
                (0..9)
                    .map(|k| d[(start + k) % 16])
                    .min()
                    .unwrap_or(i32::MAX)
            })
            .max()
            .unwrap_or(i32::MIN)
    }

    proptest! {
        #[test]
        fn doubling_windows_match_the_definition(d in proptest::array::uniform16(-255i32..=255)) {
            let neg: [i32; 16] = std::array::from_fn(|k| -d[k]);
            prop_assert_eq!(best_arcs(&d), (naive_best_arc(&d), naive_best_arc(&neg)));
        }
    }

    #[test]
    fn subpixel_offset_follows_the_scores() {
        // A bright 12×12 block on a dark ground, brightest at its top-left corner (20, 20),
        // darkening inwards and blurred (a uniform sharp block gives equal scores, which strict
        // suppression removes): FAST fires at the corner; the refined position is off the
        // pixel by less than half a pixel, and the transposed image gives the transposed offset.
        let (w, h) = (48usize, 48usize);
        let block = |x0: usize, y0: usize| {
            let mut m = vec![10u32; w * h];
            for y in y0..y0 + 12 {
                for x in x0..x0 + 12 {
                    m[y * w + x] = (200 - (x - x0) - 6 * (y - y0)) as u32;
                }
            }
            // Two 3×3 box blurs, as optics would soften the edges.
            for _ in 0..2 {
                let src = m.clone();
                for y in 1..h - 1 {
                    for x in 1..w - 1 {
                        let mut acc = 0;
                        for (dx, dy) in (0..9).map(|k| (k % 3, k / 3)) {
                            acc += src[(y + dy - 1) * w + x + dx - 1];
                        }
                        m[y * w + x] = acc / 9;
                    }
                }
            }
            m.into_iter().map(|v| v as u8).collect::<Vec<u8>>()
        };
        let m = block(20, 20);
        let corners = fast_9_16(&m, w, h, 1, true);
        let c = corners
            .iter()
            .find(|c| c.x.abs_diff(20) <= 1 && c.y.abs_diff(20) <= 1)
            .unwrap_or_else(|| panic!("no corner at the block's corner: {corners:?}"));
        let (dx, dy) = subpixel_offset(&m, w, h, c.x, c.y);
        assert!(dx.abs() <= 0.5 && dy.abs() <= 0.5, "{dx} {dy}");
        assert!(
            dx != 0.0 || dy != 0.0,
            "the scores' peak is off the pixel here"
        );
        let mut t = vec![0u8; w * h];
        for y in 0..h {
            for x in 0..w {
                t[x * w + y] = m[y * w + x];
            }
        }
        let (tx, ty) = subpixel_offset(&t, w, h, c.y, c.x);
        assert!((tx - dy).abs() < 1e-12 && (ty - dx).abs() < 1e-12);
        // No circle may leave the map.
        assert_eq!(subpixel_offset(&m, w, h, 3, 20), (0.0, 0.0));
        assert_eq!(subpixel_offset(&m, w, h, 20, h - 4), (0.0, 0.0));
        // A flat map has no maximum.
        assert_eq!(subpixel_offset(&vec![9u8; w * h], w, h, 20, 20), (0.0, 0.0));
    }

    #[test]
    fn arc_of_nine_is_needed() {
        let mut d = [-5i32; 16];
        for v in d.iter_mut().take(9) {
            *v = 7;
        }
        assert_eq!(best_arcs(&d).0, 7);
        d[4] = 2;
        assert_eq!(best_arcs(&d).0, 2);
        let mut e = [7i32; 16];
        for v in e.iter_mut().step_by(2) {
            *v = -1;
        }
        assert_eq!(best_arcs(&e).0, -1);
    }
}
