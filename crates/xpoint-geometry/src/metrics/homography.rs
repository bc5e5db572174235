//! Homography estimation accuracy (fidelity §7.5, the reference's `compute_pts_dist_for_sample`
//! and `compute_homography_dict`), and the paper's per-corner variant.

use crate::{Homography, Point};

/// The corner error the reference records for a pair without an estimate.
pub const NO_ESTIMATE_ERROR: f64 = 999.0;

/// The four corners the accuracy is measured at, as `(x, y)` points, for `width × height`
/// images: the reference's `(row, col)` corners `(0,0), (H,0), (0,W), (H,W)`, that is at
/// coordinates 0 and `H`/`W` (the pixel *edges*, not the last pixel centres `H−1`/`W−1`).
///
/// The reference's code writes the last corner as `(H, H)`, a typo for `(H, W)`;
/// `reference_compat` reproduces it. It makes no difference on the square test crops.
pub fn accuracy_corners(width: usize, height: usize, reference_compat: bool) -> [Point; 4] {
    let (w, h) = (width as f64, height as f64);
    let last_col = if reference_compat { h } else { w };
    // (row, col) → (x, y) = (col, row).
    [
        Point::new(0.0, 0.0),
        Point::new(0.0, h),
        Point::new(w, 0.0),
        Point::new(last_col, h),
    ]
}

/// The distance between each corner mapped by the estimate and by the ground truth.
pub fn corner_distances(estimate: &Homography, gt: &Homography, corners: &[Point; 4]) -> [f64; 4] {
    corners.map(|c| {
        let d = estimate.apply(c).distance(&gt.apply(c));
        // A corner sent to infinity by either map is as wrong as it gets.
        if d.is_finite() {
            d
        } else {
            f64::INFINITY
        }
    })
}

/// The reference's per-pair error: the mean of the four corner distances, or
/// [`NO_ESTIMATE_ERROR`] without an estimate.
pub fn mean_corner_error(
    estimate: Option<&Homography>,
    gt: &Homography,
    corners: &[Point; 4],
) -> f64 {
    match estimate {
        Some(e) => corner_distances(e, gt, corners).iter().sum::<f64>() / 4.0,
        None => NO_ESTIMATE_ERROR,
    }
}

/// The reference's accuracy at `epsilon`: the fraction of pairs whose mean corner error is
/// **strictly** below it. `None` for no pairs.
pub fn homography_accuracy(errors: &[f64], epsilon: f64) -> Option<f64> {
    (!errors.is_empty())
        .then(|| errors.iter().filter(|&&e| e < epsilon).count() as f64 / errors.len() as f64)
}

/// The paper's formula: per pair the fraction of the four corners within `epsilon`
/// (inclusive; a pair without an estimate, `None`, scores 0), averaged over pairs. `None` for
/// no pairs.
pub fn per_corner_accuracy(distances: &[Option<[f64; 4]>], epsilon: f64) -> Option<f64> {
    let per_pair: Vec<f64> = distances
        .iter()
        .map(|d| match d {
            Some(d) => d.iter().filter(|&&v| v <= epsilon).count() as f64 / 4.0,
            None => 0.0,
        })
        .collect();
    super::mean(&per_pair)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn shift(tx: f64, ty: f64) -> Homography {
        Homography::from_rows([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).unwrap()
    }

    #[test]
    fn corners_and_the_reference_typo() {
        let c = accuracy_corners(640, 512, false);
        assert_eq!(c[3], Point::new(640.0, 512.0));
        // The typo puts the last corner at column H = 512.
        assert_eq!(
            accuracy_corners(640, 512, true)[3],
            Point::new(512.0, 512.0)
        );
        assert_eq!(
            accuracy_corners(256, 256, true),
            accuracy_corners(256, 256, false)
        );
    }

    #[test]
    fn hand_computed_errors_and_accuracy() {
        // Estimate = GT shifted by (3, 4): every corner is 5 px off, mean error 5.
        let gt = Homography::identity();
        let corners = accuracy_corners(10, 10, false);
        let e = mean_corner_error(Some(&shift(3.0, 4.0)), &gt, &corners);
        assert!((e - 5.0).abs() < 1e-12);
        // Estimate = scale 1.1 about the origin: corners (0,0), (0,10), (10,0), (10,10) move
        // by 0, 1, 1 and √2, mean (0 + 1 + 1 + 1.41421) / 4 = 0.853553.
        let s = Homography::from_rows([[1.1, 0.0, 0.0], [0.0, 1.1, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let d = corner_distances(&s, &gt, &corners);
        assert!((d[3] - 2f64.sqrt()).abs() < 1e-9);
        let e2 = mean_corner_error(Some(&s), &gt, &corners);
        assert!((e2 - (2.0 + 2f64.sqrt()) / 4.0).abs() < 1e-9);
        assert_eq!(mean_corner_error(None, &gt, &corners), 999.0);
        // Errors 5, 0.854, 999: below 4 only 0.854 → 1/3; below 6 → 2/3.
        let errs = [e, e2, 999.0];
        assert_eq!(homography_accuracy(&errs, 4.0), Some(1.0 / 3.0));
        assert_eq!(homography_accuracy(&errs, 6.0), Some(2.0 / 3.0));
        assert_eq!(homography_accuracy(&[], 6.0), None);
        // Strictly below: errors 1 and 2 at ε = 2 → only the 1 counts, 1/2.
        assert_eq!(homography_accuracy(&[1.0, 2.0], 2.0), Some(0.5));
        // Per corner at ε = 1.2: the scaled pair has 3 of 4 corners within (0, 1, 1) → 0.75;
        // the shifted pair 0, the missing one 0: (0 + 0.75 + 0) / 3 = 0.25.
        let per = [
            Some(corner_distances(&shift(3.0, 4.0), &gt, &corners)),
            Some(d),
            None,
        ];
        assert!((per_corner_accuracy(&per, 1.2).unwrap() - 0.25).abs() < 1e-12);
    }
}
