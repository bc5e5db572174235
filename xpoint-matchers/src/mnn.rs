//! Mutual nearest-neighbour matching (OpenCV's brute force `NORM_L2` with `crossCheck`, spec
//! §7.3), with optional distance and ratio filters.
//!
//! Distances come from dot products, `‖a − b‖² = ‖a‖² + ‖b‖² − 2·a·b`, computed as one matrix
//! product per block of queries; the forward and reverse nearest neighbours needed by the cross
//! check are reduced from the same block.

use candle_core::{Device, Tensor};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, MatcherConfig};
use xpoint_core::{Descriptors, Error, Features, Match, Matcher, Matches, Result};

xpoint_core::register_component!(
    Matcher,
    "mnn",
    "brute-force nearest neighbours with mutual (cross) check, L2 or cosine",
    "type: mnn\nmetric: l2\n"
);

/// The descriptor distance.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Metric {
    /// Euclidean distance `‖a − b‖`.
    #[default]
    L2,
    /// `1 − cos(a, b)`; a zero descriptor counts as orthogonal to everything.
    Cosine,
}

/// Config of [`MnnMatcher`] (`type: mnn`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MnnConfig {
    /// Distance between descriptors.
    pub metric: Metric,
    /// Keep a match only when each side is the other's nearest neighbour (default true).
    pub cross_check: bool,
    /// Drop matches whose distance exceeds this (in the metric's units).
    pub max_distance: Option<f32>,
    /// Lowe's ratio test: keep a match only when best < ratio × second best distance.
    pub ratio: Option<f32>,
}

impl Default for MnnConfig {
    fn default() -> Self {
        MnnConfig {
            metric: Metric::L2,
            cross_check: true,
            max_distance: None,
            ratio: None,
        }
    }
}

impl MnnConfig {
    /// Checks the value ranges; errors name the key.
    pub fn check(&self) -> Result<()> {
        if let Some(d) = self.max_distance {
            if !(d.is_finite() && d >= 0.0) {
                return Err(Error::invalid(
                    "max_distance",
                    d,
                    "must be finite and non-negative",
                ));
            }
        }
        if let Some(r) = self.ratio {
            if !(r > 0.0 && r <= 1.0) {
                return Err(Error::invalid("ratio", r, "must be in (0, 1]"));
            }
        }
        Ok(())
    }
}

#[typetag::serde(name = "mnn")]
impl MatcherConfig for MnnConfig {
    fn validate(&self, _ctx: &BuildContext) -> Result<()> {
        self.check()
    }

    fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Matcher>> {
        Ok(Box::new(MnnMatcher::new(self.clone())?))
    }
}

/// Brute-force (mutual) nearest-neighbour matcher.
#[derive(Debug, Clone)]
pub struct MnnMatcher {
    config: MnnConfig,
}

/// Queries per matrix product: bounds the distance block to `QUERY_BLOCK × n_train` floats.
const QUERY_BLOCK: usize = 1024;

/// Train columns per task of the reverse (cross-check) reduction.
const COLUMN_RUN: usize = 256;

/// The best and second-best squared distance of one query.
#[derive(Clone, Copy, Debug)]
struct RowBest {
    best: f32,
    index: usize,
    second: f32,
}

impl MnnMatcher {
    /// A matcher for a validated `config`.
    pub fn new(config: MnnConfig) -> Result<Self> {
        config.check()?;
        Ok(MnnMatcher { config })
    }

    /// The config it runs with.
    pub fn config(&self) -> &MnnConfig {
        &self.config
    }

    fn distance(&self, d2: f32) -> f32 {
        let d2 = d2.max(0.0);
        match self.config.metric {
            Metric::L2 => d2.sqrt(),
            // For unit vectors ‖a − b‖² = 2 − 2 cos.
            Metric::Cosine => (0.5 * d2).min(2.0),
        }
    }
}

impl Matcher for MnnMatcher {
    /// Matches in query order. Empty feature sets give no matches; features without
    /// descriptors, descriptors of different dimensions, rows that do not match the
    /// keypoints, or non-finite values are errors.
    fn match_features(&self, first: &Features, second: &Features) -> Result<Matches> {
        if first.is_empty() || second.is_empty() {
            return Ok(Matches::default());
        }
        let a = descriptors_of(first, "first")?;
        let b = descriptors_of(second, "second")?;
        if a.dim() != b.dim() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "descriptor dims differ: first features have {}, second features have {}",
                    a.dim(),
                    b.dim()
                ),
            });
        }
        let cosine = self.config.metric == Metric::Cosine;
        let dim = a.dim();
        let (a, na) = prepare(a, cosine);
        let (b, nb) = prepare(b, cosine);
        let (rows, cols) = nearest(&a, &na, &b, &nb, dim, self.config.cross_check)?;

        let matches = rows
            .iter()
            .enumerate()
            .filter_map(|(q, r)| {
                if self.config.cross_check && cols[r.index].1 != q {
                    return None;
                }
                let distance = self.distance(r.best);
                if let Some(ratio) = self.config.ratio {
                    if r.second.is_finite() && distance >= ratio * self.distance(r.second) {
                        return None;
                    }
                }
                if self.config.max_distance.is_some_and(|m| distance > m) {
                    return None;
                }
                Some(Match {
                    query: q,
                    train: r.index,
                    distance,
                })
            })
            .collect();
        Ok(Matches { matches })
    }
}

fn descriptors_of<'a>(f: &'a Features, which: &str) -> Result<&'a Descriptors> {
    let d = f.descriptors.as_ref().ok_or_else(|| {
        Error::msg(format!(
            "mnn matcher: {which} features have no descriptors ({} keypoints); use a detector that describes",
            f.len()
        ))
    })?;
    if d.len() != f.len() {
        return Err(Error::SizeMismatch {
            what: format!(
                "{which} features: {} keypoints but {} descriptor rows",
                f.len(),
                d.len()
            ),
        });
    }
    if let Some(i) = d.as_slice().iter().position(|v| !v.is_finite()) {
        return Err(Error::NonFinite(format!(
            "{which} descriptors, row {}",
            i / d.dim()
        )));
    }
    Ok(d)
}

/// The rows to take dot products of, and their squared norms. Cosine works on unit rows with
/// norms forced to 1, which also makes zero rows orthogonal to everything.
fn prepare(d: &Descriptors, cosine: bool) -> (std::borrow::Cow<'_, [f32]>, Vec<f32>) {
    let dim = d.dim();
    let norms: Vec<f32> = d
        .as_slice()
        .chunks_exact(dim)
        .map(|r| r.iter().map(|v| v * v).sum())
        .collect();
    if !cosine {
        return (std::borrow::Cow::Borrowed(d.as_slice()), norms);
    }
    let mut unit = d.as_slice().to_vec();
    for (row, n) in unit.chunks_exact_mut(dim).zip(&norms) {
        if *n > 0.0 {
            let inv = 1.0 / n.sqrt();
            row.iter_mut().for_each(|v| *v *= inv);
        }
    }
    (std::borrow::Cow::Owned(unit), vec![1.0; norms.len()])
}

/// Per-query best rows and, for the cross check, per-train-row `(d², nearest query)`.
type Nearest = (Vec<RowBest>, Vec<(f32, usize)>);

/// For every query its nearest and second-nearest train row (squared distances), and when
/// `reverse` is set, for every train row its nearest query as `(d², index)`.
///
/// The dot products come from one matrix product per block of queries (candle's CPU GEMM,
/// which is multi-threaded and vectorised); the row and column reductions run in parallel.
fn nearest(
    a: &[f32],
    na: &[f32],
    b: &[f32],
    nb: &[f32],
    dim: usize,
    reverse: bool,
) -> Result<Nearest> {
    let n_train = nb.len();
    let device = Device::Cpu;
    let bt = Tensor::from_slice(b, (n_train, dim), &device)?
        .t()?
        .contiguous()?;
    let mut rows = Vec::with_capacity(na.len());
    let mut cols = vec![(f32::INFINITY, usize::MAX); if reverse { n_train } else { 0 }];
    for q0 in (0..na.len()).step_by(QUERY_BLOCK) {
        let q1 = (q0 + QUERY_BLOCK).min(na.len());
        let block = Tensor::from_slice(&a[q0 * dim..q1 * dim], (q1 - q0, dim), &device)?;
        let dots: Vec<f32> = block.matmul(&bt)?.flatten_all()?.to_vec1()?;
        let d2 = |q: usize, t: usize| na[q0 + q] + nb[t] - 2.0 * dots[q * n_train + t];
        rows.par_extend((0..q1 - q0).into_par_iter().map(|q| {
            let mut r = RowBest {
                best: f32::INFINITY,
                index: 0,
                second: f32::INFINITY,
            };
            for t in 0..n_train {
                let d = d2(q, t);
                if d < r.best {
                    r.second = r.best;
                    r.best = d;
                    r.index = t;
                } else if d < r.second {
                    r.second = d;
                }
            }
            r
        }));
        if reverse {
            // Each task owns a run of train columns and walks the block's rows in order, so
            // the distances are read row by row.
            cols.par_chunks_mut(COLUMN_RUN)
                .enumerate()
                .for_each(|(c, run)| {
                    let t0 = c * COLUMN_RUN;
                    for q in 0..q1 - q0 {
                        // Rows in increasing order with a strict `<`: ties go to the lower
                        // query index.
                        for (k, best) in run.iter_mut().enumerate() {
                            let d = d2(q, t0 + k);
                            if d < best.0 {
                                *best = (d, q0 + q);
                            }
                        }
                    }
                });
        }
    }
    Ok((rows, cols))
}

#[cfg(test)]
#[path = "mnn_tests.rs"]
mod tests;
