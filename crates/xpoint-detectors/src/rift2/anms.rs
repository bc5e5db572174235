//! Adaptive non-maximal suppression (Brown, Szeliski and Winder, CVPR 2005, §3): a corner's
//! suppression radius is its distance to the nearest corner that is clearly stronger
//! (`score · robust > its score`), and the `npt` corners of largest radius are kept, so the
//! budget spreads over the image in proportion to how isolated the strong corners are.
//!
//! Corners come strongest first, so the clearly stronger ones of each corner are a prefix of
//! the list: a uniform grid holds that prefix as it grows, and each radius is a ring search.

use super::fast::FastCorner;

/// At most `npt` of `sorted` (strongest first) by decreasing suppression radius (ties: the
/// stronger first), returned strongest first.
pub fn anms(
    sorted: Vec<FastCorner>,
    npt: usize,
    robust: f64,
    w: usize,
    h: usize,
) -> Vec<FastCorner> {
    if sorted.len() <= npt {
        return sorted;
    }
    let radii = suppression_radii(&sorted, robust, w, h);
    let mut order: Vec<usize> = (0..sorted.len()).collect();
    order.sort_by(|&a, &b| radii[b].total_cmp(&radii[a]).then(a.cmp(&b)));
    let mut keep = vec![false; sorted.len()];
    for &i in order.iter().take(npt) {
        keep[i] = true;
    }
    sorted
        .into_iter()
        .zip(keep)
        .filter_map(|(c, k)| k.then_some(c))
        .collect()
}

/// Squared suppression radius of every corner (infinite for those with no clearly stronger
/// corner).
fn suppression_radii(sorted: &[FastCorner], robust: f64, w: usize, h: usize) -> Vec<f64> {
    // About four corners per cell once all are in.
    let side = ((w * h) as f64 / (sorted.len() as f64 / 4.0))
        .sqrt()
        .max(4.0) as usize;
    let (gw, gh) = (w.div_ceil(side).max(1), h.div_ceil(side).max(1));
    let mut grid: Vec<Vec<(usize, usize)>> = vec![Vec::new(); gw * gh];
    let mut radii = vec![f64::INFINITY; sorted.len()];
    let mut inserted = 0;
    for (i, c) in sorted.iter().enumerate() {
        // Insert every corner strong enough to suppress this one.
        while inserted < i && f64::from(sorted[inserted].score) * robust > f64::from(c.score) {
            let p = &sorted[inserted];
            grid[(p.y / side).min(gh - 1) * gw + (p.x / side).min(gw - 1)].push((p.x, p.y));
            inserted += 1;
        }
        if inserted > 0 {
            radii[i] = nearest(&grid, gw, gh, side, c.x, c.y);
        }
    }
    radii
}

/// Squared distance from `(x, y)` to the nearest point in the grid (not empty), searching
/// rings of cells outwards until no closer point can lie further out.
fn nearest(
    grid: &[Vec<(usize, usize)>],
    gw: usize,
    gh: usize,
    side: usize,
    x: usize,
    y: usize,
) -> f64 {
    let (cx, cy) = ((x / side).min(gw - 1) as i64, (y / side).min(gh - 1) as i64);
    let mut best = f64::INFINITY;
    for ring in 0..=gw.max(gh) as i64 {
        // Points in ring `ring` or beyond are at least `(ring − 1) · side` away.
        let reach = ((ring - 1).max(0) * side as i64) as f64;
        if reach * reach > best {
            break;
        }
        for gy in (cy - ring).max(0)..=(cy + ring).min(gh as i64 - 1) {
            for gx in (cx - ring).max(0)..=(cx + ring).min(gw as i64 - 1) {
                if (gy - cy).abs() != ring && (gx - cx).abs() != ring {
                    continue;
                }
                for &(px, py) in &grid[gy as usize * gw + gx as usize] {
                    let (dx, dy) = (px as f64 - x as f64, py as f64 - y as f64);
                    best = best.min(dx * dx + dy * dy);
                }
            }
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    fn corner(x: usize, y: usize, score: i32) -> FastCorner {
        FastCorner { x, y, score }
    }

    /// The grid search gives the radii of the quadratic definition.
    #[test]
    fn radii_equal_brute_force() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (w, h) = (300, 200);
        let mut c: Vec<FastCorner> = (0..800)
            .map(|_| {
                corner(
                    rng.random_range(0..w),
                    rng.random_range(0..h),
                    rng.random_range(1..60),
                )
            })
            .collect();
        c.sort_by_key(|k| std::cmp::Reverse(k.score));
        let fast = suppression_radii(&c, 0.9, w, h);
        for (i, ci) in c.iter().enumerate() {
            let brute = c[..i]
                .iter()
                .filter(|cj| f64::from(cj.score) * 0.9 > f64::from(ci.score))
                .map(|cj| {
                    let (dx, dy) = (cj.x as f64 - ci.x as f64, cj.y as f64 - ci.y as f64);
                    dx * dx + dy * dy
                })
                .fold(f64::INFINITY, f64::min);
            assert_eq!(fast[i], brute, "corner {i}");
        }
    }

    /// A weak isolated corner outranks strong corners crowded beside a stronger one.
    #[test]
    fn isolated_corners_survive_the_crowd() {
        let mut c: Vec<FastCorner> = (0..5)
            .map(|i| corner(10 + i, 10, 100 - 20 * i as i32))
            .collect();
        c.push(corner(90, 90, 5));
        c.sort_by_key(|k| std::cmp::Reverse(k.score));
        let kept = anms(c.clone(), 2, 0.9, 100, 100);
        assert_eq!(kept, vec![corner(10, 10, 100), corner(90, 90, 5)]);
        assert_eq!(anms(c.clone(), 20, 0.9, 100, 100), c);
    }
}
