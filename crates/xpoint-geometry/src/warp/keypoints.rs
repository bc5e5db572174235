//! Moving keypoints by a homography: exact, bounded, and the reference's truncating variant
//! (fidelity §1.3).

use crate::{Homography, Point};

/// Maps every point by `h` (with perspective division); points sent to infinity come back
/// non-finite.
pub fn warp_points(h: &Homography, points: &[Point]) -> Vec<Point> {
    h.apply_all(points)
}

/// Maps the points by `h` and keeps those that land on the image's pixel-centre rectangle
/// `0 ≤ x ≤ width − 1`, `0 ≤ y ≤ height − 1` (bounds included, non-finite dropped).
///
/// Returns the survivors and, for each, its index in `points`.
pub fn warp_points_in_bounds(
    h: &Homography,
    points: &[Point],
    width: usize,
    height: usize,
) -> (Vec<Point>, Vec<usize>) {
    let (max_x, max_y) = (width as f64 - 1.0, height as f64 - 1.0);
    points
        .iter()
        .enumerate()
        .map(|(i, p)| (h.apply(*p), i))
        .filter(|(q, _)| {
            q.is_finite() && (0.0..=max_x).contains(&q.x) && (0.0..=max_y).contains(&q.y)
        })
        .unzip()
}

/// The reference's keypoint warp (`warp_keypoints` + `filter_points`, fidelity §1.3) on integer
/// `(x, y)` points: map by `h`, truncate each coordinate toward zero, keep `0 ≤ x < width`,
/// `0 ≤ y < height`.
///
/// Truncation lets positions in `(−1, 0)` survive as 0 (so a point warped to `x = −0.5` is
/// kept at `x = 0`). Points sent to infinity are dropped.
pub fn warp_keypoints_reference(
    h: &Homography,
    points: &[(i64, i64)],
    width: usize,
    height: usize,
) -> Vec<(i64, i64)> {
    let (w, hgt) = (width as i64, height as i64);
    points
        .iter()
        .filter_map(|&(x, y)| {
            let q = h.apply(Point::new(x as f64, y as f64));
            if !q.is_finite() {
                return None;
            }
            // `as` truncates toward zero like NumPy's `astype(int)`, and saturates far values,
            // which the bounds test below then rejects.
            let (xi, yi) = (q.x as i64, q.y as i64);
            ((0..w).contains(&xi) && (0..hgt).contains(&yi)).then_some((xi, yi))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn translation(tx: f64, ty: f64) -> Homography {
        Homography::from_rows([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).unwrap()
    }

    #[test]
    fn reference_truncates_toward_zero() {
        let pts = [(0, 0), (5, 3), (9, 7), (0, 7)];
        // −0.5 truncates to 0 and survives; 7.5 truncates to 7 and survives.
        let h = translation(-0.5, 0.5);
        assert_eq!(
            warp_keypoints_reference(&h, &pts, 10, 8),
            vec![(0, 0), (4, 3), (8, 7), (0, 7)]
        );
        // −1 does not survive; (0, 7) + (−1, −0.9) = (−1, 6.1).
        let h = translation(-1.0, -0.9);
        assert_eq!(
            warp_keypoints_reference(&h, &pts, 10, 8),
            vec![(4, 2), (8, 6)]
        );
        let h = translation(1.0, 0.0);
        assert_eq!(warp_keypoints_reference(&h, &[(9, 0)], 10, 8), vec![]);
        assert_eq!(warp_keypoints_reference(&h, &[(8, 0)], 10, 8), vec![(9, 0)]);
    }

    #[test]
    fn in_bounds_keeps_indices() {
        let pts = [
            Point::new(0.0, 0.0),
            Point::new(8.5, 2.0),
            Point::new(9.0, 7.0),
            Point::new(-0.2, 1.0),
        ];
        let h = translation(0.5, 0.0);
        let (kept, idx) = warp_points_in_bounds(&h, &pts, 10, 8);
        assert_eq!(idx, vec![0, 1, 3]);
        assert_eq!(kept[1], Point::new(9.0, 2.0));
        assert_eq!(warp_points(&h, &pts).len(), 4);
    }

    #[test]
    fn points_at_infinity_are_dropped() {
        // Maps the line x = 1 to infinity.
        let h =
            Homography::from_rows([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, -1.0]]).unwrap();
        assert!(warp_keypoints_reference(&h, &[(1, 2)], 10, 10).is_empty());
        assert!(warp_points_in_bounds(&h, &[Point::new(1.0, 2.0)], 10, 10)
            .0
            .is_empty());
    }
}
