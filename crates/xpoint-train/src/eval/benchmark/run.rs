//! Registering every pair of a benchmark and scoring it: per-pair rows (cached, so a run
//! resumes), the success count at a threshold, and the success-rate curve.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xpoint_core::pipeline::{Pipeline, Registration, Timings};
use xpoint_core::{Error, Image, Result};
use xpoint_geometry::metrics::{landmark_rmse, mean};

use super::spec::{Benchmark, BenchmarkPair, GroundTruth};
use crate::eval::cache::{fingerprint_of, pair_bar, CachedRow, ResultCache};

/// The `format` tag of a benchmark report.
pub const BENCHMARK_REPORT_FORMAT: &str = "xpoint-benchmark-report";

/// Errors above this are stored as this (JSON has no infinity).
const ERROR_CAP: f64 = 1e9;

/// How [`evaluate_benchmark`] runs and scores.
#[derive(Clone, Debug, PartialEq)]
pub struct BenchmarkOptions {
    /// A pair succeeds when its error is below this, in pixels (10).
    pub success_px: f64,
    /// Landmarks needed to score a pair by them rather than by `H` (5).
    pub min_landmarks: usize,
    /// Thresholds of the success-rate curve.
    pub curve_px: Vec<f64>,
    /// The JSON-lines row cache; `None` registers everything without one.
    pub cache: Option<PathBuf>,
    /// Show a progress bar.
    pub progress: bool,
    /// The run's name in tables and legends.
    pub label: String,
    /// The resolved config (recorded, and part of the cache key).
    pub config: String,
}

impl Default for BenchmarkOptions {
    fn default() -> Self {
        BenchmarkOptions {
            success_px: 10.0,
            min_landmarks: 5,
            curve_px: (1..=20).map(f64::from).collect(),
            cache: None,
            progress: false,
            label: "run".into(),
            config: String::new(),
        }
    }
}

/// What one pair gave.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkRow {
    /// The pair's name.
    pub name: String,
    /// `landmarks` (RMSE) or `corners` (mean corner error against `H`).
    pub scored_by: String,
    /// The error in pixels; `None` without an estimate (capped at 10⁹).
    pub error: Option<f64>,
    /// Keypoints found in each image.
    pub keypoints: [usize; 2],
    /// Putative matches.
    pub matches: usize,
    /// Inliers of the estimate (0 without one).
    pub inliers: usize,
    /// The estimate (first → second), row-major.
    #[serde(rename = "H")]
    pub homography: Option<[[f64; 3]; 3]>,
    /// Why there is no estimate.
    pub reason: Option<String>,
    /// Stage times in milliseconds.
    pub timings_ms: Timings,
}

impl CachedRow for BenchmarkRow {
    fn key(&self) -> &str {
        &self.name
    }
}

/// The benchmark's headline numbers.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkSummary {
    /// Pairs registered.
    pub pairs: usize,
    /// Pairs with an error below the success threshold.
    pub successes: usize,
    /// `successes / pairs`.
    pub success_rate: f64,
    /// Mean error over the successful pairs.
    pub mean_rmse_success: Option<f64>,
    /// Median error over every pair, a failure counting as infinite; `None` when the median
    /// pair failed.
    pub median_rmse: Option<f64>,
}

/// `OUT/report.json` of a benchmark run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkReport {
    /// Always [`BENCHMARK_REPORT_FORMAT`].
    pub format: String,
    /// The run's name.
    pub label: String,
    /// The benchmark folder.
    pub source: String,
    /// The resolved config.
    pub config: String,
    /// The success threshold in pixels.
    pub success_px: f64,
    /// The headline numbers.
    pub benchmark: BenchmarkSummary,
    /// `(threshold, success rate)` points.
    pub accuracy: Vec<(f64, f64)>,
    /// Mean registration time per pair in milliseconds (detection, matching, estimation).
    pub mean_ms: f64,
    /// One row per pair, in benchmark order.
    pub rows: Vec<BenchmarkRow>,
}

impl BenchmarkReport {
    /// Aggregates rows.
    pub fn from_rows(
        opts: &BenchmarkOptions,
        source: &Path,
        rows: Vec<BenchmarkRow>,
    ) -> BenchmarkReport {
        let errors: Vec<f64> = rows
            .iter()
            .map(|r| r.error.unwrap_or(f64::INFINITY))
            .collect();
        let rate = |th: f64| {
            let n = errors.iter().filter(|&&e| e < th).count();
            if errors.is_empty() {
                0.0
            } else {
                n as f64 / errors.len() as f64
            }
        };
        let ok: Vec<f64> = errors
            .iter()
            .copied()
            .filter(|&e| e < opts.success_px)
            .collect();
        let ms: Vec<f64> = rows
            .iter()
            .map(|r| r.timings_ms.detect_ms + r.timings_ms.match_ms + r.timings_ms.estimate_ms)
            .collect();
        BenchmarkReport {
            format: BENCHMARK_REPORT_FORMAT.into(),
            label: opts.label.clone(),
            source: source.display().to_string(),
            config: opts.config.clone(),
            success_px: opts.success_px,
            benchmark: BenchmarkSummary {
                pairs: rows.len(),
                successes: ok.len(),
                success_rate: rate(opts.success_px),
                mean_rmse_success: mean(&ok),
                median_rmse: median(&errors).filter(|m| m.is_finite()),
            },
            accuracy: opts.curve_px.iter().map(|&t| (t, rate(t))).collect(),
            mean_ms: mean(&ms).unwrap_or(0.0),
            rows,
        }
    }

    /// Writes the report as JSON, atomically.
    pub fn save(&self, path: impl AsRef<Path>) -> Result<()> {
        xpoint_core::io::write_json_atomic(path, self)
    }

    /// Reads a report written by [`BenchmarkReport::save`].
    pub fn load(path: impl AsRef<Path>) -> Result<BenchmarkReport> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        let r: BenchmarkReport = serde_json::from_str(&text)
            .map_err(|e| Error::msg(format!("{}: not a benchmark report: {e}", path.display())))?;
        if r.format != BENCHMARK_REPORT_FORMAT {
            return Err(Error::msg(format!(
                "{}: format `{}`, expected `{BENCHMARK_REPORT_FORMAT}`",
                path.display(),
                r.format
            )));
        }
        Ok(r)
    }
}

/// The median (mean of the middle two for an even count); `None` for no values.
fn median(values: &[f64]) -> Option<f64> {
    let mut v = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(v[n / 2]),
        _ => Some(0.5 * (v[n / 2 - 1] + v[n / 2])),
    }
}

/// A loaded benchmark pair.
pub struct LoadedPair<'a> {
    /// The pair as listed.
    pub pair: &'a BenchmarkPair,
    /// Its first image.
    pub first: Image,
    /// Its second image.
    pub second: Image,
}

/// Registers and scores every pair of `bench`. With a cache, pairs already in it are not
/// registered again and each new row is appended as it finishes. `on_pair` sees every pair
/// registered in this run, for example to draw it.
///
/// Memory: one pair in flight (its two images and the pipeline's working set on them),
/// dropped before the next is loaded; across pairs only the ground truths and one small
/// [`BenchmarkRow`] each are kept.
pub fn evaluate_benchmark(
    pipeline: &Pipeline,
    bench: &Benchmark,
    opts: &BenchmarkOptions,
    on_pair: &mut dyn FnMut(usize, &LoadedPair, &Registration) -> Result<()>,
) -> Result<BenchmarkReport> {
    if !(opts.success_px.is_finite() && opts.success_px > 0.0) {
        return Err(Error::invalid(
            "success_px",
            opts.success_px,
            "must be a positive number of pixels",
        ));
    }
    // Every ground truth is checked before the first registration.
    let truths = bench
        .pairs
        .iter()
        .map(|p| p.ground_truth(opts.min_landmarks))
        .collect::<Result<Vec<_>>>()?;
    let (mut cache, mut done) = match &opts.cache {
        Some(path) => {
            let (c, d) = ResultCache::open::<BenchmarkRow>(path, &fingerprint(bench, opts)?)?;
            (Some(c), d)
        }
        None => (None, Default::default()),
    };
    let bar = pair_bar(bench.pairs.len(), opts.progress);
    let mut rows = Vec::with_capacity(bench.pairs.len());
    for (i, (pair, truth)) in bench.pairs.iter().zip(&truths).enumerate() {
        let row = match done.remove(&pair.name) {
            Some(r) => r,
            None => {
                bar.set_message(pair.name.clone());
                let loaded = load_pair(bench, pair)?;
                let reg = pipeline
                    .register(&loaded.first, &loaded.second)
                    .map_err(|e| Error::msg(format!("pair {}: {e}", pair.name)))?;
                let row = score(&loaded, truth, &reg)?;
                if let Some(c) = cache.as_mut() {
                    c.append(&row)?;
                }
                on_pair(i, &loaded, &reg)?;
                row
            }
        };
        rows.push(row);
        bar.inc(1);
    }
    bar.finish_and_clear();
    Ok(BenchmarkReport::from_rows(opts, &bench.dir, rows))
}

/// Loads both images of `pair`; errors name the file.
pub fn load_pair<'a>(bench: &Benchmark, pair: &'a BenchmarkPair) -> Result<LoadedPair<'a>> {
    Ok(LoadedPair {
        pair,
        first: Image::load(bench.dir.join(&pair.first))?,
        second: Image::load(bench.dir.join(&pair.second))?,
    })
}

/// The row of one registered pair.
pub fn score(loaded: &LoadedPair, truth: &GroundTruth, reg: &Registration) -> Result<BenchmarkRow> {
    let est = reg.homography();
    let (scored_by, error) = match truth {
        GroundTruth::Landmarks { first, second } => (
            "landmarks",
            landmark_rmse(est, first, second)
                .map_err(|e| Error::msg(format!("pair {}: {e}", loaded.pair.name)))?,
        ),
        GroundTruth::Homography(h) => (
            "corners",
            est.map(|e| e.image_corner_error(h, loaded.first.width(), loaded.first.height())),
        ),
    };
    let error = error.map(|e| {
        if e.is_finite() {
            e.min(ERROR_CAP)
        } else {
            ERROR_CAP
        }
    });
    Ok(BenchmarkRow {
        name: loaded.pair.name.clone(),
        scored_by: scored_by.into(),
        error,
        keypoints: [reg.first.len(), reg.second.len()],
        matches: reg.matches.len(),
        inliers: reg.estimate.num_inliers(),
        homography: est.map(|e| e.to_rows()),
        reason: reg.estimate.reason.clone(),
        timings_ms: reg.timings.clone(),
    })
}

/// The cache key: what a cached row depends on: the pair list, the config and the scoring.
fn fingerprint(bench: &Benchmark, opts: &BenchmarkOptions) -> Result<String> {
    let pairs = serde_json::to_string(&bench.pairs)
        .map_err(|e| Error::msg(format!("cannot encode the benchmark: {e}")))?;
    let text = format!("{pairs}\n{}\n{}", opts.config, opts.min_landmarks);
    Ok(fingerprint_of(&text))
}
