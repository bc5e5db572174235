//! MAGSAC++ (Barath et al., CVPR 2020) for homographies: hypotheses from uniform minimal
//! samples are scored by the σ-marginalised quality of [`super::scoring`] (σ uniform on
//! `[0, σ_max]`); every new best model is polished by σ-consensus++ (iteratively reweighted
//! least squares with the MAGSAC++ weights, through the weighted normalised DLT), and the
//! iteration count adapts to the inlier ratio under `threshold`, which also defines the
//! returned inlier mask (forward reprojection error below it).

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, RejectorConfig};
use xpoint_core::{Error, Estimate, Homography, Point, Rejector, Result};
use xpoint_geometry::{dlt_weighted, refine_lm, Plausibility};

use super::minimal::solve_four;
use super::sampler::UniformSampler;
use super::scoring::{entries, residual_sq, MagsacLoss, RESIDUAL_DOF};
use super::{
    adaptive_iterations, check_input, check_settings, gather, inlier_mask, plausible, region,
    REASON_DEGENERATE,
};

/// Config of [`MagsacRejector`] (`type: magsac`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MagsacConfig {
    /// Maximum reprojection threshold `k·σ_max`, px, as OpenCV's `ransacReprojThreshold`
    /// (default 3.0; the paper's benchmark uses 2.0). The returned inliers are the pairs with
    /// forward reprojection error below it.
    pub threshold: f64,
    /// Probability of having drawn an all-inlier sample when iteration stops (default 0.9999).
    pub confidence: f64,
    /// Cap on the number of samples (default 10000).
    pub max_iterations: usize,
    /// Seed of the sampler (default 0); equal seeds give equal results.
    pub seed: u64,
    /// σ-consensus++ reweighting rounds per polish (default 10); 0 keeps minimal models.
    pub irls_iterations: usize,
    /// Upper end `σ_max` of the noise scale marginalised over, px; the loss saturates at
    /// `3.64·σ_max`. Default (`null`): 3 × `threshold`.
    pub sigma_max: Option<f64>,
    /// Plausibility test of every model over the extent of the first image's points (see
    /// [`Plausibility`]); implausible models never win. `null` turns it off (as OpenCV).
    pub plausible: Option<Plausibility>,
    /// Refine the final model by Levenberg–Marquardt on the forward reprojection error of its
    /// inliers, kept when it is plausible and loses no inlier (default false).
    pub refine: bool,
}

impl Default for MagsacConfig {
    fn default() -> Self {
        MagsacConfig {
            threshold: 3.0,
            confidence: 0.9999,
            max_iterations: 10_000,
            seed: 0,
            irls_iterations: 10,
            sigma_max: None,
            plausible: Some(Plausibility::default()),
            refine: false,
        }
    }
}

impl MagsacConfig {
    /// Checks the value ranges; errors name the key.
    pub fn check(&self) -> Result<()> {
        check_settings(self.threshold, self.confidence, self.max_iterations)?;
        if self.irls_iterations > 1000 {
            return Err(Error::invalid(
                "irls_iterations",
                self.irls_iterations,
                "must be at most 1000",
            ));
        }
        if let Some(p) = &self.plausible {
            p.check()?;
        }
        if let Some(s) = self.sigma_max {
            if !(s.is_finite() && s > 0.0) {
                return Err(Error::invalid(
                    "sigma_max",
                    s,
                    "must be a positive number of pixels",
                ));
            }
        }
        Ok(())
    }

    /// The `σ_max` in effect (px).
    pub fn sigma_max(&self) -> f64 {
        self.sigma_max
            .unwrap_or(self.threshold * DEFAULT_SIGMA_MAX_PER_THRESHOLD)
    }
}

xpoint_core::component! {
    name: "magsac",
    summary: "MAGSAC++ homography: sigma-consensus++ scoring and IRLS polishing, adaptive iterations",
    example: "type: magsac\nthreshold: 3.0\nconfidence: 0.9999\nmax_iterations: 10000\nseed: 0\nirls_iterations: 10\n",
    impl RejectorConfig for MagsacConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            self.check()
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Rejector>> {
            Ok(Box::new(MagsacRejector::new(self.clone())?))
        }
    }
}

/// MAGSAC++ homography estimator. Holds the loss tables for its threshold.
#[derive(Debug, Clone)]
pub struct MagsacRejector {
    config: MagsacConfig,
    loss: MagsacLoss,
}

/// Default `σ_max` in units of the threshold. The wide noise range is what OpenCV's
/// USAC_MAGSAC evidently uses: with it the models agree with OpenCV's to ≤ 0.03 px on every
/// fixture set (with `σ_max = threshold` they differ by up to 0.4 px and are less accurate).
pub const DEFAULT_SIGMA_MAX_PER_THRESHOLD: f64 = 3.0;

/// Levenberg–Marquardt iterations of the optional final refinement.
const REFINE_ITERATIONS: usize = 20;

/// The final polish runs this many times the per-hypothesis reweighting rounds.
const FINAL_POLISH_FACTOR: usize = 3;

impl MagsacRejector {
    /// An estimator for a validated `config`.
    pub fn new(config: MagsacConfig) -> Result<Self> {
        config.check()?;
        let loss = MagsacLoss::new(config.sigma_max(), RESIDUAL_DOF);
        Ok(MagsacRejector { config, loss })
    }

    /// The config it runs with.
    pub fn config(&self) -> &MagsacConfig {
        &self.config
    }

    /// `polished` when it passes the plausibility test, else the model it started from.
    fn keep_plausible(
        &self,
        polished: Hypothesis,
        start: Hypothesis,
        area: (f64, f64, f64, f64),
    ) -> Hypothesis {
        if plausible(self.config.plausible.as_ref(), &polished.0, area) {
            polished
        } else {
            start
        }
    }

    fn inlier_count(&self, h: &Homography, src: &[Point], dst: &[Point]) -> usize {
        let t2 = self.config.threshold * self.config.threshold;
        let e = entries(h);
        src.iter()
            .zip(dst)
            .filter(|(p, q)| residual_sq(&e, **p, **q) < t2)
            .count()
    }

    /// σ-consensus++: reweights by the current model's residuals and refits, while the quality
    /// improves by more than a relative `1e-6`. Returns the best model seen and its quality.
    fn polish(
        &self,
        mut best: (Homography, f64),
        src: &[Point],
        dst: &[Point],
        rounds: usize,
        buf: &mut Buffers,
    ) -> (Homography, f64) {
        for _ in 0..rounds {
            let e = entries(&best.0);
            buf.clear();
            // Only pairs with positive weight enter the fit, so gather them first.
            for (p, q) in src.iter().zip(dst) {
                let w = self.loss.weight(residual_sq(&e, *p, *q));
                if w > 0.0 {
                    buf.src.push(*p);
                    buf.dst.push(*q);
                    buf.weights.push(w);
                }
            }
            let Ok(h) = dlt_weighted(&buf.src, &buf.dst, &buf.weights) else {
                break;
            };
            let Some(q) = self.loss.score(&h, src, dst, best.1) else {
                break;
            };
            let gain = best.1 - q;
            best = (h, q);
            if gain <= 1e-6 * q {
                break;
            }
        }
        best
    }
}

impl MagsacRejector {
    /// The scan's result: the best model polished once more with more rounds, and its inlier
    /// mask; none when no sample gave a model.
    fn finish(
        &self,
        best: Option<Hypothesis>,
        iterations: usize,
        src: &[Point],
        dst: &[Point],
        buf: &mut Buffers,
    ) -> Estimate {
        let Some(found) = best else {
            let reason = if self.config.plausible.is_some() {
                super::REASON_IMPLAUSIBLE_OR_DEGENERATE
            } else {
                REASON_DEGENERATE
            };
            return Estimate::none(src.len(), iterations, reason);
        };
        let rounds = self.config.irls_iterations * FINAL_POLISH_FACTOR;
        let polished = self.polish(found, src, dst, rounds, buf);
        let area = region(src);
        let (mut h, _) = self.keep_plausible(polished, found, area);
        let mut inliers = inlier_mask(&h, src, dst, self.config.threshold);
        if self.config.refine {
            let (s, d) = gather(src, dst, &inliers);
            if let Ok(r) = refine_lm(&h, &s, &d, REFINE_ITERATIONS) {
                let mask = inlier_mask(&r, src, dst, self.config.threshold);
                let kept = mask.iter().filter(|&&m| m).count();
                if kept >= s.len() && plausible(self.config.plausible.as_ref(), &r, area) {
                    (h, inliers) = (r, mask);
                }
            }
        }
        Estimate {
            homography: Some(h),
            inliers,
            iterations,
            reason: None,
        }
    }
}

/// A minimal model and its quality.
type Hypothesis = (Homography, f64);

/// Hypotheses in the first batch; each next batch is twice as large, up to [`MAX_BATCH`]. The
/// first ones run one at a time, as the scan finds its first good bound (which makes later
/// scores stop early); easy sets, which stop after a few dozen, draw few in vain.
const FIRST_BATCH: usize = 1;
const MAX_BATCH: usize = 1024;
/// Hypotheses per parallel task (each costs one to a few microseconds); smaller batches run
/// on the calling thread.
const MIN_PER_TASK: usize = 32;

/// Whether a hypothesis scored against the best quality at its batch's start (`stale`) wins
/// against the best at its turn in the sequential order. The score's partial sums only grow,
/// so a model abandoned against the stale bound is abandoned against the lower current one,
/// and a completed score `q` survives the current bound exactly when the scan's own test,
/// `q >= bound`, fails.
fn take_in_order(scored: Option<Hypothesis>, best: Option<&Hypothesis>) -> Option<Hypothesis> {
    let (h, q) = scored?;
    let bound = best.map_or(f64::INFINITY, |b| b.1);
    if q >= bound {
        None
    } else {
        Some((h, q))
    }
}

/// Scratch space of the reweighted fits.
#[derive(Default)]
struct Buffers {
    src: Vec<Point>,
    dst: Vec<Point>,
    weights: Vec<f64>,
}

impl Buffers {
    fn clear(&mut self) {
        self.src.clear();
        self.dst.clear();
        self.weights.clear();
    }
}

impl Rejector for MagsacRejector {
    fn estimate(&self, src: &[Point], dst: &[Point]) -> Result<Estimate> {
        if let Some(none) = check_input(src, dst)? {
            return Ok(none);
        }
        let n = src.len();
        let cap = self.config.max_iterations;
        let rounds = self.config.irls_iterations;
        let mut sampler = UniformSampler::new(n, self.config.seed);
        let mut buf = Buffers::default();
        let mut best: Option<(Homography, f64)> = None;
        let mut limit = cap;
        let mut iterations = 0;
        // Hypotheses are drawn, solved and scored in batches on all threads, then taken in
        // their draw order exactly as a sequential scan would (see `take_in_order`), so the
        // result does not depend on the thread count. The sampler's sequence does not depend
        // on the results, and a batch never runs past the current iteration limit.
        let area = region(src);
        let mut size = FIRST_BATCH;
        let mut batch: Vec<Option<[usize; 4]>> = Vec::new();
        'scan: while iterations < limit {
            batch.clear();
            for _ in 0..size.min(limit - iterations) {
                let idx = sampler.sample();
                batch.push(idx);
                if idx.is_none() {
                    break;
                }
            }
            let stale = best.as_ref().map_or(f64::INFINITY, |b| b.1);
            let score = |idx: &Option<[usize; 4]>| {
                let idx = idx.as_ref()?;
                let h = solve_four(&idx.map(|i| src[i]), &idx.map(|i| dst[i]))?;
                if !plausible(self.config.plausible.as_ref(), &h, area) {
                    return None;
                }
                let quality = self.loss.score(&h, src, dst, stale)?;
                Some((h, quality))
            };
            let scored: Vec<Option<Hypothesis>> = if batch.len() <= MIN_PER_TASK {
                batch.iter().map(score).collect()
            } else {
                batch
                    .par_iter()
                    .with_min_len(MIN_PER_TASK)
                    .map(score)
                    .collect()
            };
            for (idx, hypothesis) in batch.iter().zip(scored) {
                if iterations >= limit {
                    break 'scan;
                }
                iterations += 1;
                if idx.is_none() {
                    break 'scan;
                }
                let Some(h) = take_in_order(hypothesis, best.as_ref()) else {
                    continue;
                };
                let polished = self.polish(h, src, dst, rounds, &mut buf);
                let polished = self.keep_plausible(polished, h, area);
                let count = self.inlier_count(&polished.0, src, dst);
                limit = adaptive_iterations(count, n, self.config.confidence, cap).max(iterations);
                best = Some(polished);
            }
            size = (size * 2).min(MAX_BATCH);
        }
        Ok(self.finish(best, iterations, src, dst, &mut buf))
    }
}

#[cfg(test)]
mod tests;
