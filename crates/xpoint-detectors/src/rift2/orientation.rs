//! Keypoint orientation of RIFT2 (Li et al.): a 24-bin gradient-orientation histogram of the
//! normalised phase-congruency map around each keypoint, with one output per histogram peak.
//!
//! Input: the normalised max-moment map `Mn` (row-major `H × W`, f64) and integer keypoints.
//! Output: `(keypoint index, angle in degrees in [0, 360))` pairs, keypoints in input order and
//! peaks in increasing bin order, so a location with several peaks appears consecutively.

use std::f64::consts::PI;

use rayon::prelude::*;

/// Number of orientation histogram bins (15° each).
pub const ORI_BINS: usize = 24;

/// Gradient magnitude and angle bin of every pixel.
pub struct Gradients {
    width: usize,
    height: usize,
    magnitude: Vec<f64>,
    bin: Vec<u8>,
}

/// Sobel gradients (correlation, replicated border) of `map`, with the angle quantised to
/// `round(A · 24 / 360) mod 24` (ties to even as numpy rounds with `python_compat`, else half
/// away from zero as MATLAB does).
pub fn gradients(map: &[f64], w: usize, h: usize, python_compat: bool) -> Gradients {
    let at = |x: isize, y: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        map[y * w + x]
    };
    let tans = boundary_tans();
    let mut magnitude = vec![0.0; w * h];
    let mut bin = vec![0u8; w * h];
    magnitude
        .par_chunks_mut(w)
        .zip(bin.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (mag_row, bin_row))| {
            let interior = y > 0 && y + 1 < h;
            for x in 0..w {
                // The same sums in the same order either way; inside, without the clamps.
                let (gx, gy) = if interior && x > 0 && x + 1 < w {
                    let (r0, r1, r2) = (&map[(y - 1) * w..], &map[y * w..], &map[(y + 1) * w..]);
                    (
                        (r0[x + 1] - r0[x - 1])
                            + 2.0 * (r1[x + 1] - r1[x - 1])
                            + (r2[x + 1] - r2[x - 1]),
                        (r2[x - 1] - r0[x - 1]) + 2.0 * (r2[x] - r0[x]) + (r2[x + 1] - r0[x + 1]),
                    )
                } else {
                    let (x, y) = (x as isize, y as isize);
                    (
                        (at(x + 1, y - 1) - at(x - 1, y - 1))
                            + 2.0 * (at(x + 1, y) - at(x - 1, y))
                            + (at(x + 1, y + 1) - at(x - 1, y + 1)),
                        (at(x - 1, y + 1) - at(x - 1, y - 1))
                            + 2.0 * (at(x, y + 1) - at(x, y - 1))
                            + (at(x + 1, y + 1) - at(x + 1, y - 1)),
                    )
                };
                mag_row[x] = (gx * gx + gy * gy).sqrt();
                bin_row[x] = angle_bin(gx, gy, python_compat, &tans);
            }
        });
    Gradients {
        width: w,
        height: h,
        magnitude,
        bin,
    }
}

/// Tangents of the bin edges of the first quadrant, `(7.5 + 15k)°` for `k = 0..6`.
fn boundary_tans() -> [f64; ORI_BINS / 4] {
    std::array::from_fn(|k| {
        ((k as f64 + 0.5) * 360.0 / ORI_BINS as f64)
            .to_radians()
            .tan()
    })
}

/// The orientation bin of gradient `(gx, gy)`, equal to [`exact_bin`]: away from a bin edge
/// the bin follows from the quadrant and comparisons with the edges' tangents (no `atan2`);
/// within a relative 1e-9 of an edge, or on an axis, the exact formula decides.
#[inline]
fn angle_bin(gx: f64, gy: f64, ties_even: bool, tans: &[f64; ORI_BINS / 4]) -> u8 {
    const _: () = assert!(ORI_BINS == 24);
    let (ax, ay) = (gx.abs(), gy.abs());
    if gx != 0.0 && gy != 0.0 {
        // The atan2 route errs by ~1e-14 of a bin, far inside this margin.
        let margin = 1e-9 * (ax + ay);
        let mut above = 0u8;
        let mut near = false;
        for &t in tans {
            let d = ay - ax * t;
            near |= d.abs() < margin;
            above += u8::from(d > 0.0);
        }
        if !near {
            return match (gx > 0.0, gy > 0.0) {
                (true, true) => above,
                (false, true) => 12 - above,
                (false, false) => 12 + above,
                (true, false) => (24 - above) % 24,
            };
        }
    }
    exact_bin(gx, gy, ties_even)
}

/// `round(atan2(gy, gx) in degrees, in [0, 360), · 24 / 360) mod 24`.
fn exact_bin(gx: f64, gy: f64, ties_even: bool) -> u8 {
    let mut deg = gy.atan2(gx) * 180.0 / PI;
    if deg < 0.0 {
        deg += 360.0;
    }
    let b = round_bin(deg * ORI_BINS as f64 / 360.0, ties_even);
    (b % ORI_BINS as u64) as u8
}

/// `b.round_ties_even()` (`ties_even`) or `b.round()` as an integer, for `b ≥ 0` (or −0)
/// below 2^52, inline: baseline x86-64 has no rounding instruction, so `round` is a call.
#[inline]
fn round_bin(b: f64, ties_even: bool) -> u64 {
    let f = b as u64;
    // Exact: `f ≤ b < f + 1` and both are below 2^52.
    let r = b - f as f64;
    let up = if ties_even {
        r > 0.5 || (r == 0.5 && f % 2 == 1)
    } else {
        r >= 0.5
    };
    f + u64::from(up)
}

/// Gaussian (σ = r/3) times the disk mask of the `(2r+1)²` window, row-major.
pub fn window_weights(r: usize, matlab_disk: bool) -> Vec<f64> {
    let side = 2 * r + 1;
    let sigma = r as f64 / 3.0;
    let mut wts = vec![0.0; side * side];
    for i in 0..side {
        let dy = i as isize - r as isize;
        // OpenCV's MORPH_ELLIPSE: row i spans columns c ± round(c·√(1 − dy²/r²)).
        let half = ((r * r) as f64 - (dy * dy) as f64).max(0.0).sqrt();
        let span = half.round_ties_even() as isize;
        for j in 0..side {
            let dx = j as isize - r as isize;
            let inside = if matlab_disk {
                dx * dx + dy * dy <= (r * r) as isize
            } else {
                dx.abs() <= span
            };
            if inside {
                let d2 = (dx * dx + dy * dy) as f64;
                wts[i * side + j] = (-d2 / (2.0 * sigma * sigma)).exp();
            }
        }
    }
    wts
}

/// Whether the keypoint at `(x, y)` keeps its full window: Python port `[r+1, W−r−1]`, MATLAB
/// `[r, W−r−1]` (0-based, both axes).
pub fn fits(x: usize, y: usize, w: usize, h: usize, r: usize, python_compat: bool) -> bool {
    let lo = if python_compat { r + 1 } else { r };
    x >= lo && y >= lo && x + r < w && y + r < h
}

/// Keypoints whose histograms are accumulated together: each bin's sum is a chain of dependent
/// additions, and interleaving independent keypoints keeps several chains in flight.
const INTERLEAVE: usize = 4;

/// Peak angles (degrees) of the smoothed orientation histogram around each `(x, y)` in
/// `points`, in order (the same as [`peak_angles`] on each).
pub fn peak_angles_all(
    g: &Gradients,
    weights: &[f64],
    points: &[(usize, usize)],
    r: usize,
    peak_ratio: f64,
) -> Vec<Vec<f64>> {
    points
        .par_chunks(INTERLEAVE)
        .flat_map_iter(|group| {
            let hists: Vec<[f64; ORI_BINS]> = match <&[(usize, usize); INTERLEAVE]>::try_from(group)
            {
                Ok(quad) if quad.iter().all(|&(x, y)| g.window_inside(x, y, r)) => {
                    histograms_inside(g, weights, quad, r).to_vec()
                }
                _ => group
                    .iter()
                    .map(|&(x, y)| histogram(g, weights, x, y, r))
                    .collect(),
            };
            hists.into_iter().map(move |h| peaks(&h, peak_ratio))
        })
        .collect()
}

/// Peak angles (degrees) of the smoothed orientation histogram around `(x, y)`.
pub fn peak_angles(
    g: &Gradients,
    weights: &[f64],
    x: usize,
    y: usize,
    r: usize,
    peak_ratio: f64,
) -> Vec<f64> {
    peaks(&histogram(g, weights, x, y, r), peak_ratio)
}

impl Gradients {
    /// Whether the `(2r+1)²` window at `(x, y)` lies inside the image.
    fn window_inside(&self, x: usize, y: usize, r: usize) -> bool {
        x >= r && y >= r && x + r < self.width && y + r < self.height
    }
}

/// The weighted orientation histogram of `K` keypoints whose windows lie inside the image,
/// accumulated row by row for all of them at once. A zero weight adds +0.0 to a non-negative
/// bin, which changes nothing, so rows run without tests; each bin sees its additions in the
/// same order as in [`histogram`].
fn histograms_inside<const K: usize>(
    g: &Gradients,
    weights: &[f64],
    points: &[(usize, usize); K],
    r: usize,
) -> [[f64; ORI_BINS]; K] {
    let side = 2 * r + 1;
    let mut hist = [[0.0f64; ORI_BINS]; K];
    for (i, wrow) in weights.chunks_exact(side).take(side).enumerate() {
        let rows: [usize; K] =
            std::array::from_fn(|k| (points[k].1 + i - r) * g.width + points[k].0 - r);
        let bins: [&[u8]; K] = std::array::from_fn(|k| &g.bin[rows[k]..rows[k] + side]);
        let mags: [&[f64]; K] = std::array::from_fn(|k| &g.magnitude[rows[k]..rows[k] + side]);
        for (j, &wgt) in wrow.iter().enumerate() {
            for k in 0..K {
                hist[k][bins[k][j] as usize] += mags[k][j] * wgt;
            }
        }
    }
    hist
}

/// The weighted orientation histogram around `(x, y)` (window parts outside the image skipped).
fn histogram(g: &Gradients, weights: &[f64], x: usize, y: usize, r: usize) -> [f64; ORI_BINS] {
    if g.window_inside(x, y, r) {
        return histograms_inside(g, weights, &[(x, y)], r)[0];
    }
    let side = 2 * r + 1;
    let mut hist = [0.0f64; ORI_BINS];
    for (i, wrow) in weights.chunks_exact(side).take(side).enumerate() {
        // Window rows and columns outside the image (either side) are skipped.
        let yy = match (y + i).checked_sub(r) {
            Some(yy) if yy < g.height => yy,
            _ => continue,
        };
        let row = yy * g.width;
        for (j, &wgt) in wrow.iter().enumerate() {
            let xx = match (x + j).checked_sub(r) {
                Some(xx) if xx < g.width && wgt != 0.0 => xx,
                _ => continue,
            };
            hist[g.bin[row + xx] as usize] += g.magnitude[row + xx] * wgt;
        }
    }
    hist
}

/// Peak angles (degrees) of a histogram, after smoothing.
fn peaks(hist: &[f64; ORI_BINS], peak_ratio: f64) -> Vec<f64> {
    // MATLAB's accumulation loop never visits bin 0. That quirk is not reproduced: it breaks
    // the rotation equivariance of the angle (a 90° rotation moves the skipped bin), and the
    // Python port counts bin 0 as done here.
    let n = ORI_BINS;
    let smooth: Vec<f64> = (0..n)
        .map(|i| {
            let at = |k: isize| hist[(i as isize + k).rem_euclid(n as isize) as usize];
            (at(-2) + at(2)) / 16.0 + 4.0 * (at(-1) + at(1)) / 16.0 + 6.0 * at(0) / 16.0
        })
        .collect();
    let max = smooth.iter().copied().fold(0.0, f64::max);
    let mut out = Vec::new();
    for k in 0..n {
        let prev = smooth[(k + n - 1) % n];
        let next = smooth[(k + 1) % n];
        let c = smooth[k];
        if c > prev && c > next && c > peak_ratio * max {
            let mut b = k as f64 - 1.0 + 0.5 * (prev - next) / (prev + next - 2.0 * c);
            if b < 0.0 {
                b += n as f64;
            } else if b >= n as f64 {
                b -= n as f64;
            }
            out.push(b * 360.0 / n as f64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_mask_is_mirror_symmetric_and_full_on_axes() {
        let w = window_weights(48, false);
        let side = 97;
        assert!(w[48 * side] > 0.0 && w[48 * side + 96] > 0.0);
        assert!(w[48] > 0.0 && w[0] == 0.0);
        for i in 0..side {
            for j in 0..side {
                assert_eq!(w[i * side + j], w[(side - 1 - i) * side + j]);
                assert_eq!(w[i * side + j], w[i * side + side - 1 - j]);
            }
        }
    }

    /// The interleaved histograms give what each keypoint gives on its own, bit for bit, for
    /// windows inside the image and at its border alike.
    #[test]
    fn interleaved_histograms_match_single_ones() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(5);
        let (w, h, r) = (61, 53, 12);
        let map: Vec<f64> = (0..w * h).map(|_| rng.random_range(0.0..1.0)).collect();
        let g = gradients(&map, w, h, true);
        let weights = window_weights(r, false);
        let points: Vec<(usize, usize)> = (0..23)
            .map(|i| {
                if i % 5 == 4 {
                    (rng.random_range(0..w), rng.random_range(0..h))
                } else {
                    (rng.random_range(r..w - r), rng.random_range(r..h - r))
                }
            })
            .collect();
        let all = peak_angles_all(&g, &weights, &points, r, 0.8);
        assert_eq!(all.len(), points.len());
        for (&(x, y), got) in points.iter().zip(&all) {
            let one = peak_angles(&g, &weights, x, y, r, 0.8);
            assert_eq!(got, &one);
            assert!(!one.is_empty());
            let hist = histogram(&g, &weights, x, y, r);
            if g.window_inside(x, y, r) {
                let inside = histograms_inside(&g, &weights, &[(x, y); 2], r);
                assert_eq!(inside[0], hist);
                assert_eq!(inside[1], hist);
            }
        }
    }

    #[test]
    fn inline_rounding_matches_std() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(9);
        let mut values = vec![-0.0, 0.0, 0.5, 1.5, 2.5, 23.5, 24.0, 0.49999999999999994];
        values.extend((0..48).map(|k| k as f64 / 2.0));
        values.extend((0..48).map(|k| f64::from_bits((k as f64 / 2.0).to_bits() + 1)));
        values.extend((1..48).map(|k| f64::from_bits((k as f64 / 2.0).to_bits() - 1)));
        values.extend((0..1000).map(|_| rng.random_range(0.0..24.0)));
        for b in values {
            assert_eq!(round_bin(b, true), b.round_ties_even() as u64, "{b}");
            assert_eq!(round_bin(b, false), b.round() as u64, "{b}");
        }
    }

    /// The comparison route gives the atan2 route's bin, on random gradients, on the bin
    /// edges and a hair either side of them, and on the axes.
    #[test]
    fn angle_bins_match_atan2() {
        use rand::{Rng, SeedableRng};
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(13);
        let tans = boundary_tans();
        let mut cases: Vec<(f64, f64)> = (0..20000)
            .map(|_| (rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0)))
            .collect();
        for k in 0..96 {
            let (s, c) = (k as f64 * 3.75).to_radians().sin_cos();
            for eps in [0.0, 1e-12, -1e-12, 1e-8, -1e-8, 1e-6, -1e-6] {
                for r in [1.0, 250.0, 1e-3] {
                    cases.push((r * c, r * (s + eps)));
                }
            }
        }
        cases.extend([
            (0.0, 0.0),
            (0.0, 1.0),
            (0.0, -1.0),
            (1.0, 0.0),
            (-1.0, 0.0),
            (-1.0, -0.0),
        ]);
        for (gx, gy) in cases {
            for ties_even in [false, true] {
                assert_eq!(
                    angle_bin(gx, gy, ties_even, &tans),
                    exact_bin(gx, gy, ties_even),
                    "({gx}, {gy}), ties_even {ties_even}"
                );
            }
        }
    }

    #[test]
    fn border_window_bounds() {
        assert!(!fits(48, 60, 200, 200, 48, true));
        assert!(fits(49, 60, 200, 200, 48, true));
        assert!(fits(48, 60, 200, 200, 48, false));
        assert!(fits(151, 151, 200, 200, 48, true));
        assert!(!fits(152, 151, 200, 200, 48, true));
    }
}
