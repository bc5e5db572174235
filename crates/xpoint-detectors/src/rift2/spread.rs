//! Spreading RIFT2's keypoint budget over the image: a grid of cells, each first served its
//! share of the strongest corners, so that one textured region cannot take the whole budget.

use super::fast::FastCorner;

/// At most `npt` of `sorted` (strongest first): each of `n × n` cells first takes its
/// strongest up to an equal share, then the strongest of the rest fill the budget; the result
/// stays strongest first.
pub fn spread(
    sorted: Vec<FastCorner>,
    npt: usize,
    n: usize,
    w: usize,
    h: usize,
) -> Vec<FastCorner> {
    let share = npt.div_ceil(n * n);
    let cell =
        |c: &FastCorner| (c.y * n / h.max(1)).min(n - 1) * n + (c.x * n / w.max(1)).min(n - 1);
    let mut taken = vec![0usize; n * n];
    let mut keep = vec![false; sorted.len()];
    let mut count = 0;
    for (i, c) in sorted.iter().enumerate() {
        let k = cell(c);
        if taken[k] < share && count < npt {
            taken[k] += 1;
            keep[i] = true;
            count += 1;
        }
    }
    for k in keep.iter_mut() {
        if count >= npt {
            break;
        }
        if !*k {
            *k = true;
            count += 1;
        }
    }
    sorted
        .into_iter()
        .zip(keep)
        .filter_map(|(c, k)| k.then_some(c))
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn corner(x: usize, y: usize, score: i32) -> FastCorner {
        FastCorner { x, y, score }
    }

    #[test]
    fn every_cell_gets_its_share_before_the_strongest_fill_up() {
        // 20 strong corners in the top-left quarter, 4 weak ones elsewhere (one per cell).
        let mut c: Vec<FastCorner> = (0..20).map(|i| corner(i, i, 100 - i as i32)).collect();
        c.extend([
            corner(70, 10, 5),
            corner(10, 70, 4),
            corner(70, 70, 3),
            corner(75, 75, 2),
        ]);
        let kept = spread(c.clone(), 8, 2, 80, 80);
        assert_eq!(kept.len(), 8);
        // Share 2 per cell: 2 strong + the weak ones of the three other cells (two in the
        // bottom-right), then the strongest of the rest; still strongest first.
        for weak in [5, 4, 3, 2] {
            assert!(kept.iter().any(|k| k.score == weak), "{kept:?}");
        }
        assert_eq!(kept.iter().filter(|k| k.score > 50).count(), 4);
        assert!(kept.windows(2).all(|p| p[0].score >= p[1].score));
        // One cell is the plain budget.
        let plain = spread(c.clone(), 8, 1, 80, 80);
        assert_eq!(plain, c[..8].to_vec());
    }
}
