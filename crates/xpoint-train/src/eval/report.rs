//! Per-pair results and the report aggregated from them.

use std::path::Path;

use serde::{Deserialize, Serialize};
use xpoint_core::pipeline::Timings;
use xpoint_core::{Error, Result};

use super::nn_map::{pooled_curves, NnMapRow};
use super::reference::EvalProtocol;
use xpoint_geometry::metrics::PrCurve;
use xpoint_geometry::metrics::{
    homography_accuracy, mean, mean_defined, mean_matching_score, per_corner_accuracy,
};

/// The `format` tag of a report file.
pub const REPORT_FORMAT: &str = "xpoint-eval-report";

/// Everything measured on one pair (one line of the result cache).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PairResult {
    /// The pair's name.
    pub name: String,
    /// Keypoints inside each image's valid mask.
    pub keypoints: [usize; 2],
    /// Putative matches.
    pub matches: usize,
    /// Inliers of the estimate (0 without one).
    pub inliers: usize,
    /// Repeatability per threshold (`None`: no keypoint warped into bounds; skipped).
    pub repeatability: Vec<Option<f64>>,
    /// `MS_first` per threshold.
    pub ms_first: Vec<f64>,
    /// `MS_second` per threshold.
    pub ms_second: Vec<f64>,
    /// Mean corner error in pixels (999 without an estimate; capped at 1e9).
    pub corner_error: f64,
    /// The four corner errors, with an estimate.
    pub corner_distances: Option<[f64; 4]>,
    /// The estimate (first → second), row-major.
    #[serde(rename = "H")]
    pub homography: Option<[[f64; 3]; 3]>,
    /// Why there is no estimate.
    pub reason: Option<String>,
    /// Stage times in milliseconds.
    pub timings_ms: Timings,
    /// What NN-mAP needs of the matches (absent in rows cached before it was measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub nn_map: Option<NnMapRow>,
}

impl super::cache::CachedRow for PairResult {
    fn key(&self) -> &str {
        &self.name
    }
}

/// The metrics at one threshold.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdRow {
    /// The threshold in pixels.
    pub threshold_px: f64,
    /// Mean repeatability over the pairs that had keypoints in bounds.
    pub repeatability: Option<f64>,
    /// `½ (mean MS_first + mean MS_second)`.
    pub matching_score: Option<f64>,
    /// Mean `MS_first`.
    pub matching_score_first: Option<f64>,
    /// Mean `MS_second`.
    pub matching_score_second: Option<f64>,
    /// Fraction of pairs whose mean corner error is below the threshold (the reference's).
    pub homography_accuracy: Option<f64>,
    /// The paper's variant: mean fraction of corners within the threshold.
    pub homography_accuracy_per_corner: Option<f64>,
    /// Descriptor NN-mAP: ½ (AP first → second + AP second → first), the matches of all
    /// pairs ranked together by descriptor distance (fidelity §7.5).
    #[serde(default)]
    pub nn_map: Option<f64>,
    /// Correct matches / matches, pooled over the pairs, mean of the two directions.
    #[serde(default)]
    pub precision: Option<f64>,
    /// Correct matches / ground-truth correspondences, pooled, mean of the two directions.
    #[serde(default)]
    pub recall: Option<f64>,
}

/// Means over the pairs.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Means {
    /// Keypoints in the first image.
    pub keypoints_first: f64,
    /// Keypoints in the second image.
    pub keypoints_second: f64,
    /// Putative matches.
    pub matches: f64,
    /// Inliers.
    pub inliers: f64,
    /// Detection of both images, ms.
    pub detect_ms: f64,
    /// Matching, ms.
    pub match_ms: f64,
    /// Estimation, ms.
    pub estimate_ms: f64,
    /// All stages, ms.
    pub total_ms: f64,
}

/// An evaluation report.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Report {
    /// Always [`REPORT_FORMAT`].
    pub format: String,
    /// A short name for tables and legends.
    pub label: String,
    /// The test-set file.
    pub test_set: String,
    /// The dataset the pairs came from.
    pub dataset: String,
    /// The resolved pipeline config (YAML).
    pub config: String,
    /// Whether the reference's corner typo was reproduced.
    pub reference_compat: bool,
    /// The evaluation protocol (reports written before it existed were `native`).
    #[serde(default)]
    pub protocol: EvalProtocol,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Pairs that counted for repeatability.
    pub repeatability_pairs: usize,
    /// Pairs with an estimate.
    pub estimated: usize,
    /// Mean corner error over the pairs with an estimate.
    pub mean_corner_error_estimated: Option<f64>,
    /// One row per threshold.
    pub table: Vec<ThresholdRow>,
    /// Mean counts and timings.
    pub means: Means,
    /// The pooled precision/recall curves at [`PR_THRESHOLD_PX`] (absent when not measured).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub precision_recall: Option<PrCurves>,
}

/// Threshold of the precision/recall curves a report keeps: the paper's 5 px.
pub const PR_THRESHOLD_PX: f64 = 5.0;

/// Points kept of each curve, evenly spaced in rank (the last one always kept).
const PR_POINTS: usize = 200;

/// Precision against recall for both directions, as `[recall, precision]` points.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PrCurves {
    /// The threshold in pixels.
    pub threshold_px: f64,
    /// First → second.
    pub first: Vec<[f64; 2]>,
    /// Second → first.
    pub second: Vec<[f64; 2]>,
}

impl PrCurves {
    fn of(th: f64, [a, b]: &[PrCurve; 2]) -> Self {
        let thin = |c: &PrCurve| -> Vec<[f64; 2]> {
            let n = c.precision.len();
            let step = n.div_ceil(PR_POINTS).max(1);
            (0..n)
                .filter(|k| k % step == step - 1 || k + 1 == n)
                .map(|k| [c.recall[k], c.precision[k]])
                .collect()
        };
        PrCurves {
            threshold_px: th,
            first: thin(a),
            second: thin(b),
        }
    }
}

/// Where a report came from (everything but the results).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ReportMeta {
    /// See [`Report::label`].
    pub label: String,
    /// See [`Report::test_set`].
    pub test_set: String,
    /// See [`Report::dataset`].
    pub dataset: String,
    /// See [`Report::config`].
    pub config: String,
    /// See [`Report::reference_compat`].
    pub reference_compat: bool,
    /// See [`Report::protocol`].
    pub protocol: EvalProtocol,
}

impl Report {
    /// Aggregates per-pair `results` measured at `thresholds`.
    pub fn from_results(meta: ReportMeta, thresholds: &[f64], results: &[PairResult]) -> Report {
        let col = |f: &dyn Fn(&PairResult) -> f64| -> f64 {
            mean(&results.iter().map(f).collect::<Vec<_>>()).unwrap_or(0.0)
        };
        let errors: Vec<f64> = results.iter().map(|r| r.corner_error).collect();
        let corners: Vec<Option<[f64; 4]>> = results.iter().map(|r| r.corner_distances).collect();
        let evidence: Vec<Option<&NnMapRow>> = results.iter().map(|r| r.nn_map.as_ref()).collect();
        let table = thresholds
            .iter()
            .enumerate()
            .map(|(i, &th)| {
                let rep: Vec<Option<f64>> = results
                    .iter()
                    .map(|r| r.repeatability.get(i).copied().flatten())
                    .collect();
                let msf: Vec<f64> = results
                    .iter()
                    .filter_map(|r| r.ms_first.get(i).copied())
                    .collect();
                let mss: Vec<f64> = results
                    .iter()
                    .filter_map(|r| r.ms_second.get(i).copied())
                    .collect();
                let curves = pooled_curves(&evidence, i, th);
                let both =
                    |f: fn(&PrCurve) -> f64| curves.as_ref().map(|[a, b]| 0.5 * (f(a) + f(b)));
                ThresholdRow {
                    threshold_px: th,
                    nn_map: both(|c| c.average_precision),
                    precision: both(PrCurve::precision_all),
                    recall: both(PrCurve::recall_all),
                    repeatability: mean_defined(&rep),
                    matching_score: mean_matching_score(&msf, &mss),
                    matching_score_first: mean(&msf),
                    matching_score_second: mean(&mss),
                    homography_accuracy: homography_accuracy(&errors, th),
                    homography_accuracy_per_corner: per_corner_accuracy(&corners, th),
                }
            })
            .collect();
        let precision_recall = thresholds
            .iter()
            .position(|&t| (t - PR_THRESHOLD_PX).abs() < 1e-9)
            .and_then(|i| pooled_curves(&evidence, i, PR_THRESHOLD_PX))
            .map(|c| PrCurves::of(PR_THRESHOLD_PX, &c));
        let estimated: Vec<f64> = results
            .iter()
            .filter(|r| r.homography.is_some())
            .map(|r| r.corner_error)
            .collect();
        fn t(r: &PairResult) -> &Timings {
            &r.timings_ms
        }
        Report {
            format: REPORT_FORMAT.into(),
            label: meta.label,
            test_set: meta.test_set,
            dataset: meta.dataset,
            config: meta.config,
            reference_compat: meta.reference_compat,
            protocol: meta.protocol,
            pairs: results.len(),
            repeatability_pairs: results
                .iter()
                .filter(|r| r.repeatability.first().copied().flatten().is_some())
                .count(),
            estimated: estimated.len(),
            mean_corner_error_estimated: mean(&estimated),
            table,
            means: Means {
                keypoints_first: col(&|r| r.keypoints[0] as f64),
                keypoints_second: col(&|r| r.keypoints[1] as f64),
                matches: col(&|r| r.matches as f64),
                inliers: col(&|r| r.inliers as f64),
                detect_ms: col(&|r| t(r).detect_ms),
                match_ms: col(&|r| t(r).match_ms),
                estimate_ms: col(&|r| t(r).estimate_ms),
                total_ms: col(&|r| t(r).detect_ms + t(r).match_ms + t(r).estimate_ms),
            },
            precision_recall,
        }
    }

    /// The row at `threshold_px`, if it was measured.
    pub fn at(&self, threshold_px: f64) -> Option<&ThresholdRow> {
        self.table
            .iter()
            .find(|r| (r.threshold_px - threshold_px).abs() < 1e-9)
    }

    /// `(threshold, homography accuracy)` for every threshold with a value.
    pub fn accuracy_curve(&self) -> Vec<(f64, f64)> {
        self.table
            .iter()
            .filter_map(|r| Some((r.threshold_px, r.homography_accuracy?)))
            .collect()
    }

    /// Writes the report as JSON, atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        xpoint_core::io::write_json_atomic(path, self)
    }

    /// Reads a report written by [`Report::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<Report> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let r: Report = serde_json::from_str(&text).map_err(|e| {
            Error::msg(format!("{}: not an evaluation report: {e}", path.display()))
        })?;
        if r.format != REPORT_FORMAT {
            return Err(Error::msg(format!(
                "{}: format `{}`, expected `{REPORT_FORMAT}`",
                path.display(),
                r.format
            )));
        }
        Ok(r)
    }
}
