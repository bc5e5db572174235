//! Repeatability (fidelity §7.5, the reference's `compute_repeatability_for_sample`).

use crate::{Homography, Point};

/// Repeatability counts of one pair at each distance threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct Repeatability {
    /// `N_first`: first-image keypoints whose warp into the second image is in bounds.
    pub n_first_warped: usize,
    /// `N_second`: second-image keypoints whose warp into the first image is in bounds.
    pub n_second_warped: usize,
    /// `c1` per threshold: warped second-image keypoints with a first-image keypoint within
    /// the threshold.
    pub c1: Vec<usize>,
    /// `c2` per threshold: warped first-image keypoints with a second-image keypoint within
    /// the threshold.
    pub c2: Vec<usize>,
}

impl Repeatability {
    /// `(c1 + c2) / (N_first + N_second)` per threshold; `None` when no keypoint warps into
    /// bounds (the reference skips such pairs when averaging).
    pub fn scores(&self) -> Vec<Option<f64>> {
        let n = self.n_first_warped + self.n_second_warped;
        self.c1
            .iter()
            .zip(&self.c2)
            .map(|(a, b)| (n > 0).then(|| (a + b) as f64 / n as f64))
            .collect()
    }
}

/// Repeatability of integer keypoints `(x, y)` of the first and second image of a pair
/// (`width × height` each), whose slot homographies are `h_first` and `h_second`, at each of
/// `thresholds` (pixels, inclusive).
///
/// As the reference: the keypoints are taken as given (the caller has already dropped those
/// outside their own image's valid mask); each set is moved to the other frame by the inverse
/// of its own slot homography and then the other slot's, **truncating toward zero after each
/// of the two warps**, and only then filtered to `0 ≤ x < width`, `0 ≤ y < height` (the other
/// image's valid mask is not applied). A warped point counts when its nearest keypoint in the
/// other image is within the threshold; with no keypoints there, none counts.
pub fn repeatability(
    first: &[(i64, i64)],
    second: &[(i64, i64)],
    h_first: &Homography,
    h_second: &Homography,
    width: usize,
    height: usize,
    thresholds: &[f64],
) -> Repeatability {
    let to_second = move_reference(first, &h_first.inverse(), h_second, width, height);
    let to_first = move_reference(second, &h_second.inverse(), h_first, width, height);
    let near_first = nearest_distances(&to_first, first);
    let near_second = nearest_distances(&to_second, second);
    let count = |d: &[f64], th: f64| d.iter().filter(|&&v| v <= th).count();
    Repeatability {
        n_first_warped: to_second.len(),
        n_second_warped: to_first.len(),
        c1: thresholds.iter().map(|&t| count(&near_first, t)).collect(),
        c2: thresholds.iter().map(|&t| count(&near_second, t)).collect(),
    }
}

/// Two truncating warps (`a` then `b`), then the bounds filter.
fn move_reference(
    points: &[(i64, i64)],
    a: &Homography,
    b: &Homography,
    width: usize,
    height: usize,
) -> Vec<(i64, i64)> {
    let (w, h) = (width as i64, height as i64);
    points
        .iter()
        .filter_map(|&p| truncating_warp(b, truncating_warp(a, p)?))
        .filter(|&(x, y)| (0..w).contains(&x) && (0..h).contains(&y))
        .collect()
}

/// `H · p` truncated toward zero (NumPy's `astype(int)`); `None` at infinity.
fn truncating_warp(h: &Homography, (x, y): (i64, i64)) -> Option<(i64, i64)> {
    let q = h.apply(Point::new(x as f64, y as f64));
    // `as` truncates toward zero; far points saturate and fail the bounds test later.
    q.is_finite().then_some((q.x as i64, q.y as i64))
}

/// For each query point, the distance to its nearest target (infinite without targets).
fn nearest_distances(queries: &[(i64, i64)], targets: &[(i64, i64)]) -> Vec<f64> {
    queries
        .iter()
        .map(|&(qx, qy)| {
            targets
                .iter()
                .map(|&(tx, ty)| (((qx - tx).pow(2) + (qy - ty).pow(2)) as f64).sqrt())
                .fold(f64::INFINITY, f64::min)
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shift(tx: f64, ty: f64) -> Homography {
        Homography::from_rows([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).unwrap()
    }

    #[test]
    fn hand_computed_pair() {
        // The second slot is the crop shifted by (+2.5, 0); the first is the identity.
        let (h1, h2) = (Homography::identity(), shift(2.5, 0.0));
        let first = [(1, 1), (5, 5), (9, 0)];
        let second = [(3, 1), (8, 8)];
        // first → second: (1,1)→(3.5,1)→(3,1); (5,5)→(7,5); (9,0)→(11.5,0)→(11,0) is out
        //   of a 10-wide image, so N_first = 2.
        // second → first: (3,1)→(0.5,1)→(0,1); (8,8)→(5.5,8)→(5,8); N_second = 2.
        // Nearest distances: (3,1)→(3,1) 0, (7,5)→(8,8) √10 ≈ 3.16;
        //   (0,1)→(1,1) 1, (5,8)→(5,5) 3.
        let r = repeatability(&first, &second, &h1, &h2, 10, 10, &[0.5, 1.0, 3.0, 4.0]);
        assert_eq!((r.n_first_warped, r.n_second_warped), (2, 2));
        assert_eq!(r.c1, vec![0, 1, 2, 2]);
        assert_eq!(r.c2, vec![1, 1, 1, 2]);
        // (c1 + c2) / 4: (0+1)/4, (1+1)/4, (2+1)/4, (2+2)/4.
        assert_eq!(
            r.scores(),
            vec![Some(0.25), Some(0.5), Some(0.75), Some(1.0)]
        );
    }

    #[test]
    fn truncation_after_each_warp() {
        // Both slots shifted by +0.6 (not the protocol, but it shows the rule):
        // first → second: (1,0) → H1⁻¹ → (0.4,0) → truncated (0,0) → H2 → (0.6,0) → (0,0);
        //   a single warp of the composite (the identity) would have kept (1,0).
        // second → first: (1,0) → (0.4,0) → (0,0) → (0.6,0) → (0,0) likewise.
        let (h1, h2) = (shift(0.6, 0.0), shift(0.6, 0.0));
        let r = repeatability(&[(1, 0)], &[(1, 0)], &h1, &h2, 4, 4, &[0.5, 1.0]);
        // Each warped point lands at (0,0), 1 px from the other image's (1,0).
        assert_eq!((r.c1.clone(), r.c2.clone()), (vec![0, 1], vec![0, 1]));
        // (0 + 0) / 2 and (1 + 1) / 2.
        assert_eq!(r.scores(), vec![Some(0.0), Some(1.0)]);
    }

    #[test]
    fn empty_sets() {
        let id = Homography::identity();
        // No keypoints anywhere: the pair is skipped.
        let r = repeatability(&[], &[], &id, &id, 8, 8, &[5.0]);
        assert_eq!(r.scores(), vec![None]);
        // Keypoints only in the first image: N = 1, nothing to find, so 0 / 1.
        let r = repeatability(&[(2, 2)], &[], &id, &id, 8, 8, &[5.0]);
        assert_eq!(r.scores(), vec![Some(0.0)]);
    }
}
