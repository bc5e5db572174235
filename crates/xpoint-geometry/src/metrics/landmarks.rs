//! The ReDFeat landmark protocol: annotated corresponding landmarks in both images of a real
//! (not synthetically warped) pair; the estimated homography moves the first image's
//! landmarks, and the RMSE to their annotated partners decides success.

use serde::{Deserialize, Serialize};

use crate::{Error, Homography, Point, Result};

/// ReDFeat counts a registration as successful when the landmark RMSE is below 10 px.
pub const REDFEAT_SUCCESS_PX: f64 = 10.0;

/// Root-mean-square distance between the first image's `landmarks` mapped by `estimate` and
/// their annotated partners `partners` in the second image; `None` without an estimate. A
/// landmark sent to infinity makes the RMSE infinite. Errors when the lists differ in length,
/// are empty or hold non-finite points.
pub fn landmark_rmse(
    estimate: Option<&Homography>,
    landmarks: &[Point],
    partners: &[Point],
) -> Result<Option<f64>> {
    if landmarks.len() != partners.len() {
        return Err(Error::SizeMismatch {
            what: format!(
                "{} landmarks but {} partners",
                landmarks.len(),
                partners.len()
            ),
        });
    }
    if landmarks.is_empty() {
        return Err(Error::TooFew {
            what: "landmarks".into(),
            needed: 1,
            got: 0,
        });
    }
    if !landmarks.iter().chain(partners).all(Point::is_finite) {
        return Err(Error::NonFinite("landmark coordinates".into()));
    }
    let Some(h) = estimate else {
        return Ok(None);
    };
    let sq: f64 = landmarks
        .iter()
        .zip(partners)
        .map(|(p, q)| h.apply(*p).distance(q).powi(2))
        .sum();
    let rmse = (sq / landmarks.len() as f64).sqrt();
    Ok(Some(if rmse.is_nan() { f64::INFINITY } else { rmse }))
}

/// Landmark results over a set of pairs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkSummary {
    /// Pairs evaluated.
    pub pairs: usize,
    /// Pairs with an RMSE strictly below the threshold.
    pub successes: usize,
    /// `successes / pairs` (0 for no pairs).
    pub success_rate: f64,
    /// Mean RMSE over the successful pairs, when there are any.
    pub mean_rmse_of_successes: Option<f64>,
}

/// Summarises per-pair RMSEs (`None` = no estimate, a failure) at `threshold` px.
pub fn landmark_summary(rmses: &[Option<f64>], threshold: f64) -> LandmarkSummary {
    let ok: Vec<f64> = rmses
        .iter()
        .flatten()
        .copied()
        .filter(|&r| r < threshold)
        .collect();
    LandmarkSummary {
        pairs: rmses.len(),
        successes: ok.len(),
        success_rate: if rmses.is_empty() {
            0.0
        } else {
            ok.len() as f64 / rmses.len() as f64
        },
        mean_rmse_of_successes: super::mean(&ok),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hand_computed_rmse_and_summary() {
        // Estimate: shift by (1, 0). Landmarks (0,0), (10,0) → (1,0), (11,0).
        // Partners (1,2) and (11,0): distances 2 and 0, RMSE = √((4 + 0) / 2) = √2.
        let h = Homography::from_rows([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let lm = [Point::new(0.0, 0.0), Point::new(10.0, 0.0)];
        let partners = [Point::new(1.0, 2.0), Point::new(11.0, 0.0)];
        let r = landmark_rmse(Some(&h), &lm, &partners).unwrap().unwrap();
        assert!((r - 2f64.sqrt()).abs() < 1e-12);
        assert_eq!(landmark_rmse(None, &lm, &partners).unwrap(), None);
        // RMSEs √2, 12, none, 9: successes below 10 are √2 and 9 → 2 of 4 = 0.5,
        // mean (1.41421 + 9) / 2 = 5.20711.
        let s = landmark_summary(&[Some(r), Some(12.0), None, Some(9.0)], REDFEAT_SUCCESS_PX);
        assert_eq!((s.pairs, s.successes, s.success_rate), (4, 2, 0.5));
        assert!((s.mean_rmse_of_successes.unwrap() - (2f64.sqrt() + 9.0) / 2.0).abs() < 1e-12);
        // Exactly 10 is not below 10.
        assert_eq!(landmark_summary(&[Some(10.0)], 10.0).successes, 0);
    }

    #[test]
    fn bad_landmark_lists_are_errors() {
        let p = [Point::new(0.0, 0.0)];
        assert!(landmark_rmse(None, &p, &[]).is_err());
        assert!(landmark_rmse(None, &[], &[]).is_err());
        let nan = [Point::new(f64::NAN, 0.0)];
        assert!(landmark_rmse(None, &nan, &p).is_err());
    }
}
