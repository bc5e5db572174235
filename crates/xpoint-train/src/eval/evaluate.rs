//! Running a pipeline over a test set: per-pair metrics, the resumable result cache and the
//! aggregated report.

use std::path::PathBuf;
use std::time::Instant;

use xpoint_core::pipeline::{Pipeline, Registration};
use xpoint_core::{Descriptors, Error, Features, Result};
use xpoint_geometry::metrics::{
    accuracy_corners, corner_distances, matching_score, mean_corner_error, repeatability,
};
use xpoint_geometry::warp::Mask;

use super::cache::{pair_bar, ResultCache};
use super::nn_map::NnMapRow;
use super::reference::{self, ClassicalExtract, EvalProtocol};
use super::report::{PairResult, Report, ReportMeta};
use super::test_set::{MaterialisedPair, TestSet};
use crate::config::EvalConfig;
use crate::data::PairDataset;

/// Corner errors above this are stored as this (JSON has no infinity).
const ERROR_CAP: f64 = 1e9;

/// How [`evaluate`] runs.
#[derive(Clone, Debug, PartialEq)]
pub struct EvalOptions {
    /// Distance thresholds in pixels for every metric.
    pub thresholds: Vec<f64>,
    /// Reproduce the reference's `(H, H)` corner (fidelity §7.5).
    pub reference_compat: bool,
    /// Our measurement or the reference benchmark's (see [`EvalProtocol`]).
    pub protocol: EvalProtocol,
    /// Extraction from classical detectors' maps under [`EvalProtocol::Reference`].
    pub classical: ClassicalExtract,
    /// The JSON-lines result cache; `None` evaluates everything without one.
    pub cache: Option<PathBuf>,
    /// Show a progress bar.
    pub progress: bool,
    /// Names the run in the report and, with the config and test set, keys the cache.
    pub meta: ReportMeta,
}

impl EvalOptions {
    /// The options of an `eval` section (thresholds, corners, protocol and its classical
    /// extraction), with the cache, progress bar and report meta given; the meta's
    /// `reference_compat` and `protocol` are set from the section.
    pub fn from_config(
        cfg: &EvalConfig,
        cache: Option<PathBuf>,
        progress: bool,
        meta: ReportMeta,
    ) -> Self {
        EvalOptions {
            thresholds: cfg.thresholds_px.clone(),
            reference_compat: cfg.reference_compat,
            protocol: cfg.protocol,
            classical: ClassicalExtract {
                nms_size: cfg.nms_size,
                detection_threshold: cfg.detection_threshold as f32,
            },
            cache,
            progress,
            meta: ReportMeta {
                reference_compat: cfg.reference_compat,
                protocol: cfg.protocol,
                ..meta
            },
        }
    }
}

/// Evaluates `pipeline` on every pair of `set` (drawn from `dataset`) and aggregates the
/// report. With a cache, pairs already in it are skipped and each new result is appended as
/// it finishes, so a killed run loses at most the pair in flight. `on_pair` sees every pair
/// evaluated in this run (index, pair, registration), for example to draw it.
///
/// Memory: one pair in flight (its images, crops and masks and the pipeline's working set on
/// them; the pipeline parallelises within the pair), dropped before the next is loaded; what
/// is kept across pairs is one small [`PairResult`] row each, which the report needs.
pub fn evaluate(
    pipeline: &Pipeline,
    dataset: &dyn PairDataset,
    set: &TestSet,
    opts: &EvalOptions,
    on_pair: &mut dyn FnMut(usize, &MaterialisedPair, &Registration) -> Result<()>,
) -> Result<Report> {
    let (mut cache, mut done) = match &opts.cache {
        Some(path) => {
            let (c, d) = ResultCache::open(path, &fingerprint(set, opts)?)?;
            (Some(c), d)
        }
        None => (None, Default::default()),
    };
    let bar = pair_bar(set.pairs.len(), opts.progress);
    let mut results = Vec::with_capacity(set.pairs.len());
    for (i, tp) in set.pairs.iter().enumerate() {
        let result = match done.remove(&tp.name) {
            Some(r) => r,
            None => {
                bar.set_message(tp.name.clone());
                let pair = set.materialise(i, dataset)?;
                let (r, reg) = evaluate_pair(pipeline, &pair, opts)
                    .map_err(|e| Error::msg(format!("pair {}: {e}", tp.name)))?;
                if let Some(c) = cache.as_mut() {
                    c.append(&r)?;
                }
                on_pair(i, &pair, &reg)?;
                r
            }
        };
        results.push(result);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(Report::from_results(
        opts.meta.clone(),
        &opts.thresholds,
        &results,
    ))
}

/// Runs the pipeline on one pair and measures it (fidelity §7.5) under `opts.protocol`.
///
/// Native: keypoints outside their own image's valid mask are dropped before matching, as the
/// reference masks its probability maps; repeatability uses the keypoints rounded to pixels
/// (duplicates merged, as on the reference's probability maps); matching score and accuracy
/// use the exact positions; the pipeline's `min_inliers` holds. Reference: see
/// [`EvalProtocol::Reference`].
pub fn evaluate_pair(
    pipeline: &Pipeline,
    pair: &MaterialisedPair,
    opts: &EvalOptions,
) -> Result<(PairResult, Registration)> {
    let (w, h) = (pair.first.width(), pair.first.height());
    let thresholds = &opts.thresholds;
    let (reg, [pa, pb]) = match opts.protocol {
        EvalProtocol::Native => register_native(pipeline, pair)?,
        EvalProtocol::Reference => reference::register(pipeline, pair, &opts.classical)?,
    };
    let rep = repeatability(&pa, &pb, &pair.slots[0], &pair.slots[1], w, h, thresholds);
    let ms = matching_score(
        &reg.first.points(),
        &reg.second.points(),
        &reg.matches.matches,
        &pair.h_gt,
        w,
        h,
        thresholds,
    )?;
    let nn_map = NnMapRow::measure(
        &reg.first.points(),
        &reg.second.points(),
        &reg.matches.matches,
        &pair.h_gt,
        thresholds,
    )?;
    let corners = accuracy_corners(w, h, opts.reference_compat);
    let est = reg.homography();
    let result = PairResult {
        name: pair.name.clone(),
        keypoints: [reg.first.len(), reg.second.len()],
        matches: reg.matches.len(),
        inliers: reg.estimate.num_inliers(),
        repeatability: rep.scores(),
        ms_first: ms.first(),
        ms_second: ms.second(),
        corner_error: mean_corner_error(est, &pair.h_gt, &corners).min(ERROR_CAP),
        corner_distances: est
            .map(|e| corner_distances(e, &pair.h_gt, &corners).map(|d| d.min(ERROR_CAP))),
        homography: est.map(|e| e.to_rows()),
        reason: reg.estimate.reason.clone(),
        timings_ms: reg.timings.clone(),
        nn_map: Some(nn_map),
    };
    Ok((result, reg))
}

/// A registration with each image's keypoint pixels `(x, y)` for repeatability.
pub(super) type Registered = (Registration, [Vec<(i64, i64)>; 2]);

/// Today's path: the pipeline's detection, the keypoints outside the masks dropped, then its
/// matching and estimate; with the repeatability pixels.
fn register_native(pipeline: &Pipeline, pair: &MaterialisedPair) -> Result<Registered> {
    let t0 = Instant::now();
    let (fa, fb) = pipeline.detect_pair(&pair.first, &pair.second)?;
    let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
    let (fa, fb) = (in_mask(fa, &pair.masks[0])?, in_mask(fb, &pair.masks[1])?);
    let (pa, pb) = (pixels(&fa), pixels(&fb));
    let mut reg = pipeline.register_features(fa, fb)?;
    reg.timings.detect_ms = detect_ms;
    Ok((reg, [pa, pb]))
}

/// The pixel a keypoint falls on: NumPy-style rounding (half to even), as the reference's
/// classical detectors place keypoints on their maps.
pub(super) fn pixel_of(x: f32, y: f32) -> (i64, i64) {
    (x.round_ties_even() as i64, y.round_ties_even() as i64)
}

/// Keeps the keypoints (and descriptor rows) whose pixel is valid in `mask`.
fn in_mask(f: Features, mask: &Mask) -> Result<Features> {
    let keep: Vec<bool> = f
        .keypoints
        .iter()
        .map(|k| {
            let (x, y) = pixel_of(k.x, k.y);
            x >= 0 && y >= 0 && mask.get(x as usize, y as usize)
        })
        .collect();
    let keypoints = f
        .keypoints
        .iter()
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|(k, _)| *k)
        .collect();
    let descriptors = match &f.descriptors {
        Some(d) => {
            let mut out = Descriptors::empty(d.dim());
            for (i, _) in keep.iter().enumerate().filter(|(_, &k)| k) {
                out.push(d.row(i))?;
            }
            Some(out)
        }
        None => None,
    };
    Features::new(keypoints, descriptors)
}

/// Distinct keypoint pixels, in first-seen order.
fn pixels(f: &Features) -> Vec<(i64, i64)> {
    let mut seen = std::collections::HashSet::new();
    f.keypoints
        .iter()
        .map(|k| pixel_of(k.x, k.y))
        .filter(|p| seen.insert(*p))
        .collect()
}

/// FNV-1a over everything a cached result depends on.
fn fingerprint(set: &TestSet, opts: &EvalOptions) -> Result<String> {
    let set_json = serde_json::to_string(set)
        .map_err(|e| Error::msg(format!("cannot encode the test set: {e}")))?;
    let mut text = format!(
        "{set_json}\n{}\n{:?}\n{}",
        opts.meta.config, opts.thresholds, opts.reference_compat
    );
    // Native keys as before, so that caches of earlier runs stay valid.
    if opts.protocol == EvalProtocol::Reference {
        let c = &opts.classical;
        text += &format!(
            "\nprotocol reference {} {}",
            c.nms_size, c.detection_threshold
        );
    }
    Ok(super::cache::fingerprint_of(&text))
}
