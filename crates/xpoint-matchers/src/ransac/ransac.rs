//! Plain RANSAC (Fischler & Bolles 1981) for homographies: inlier counting at a fixed threshold,
//! adaptive iteration count, and a least-squares refit on the inliers.

use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, RejectorConfig};
use xpoint_core::{Estimate, Homography, Point, Rejector, Result};
use xpoint_geometry::{dlt, refine_lm, Plausibility};

use super::minimal::solve_four;
use super::sampler::UniformSampler;
use super::scoring::{entries, residual_sq};
use super::{
    adaptive_iterations, check_input, check_settings, gather, inlier_mask, plausible, region,
    REASON_DEGENERATE, REASON_IMPLAUSIBLE_OR_DEGENERATE,
};

/// Config of [`RansacRejector`] (`type: ransac`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RansacConfig {
    /// Inlier threshold on the forward reprojection error, px (default 3.0).
    pub threshold: f64,
    /// Probability of having drawn an all-inlier sample when iteration stops (default 0.9999).
    pub confidence: f64,
    /// Cap on the number of samples (default 10000).
    pub max_iterations: usize,
    /// Seed of the sampler (default 0); equal seeds give equal results.
    pub seed: u64,
    /// Refine the inlier refit by Levenberg–Marquardt on the reprojection error (default true).
    pub refine: bool,
    /// Plausibility test of every model over the extent of the first image's points (see
    /// [`Plausibility`]); implausible models never win. `null` turns it off (as OpenCV).
    pub plausible: Option<Plausibility>,
}

impl Default for RansacConfig {
    fn default() -> Self {
        RansacConfig {
            threshold: 3.0,
            confidence: 0.9999,
            max_iterations: 10_000,
            seed: 0,
            refine: true,
            plausible: Some(Plausibility::default()),
        }
    }
}

xpoint_core::component! {
    name: "ransac",
    summary: "RANSAC homography: inlier counting, adaptive iterations, DLT + LM refit on the inliers",
    example: "type: ransac\nthreshold: 3.0\nconfidence: 0.9999\nmax_iterations: 10000\nseed: 0\nrefine: true\n",
    impl RejectorConfig for RansacConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            check_settings(self.threshold, self.confidence, self.max_iterations)?;
            self.plausible.as_ref().map_or(Ok(()), Plausibility::check)
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Rejector>> {
            Ok(Box::new(RansacRejector::new(self.clone())?))
        }
    }
}

/// RANSAC homography estimator.
#[derive(Debug, Clone)]
pub struct RansacRejector {
    config: RansacConfig,
}

/// Refit rounds on the growing inlier set.
const REFIT_ROUNDS: usize = 5;
/// Levenberg–Marquardt iterations per refit.
const LM_ITERATIONS: usize = 20;

/// Inlier count, then (for ties) the truncated squared error: larger count, smaller error wins.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Support {
    count: usize,
    error: f64,
}

impl Support {
    fn beats(&self, other: &Support) -> bool {
        self.count > other.count || (self.count == other.count && self.error < other.error)
    }
}

impl RansacRejector {
    /// An estimator for a validated `config`.
    pub fn new(config: RansacConfig) -> Result<Self> {
        check_settings(config.threshold, config.confidence, config.max_iterations)?;
        Ok(RansacRejector { config })
    }

    /// The config it runs with.
    pub fn config(&self) -> &RansacConfig {
        &self.config
    }

    fn support(&self, h: &Homography, src: &[Point], dst: &[Point]) -> Support {
        let t2 = self.config.threshold * self.config.threshold;
        let e = entries(h);
        let mut s = Support {
            count: 0,
            error: 0.0,
        };
        for (p, q) in src.iter().zip(dst) {
            let r2 = residual_sq(&e, *p, *q);
            if r2 < t2 {
                s.count += 1;
                s.error += r2;
            } else {
                s.error += t2;
            }
        }
        s
    }

    /// Least squares on the inliers, repeated while the support grows.
    fn refit(&self, mut h: Homography, src: &[Point], dst: &[Point]) -> Homography {
        let mut support = self.support(&h, src, dst);
        let mut mask = inlier_mask(&h, src, dst, self.config.threshold);
        for _ in 0..REFIT_ROUNDS {
            let (s, d) = gather(src, dst, &mask);
            let Ok(mut candidate) = dlt(&s, &d) else {
                break;
            };
            if self.config.refine {
                if let Ok(r) = refine_lm(&candidate, &s, &d, LM_ITERATIONS) {
                    candidate = r;
                }
            }
            let cs = self.support(&candidate, src, dst);
            if !(cs.beats(&support) || cs == support) {
                break;
            }
            h = candidate;
            support = cs;
            let next = inlier_mask(&h, src, dst, self.config.threshold);
            if next == mask {
                break;
            }
            mask = next;
        }
        h
    }
}

impl Rejector for RansacRejector {
    fn estimate(&self, src: &[Point], dst: &[Point]) -> Result<Estimate> {
        if let Some(none) = check_input(src, dst)? {
            return Ok(none);
        }
        let n = src.len();
        let mut sampler = UniformSampler::new(n, self.config.seed);
        let mut best: Option<(Homography, Support)> = None;
        let mut limit = self.config.max_iterations;
        let mut iterations = 0;
        let area = region(src);
        let test = self.config.plausible.as_ref();
        while iterations < limit {
            iterations += 1;
            let Some(idx) = sampler.sample() else { break };
            let Some(h) = solve_four(&idx.map(|i| src[i]), &idx.map(|i| dst[i])) else {
                continue;
            };
            if !plausible(test, &h, area) {
                continue;
            }
            let s = self.support(&h, src, dst);
            if best.as_ref().is_none_or(|(_, b)| s.beats(b)) {
                limit = adaptive_iterations(
                    s.count,
                    n,
                    self.config.confidence,
                    self.config.max_iterations,
                );
                best = Some((h, s));
            }
        }
        let Some((h, _)) = best else {
            let reason = if test.is_some() {
                REASON_IMPLAUSIBLE_OR_DEGENERATE
            } else {
                REASON_DEGENERATE
            };
            return Ok(Estimate::none(n, iterations, reason));
        };
        let refit = self.refit(h, src, dst);
        let h = if plausible(test, &refit, area) {
            refit
        } else {
            h
        };
        Ok(Estimate {
            homography: Some(h),
            inliers: inlier_mask(&h, src, dst, self.config.threshold),
            iterations,
            reason: None,
        })
    }
}
