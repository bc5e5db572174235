//! Matching score (fidelity §7.5, the reference's `compute_descriptor_for_sample`).

use crate::{Error, Homography, Match, Point, Result};

/// Matching-score counts of one pair at each distance threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct MatchingScore {
    /// `N_first`: first-image keypoints whose warp by `H_gt` lies in the image.
    pub n_first: usize,
    /// `N_second`: second-image keypoints whose warp by `H_gt⁻¹` lies in the image.
    pub n_second: usize,
    /// Matches correct in the first → second direction, per threshold.
    pub correct_first: Vec<usize>,
    /// Matches correct in the second → first direction, per threshold.
    pub correct_second: Vec<usize>,
}

impl MatchingScore {
    /// `MS_first` per threshold: correct matches / `N_first`, 0 when `N_first = 0`.
    pub fn first(&self) -> Vec<f64> {
        ratio(&self.correct_first, self.n_first)
    }

    /// `MS_second` per threshold: correct matches / `N_second`, 0 when `N_second = 0`.
    pub fn second(&self) -> Vec<f64> {
        ratio(&self.correct_second, self.n_second)
    }
}

fn ratio(counts: &[usize], n: usize) -> Vec<f64> {
    counts
        .iter()
        .map(|&c| if n > 0 { c as f64 / n as f64 } else { 0.0 })
        .collect()
}

/// Matching score of one pair of `width × height` images: keypoints `first` and `second`
/// (the same ones that were matched), putative `matches` (`query` indexes `first`), the
/// ground truth `h_gt` (first → second) and distance `thresholds` (pixels, inclusive).
///
/// As the reference: warps are exact (no truncation); a match is correct first → second when
/// `‖H_gt·p_first − p_second‖ ≤ th` and second → first when `‖H_gt⁻¹·p_second − p_first‖ ≤
/// th` (mutual nearest neighbours give the same match list in both directions, so one list
/// serves both). `N` counts a set's keypoints whose warp lands in `[0, width) × [0, height)`,
/// whether matched or not. Errors when a match indexes outside its keypoint set.
pub fn matching_score(
    first: &[Point],
    second: &[Point],
    matches: &[Match],
    h_gt: &Homography,
    width: usize,
    height: usize,
    thresholds: &[f64],
) -> Result<MatchingScore> {
    let inv = h_gt.inverse();
    let (w, h) = (width as f64, height as f64);
    let inside = |p: &Point| p.is_finite() && (0.0..w).contains(&p.x) && (0.0..h).contains(&p.y);
    let warped_first = h_gt.apply_all(first);
    let warped_second = inv.apply_all(second);
    let mut forward = Vec::with_capacity(matches.len());
    let mut backward = Vec::with_capacity(matches.len());
    for m in matches {
        let (Some(wf), Some(ps), Some(ws), Some(pf)) = (
            warped_first.get(m.query),
            second.get(m.train),
            warped_second.get(m.train),
            first.get(m.query),
        ) else {
            return Err(Error::invalid(
                "match index",
                format!("({}, {})", m.query, m.train),
                format!(
                    "out of range for {} and {} keypoints",
                    first.len(),
                    second.len()
                ),
            ));
        };
        // A point sent to infinity gives a NaN distance, which is never within a threshold.
        forward.push(wf.distance(ps));
        backward.push(ws.distance(pf));
    }
    let count = |d: &[f64], th: f64| d.iter().filter(|&&v| v <= th).count();
    Ok(MatchingScore {
        n_first: warped_first.iter().filter(|p| inside(p)).count(),
        n_second: warped_second.iter().filter(|p| inside(p)).count(),
        correct_first: thresholds.iter().map(|&t| count(&forward, t)).collect(),
        correct_second: thresholds.iter().map(|&t| count(&backward, t)).collect(),
    })
}

/// The set's matching score from per-pair `MS_first` and `MS_second` values:
/// `½ (mean MS_first + mean MS_second)`; `None` for no pairs.
pub fn mean_matching_score(ms_first: &[f64], ms_second: &[f64]) -> Option<f64> {
    Some(0.5 * (super::mean(ms_first)? + super::mean(ms_second)?))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn m(query: usize, train: usize) -> Match {
        Match {
            query,
            train,
            distance: 0.0,
        }
    }

    #[test]
    fn hand_computed_pair() {
        // H_gt scales by 2 about the origin; images are 10 × 10.
        let h = Homography::from_rows([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let first = [
            Point::new(1.0, 1.0),
            Point::new(2.0, 3.0),
            Point::new(6.0, 1.0),
        ];
        let second = [Point::new(2.0, 2.5), Point::new(4.0, 9.0)];
        // Forward warps: (2,2), (4,6), (12,2); the last is out, so N_first = 2.
        // Backward warps: (1,1.25), (2,4.5); both in, so N_second = 2.
        // Match 0↔0: forward ‖(2,2)−(2,2.5)‖ = 0.5, backward ‖(1,1.25)−(1,1)‖ = 0.25.
        // Match 1↔1: forward ‖(4,6)−(4,9)‖ = 3, backward ‖(2,4.5)−(2,3)‖ = 1.5.
        // Match 2↔1 (not mutual, but counted as given): forward ‖(12,2)−(4,9)‖ = √113,
        //   backward ‖(2,4.5)−(6,1)‖ = √28.25; never correct here.
        let s = matching_score(
            &first,
            &second,
            &[m(0, 0), m(1, 1), m(2, 1)],
            &h,
            10,
            10,
            &[0.3, 1.0, 3.0],
        )
        .unwrap();
        assert_eq!((s.n_first, s.n_second), (2, 2));
        assert_eq!(s.correct_first, vec![0, 1, 2]);
        assert_eq!(s.correct_second, vec![1, 1, 2]);
        // MS_first = 0/2, 1/2, 2/2; MS_second = 1/2, 1/2, 2/2.
        assert_eq!(s.first(), vec![0.0, 0.5, 1.0]);
        assert_eq!(s.second(), vec![0.5, 0.5, 1.0]);
    }

    #[test]
    fn no_keypoints_in_bounds_scores_zero_and_bad_indices_error() {
        let id = Homography::identity();
        let s = matching_score(&[], &[], &[], &id, 4, 4, &[5.0]).unwrap();
        assert_eq!((s.first(), s.second()), (vec![0.0], vec![0.0]));
        let p = [Point::new(1.0, 1.0)];
        assert!(matching_score(&p, &p, &[m(0, 3)], &id, 4, 4, &[5.0]).is_err());
    }

    #[test]
    fn set_score_is_half_the_sum_of_the_means() {
        // mean(0.2, 0.4) = 0.3, mean(0.6, 0.0) = 0.3, ½(0.3 + 0.3) = 0.3.
        let v = mean_matching_score(&[0.2, 0.4], &[0.6, 0.0]).unwrap();
        assert!((v - 0.3).abs() < 1e-12);
        assert_eq!(mean_matching_score(&[], &[]), None);
    }
}
