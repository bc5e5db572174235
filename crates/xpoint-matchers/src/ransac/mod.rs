//! Robust homography estimation: RANSAC and MAGSAC++ (fidelity §7.4).
//!
//! Both share the seeded uniform [`sampler`], the 4-point [`minimal`] solver with its
//! degeneracy checks, and the residuals in [`scoring`]. "No model" is a value
//! ([`Estimate::none`] with a reason); only invalid input (length mismatch, non-finite
//! coordinates) is an error.

pub mod magsac;
pub mod minimal;
#[allow(clippy::module_inception)]
pub mod ransac;
pub mod sampler;
pub mod scoring;

pub use magsac::{MagsacConfig, MagsacRejector};
pub use ransac::{RansacConfig, RansacRejector};

use xpoint_core::{Error, Estimate, Point, Result};
use xpoint_geometry::check_correspondences;

/// Why no model came back when fewer than four correspondences were given.
pub const REASON_TOO_FEW: &str = "fewer than 4 correspondences";
/// Why no model came back when no sample gave a usable minimal model.
pub const REASON_DEGENERATE: &str =
    "every minimal sample was degenerate (collinear, repeated or twisted points)";

/// Validates the input; `Ok(Some(estimate))` is the "too few points" answer.
pub(crate) fn check_input(src: &[Point], dst: &[Point]) -> Result<Option<Estimate>> {
    check_correspondences(src, dst, 0)?;
    Ok((src.len() < 4).then(|| Estimate::none(src.len(), 0, REASON_TOO_FEW)))
}

/// Checks the settings both estimators share; errors name the key.
pub(crate) fn check_settings(threshold: f64, confidence: f64, max_iterations: usize) -> Result<()> {
    if !(threshold.is_finite() && threshold > 0.0) {
        return Err(Error::invalid(
            "threshold",
            threshold,
            "must be a positive number of pixels",
        ));
    }
    if !(confidence > 0.0 && confidence < 1.0) {
        return Err(Error::invalid(
            "confidence",
            confidence,
            "must be in (0, 1)",
        ));
    }
    if max_iterations == 0 {
        return Err(Error::invalid("max_iterations", 0, "must be at least 1"));
    }
    Ok(())
}

/// The number of samples after which, with `inliers` of `n` points inliers, an all-inlier
/// sample has been drawn with probability `confidence`: `log(1 − p) / log(1 − wⁿ)`, capped.
pub fn adaptive_iterations(inliers: usize, n: usize, confidence: f64, cap: usize) -> usize {
    if n == 0 || inliers == 0 {
        return cap;
    }
    let w4 = (inliers as f64 / n as f64).min(1.0).powi(4);
    if w4 >= 1.0 - f64::EPSILON {
        return 1;
    }
    let k = (1.0 - confidence).ln() / (1.0 - w4).ln();
    if k.is_finite() && k >= 0.0 {
        (k.ceil() as usize).clamp(1, cap)
    } else {
        cap
    }
}

/// The correspondences flagged in `mask`.
pub(crate) fn gather(src: &[Point], dst: &[Point], mask: &[bool]) -> (Vec<Point>, Vec<Point>) {
    src.iter()
        .zip(dst)
        .zip(mask)
        .filter(|(_, &m)| m)
        .map(|((s, d), _)| (*s, *d))
        .unzip()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn iteration_bound() {
        assert_eq!(adaptive_iterations(0, 100, 0.99, 500), 500);
        assert_eq!(adaptive_iterations(100, 100, 0.99, 500), 1);
        // w = 0.5: log(1e-4)/log(1 − 1/16) = 142.7.
        assert_eq!(adaptive_iterations(50, 100, 0.9999, 10_000), 143);
        assert_eq!(adaptive_iterations(1, 1000, 0.9999, 10_000), 10_000);
    }
}
