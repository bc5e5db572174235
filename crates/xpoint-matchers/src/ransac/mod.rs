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

use xpoint_core::{Error, Estimate, Homography, Point, Result};
use xpoint_geometry::{bounding_box, check_correspondences, Plausibility};

/// Why no model came back when fewer than four correspondences were given.
pub const REASON_TOO_FEW: &str = "fewer than 4 correspondences";
/// Why no model came back when no sample gave a usable minimal model.
pub const REASON_DEGENERATE: &str =
    "every minimal sample was degenerate (collinear, repeated or twisted points)";

/// Why no model came back, with the plausibility test on, when no sample gave a usable one.
pub const REASON_IMPLAUSIBLE_OR_DEGENERATE: &str =
    "every minimal sample was degenerate or gave an implausible model (beyond the horizon, \
     mirrored, or a large change of area)";

/// The region a rejector's plausibility test covers: the extent of the first image's points.
pub(crate) fn region(src: &[Point]) -> (f64, f64, f64, f64) {
    bounding_box(src).unwrap_or((0.0, 0.0, 0.0, 0.0))
}

/// Whether `h` passes the optional plausibility test over `region`.
pub(crate) fn plausible(
    test: Option<&Plausibility>,
    h: &Homography,
    region: (f64, f64, f64, f64),
) -> bool {
    test.is_none_or(|p| p.test(h, region).is_ok())
}

/// Pairs whose forward reprojection error under `h` is below `threshold` pixels.
pub(crate) fn inlier_mask(
    h: &Homography,
    src: &[Point],
    dst: &[Point],
    threshold: f64,
) -> Vec<bool> {
    let t2 = threshold * threshold;
    let e = scoring::entries(h);
    src.iter()
        .zip(dst)
        .map(|(p, q)| scoring::residual_sq(&e, *p, *q) < t2)
        .collect()
}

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

    /// 300 pairs: 60 % on a mirror image of the frame (x → 639 − x), 40 % on the true shift.
    fn mirror_majority() -> (Vec<Point>, Vec<Point>) {
        let (mut src, mut dst) = (vec![], vec![]);
        for i in 0..300 {
            // A deterministic scatter over the 640×512 frame.
            let p = Point::new((i * 197 % 640) as f64, (i * 331 % 512) as f64);
            let q = if i % 5 < 3 {
                Point::new(639.0 - p.x, p.y)
            } else {
                Point::new(p.x + 12.0, p.y - 7.0)
            };
            src.push(p);
            dst.push(q);
        }
        (src, dst)
    }

    #[test]
    fn implausible_models_never_win() {
        use xpoint_core::Rejector;
        let (src, dst) = mirror_majority();
        let shift =
            Homography::from_rows([[1.0, 0.0, 12.0], [0.0, 1.0, -7.0], [0.0, 0.0, 1.0]]).unwrap();
        let mirror =
            Homography::from_rows([[-1.0, 0.0, 639.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let magsac = |plausible| {
            MagsacRejector::new(MagsacConfig {
                plausible,
                ..MagsacConfig::default()
            })
            .unwrap()
        };
        let ransac = |plausible| {
            RansacRejector::new(RansacConfig {
                plausible,
                ..RansacConfig::default()
            })
            .unwrap()
        };
        let rejectors: [(Box<dyn Rejector>, Box<dyn Rejector>); 2] = [
            (
                Box::new(magsac(Some(Plausibility::default()))),
                Box::new(magsac(None)),
            ),
            (
                Box::new(ransac(Some(Plausibility::default()))),
                Box::new(ransac(None)),
            ),
        ];
        for (on, off) in rejectors {
            let with = on.estimate(&src, &dst).unwrap();
            let h = with.homography.expect("a model");
            // MAGSAC++'s soft weights let a few mirror pairs near the centre pull a little.
            assert!(h.image_corner_error(&shift, 640, 512) < 1.0, "{h:?}");
            assert!(with.num_inliers() >= 120, "{}", with.num_inliers());
            // Off, as OpenCV, the larger (mirrored) consensus wins.
            let h = off
                .estimate(&src, &dst)
                .unwrap()
                .homography
                .expect("a model");
            assert!(h.image_corner_error(&mirror, 640, 512) < 1.0, "{h:?}");
        }
    }
}
