//! Mutual nearest-neighbour matching (OpenCV's brute force `NORM_L2` with `crossCheck`, spec
//! §7.3), with optional distance and ratio filters.
//!
//! Distances come from dot products, `‖a − b‖² = ‖a‖² + ‖b‖² − 2·a·b`, computed as one matrix
//! product per block of queries; the forward and reverse nearest neighbours needed by the cross
//! check are reduced from the same block.

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, MatcherConfig};
use xpoint_core::{Descriptors, Error, Features, Match, Matcher, Matches, Result};
use xpoint_kernels::linear_rows_into;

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

xpoint_core::component! {
    name: "mnn",
    summary: "brute-force nearest neighbours with mutual (cross) check, L2 or cosine",
    example: "type: mnn\nmetric: l2\n",
    impl MatcherConfig for MnnConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            self.check()
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Matcher>> {
            Ok(Box::new(MnnMatcher::new(self.clone())?))
        }
    }
}

/// Brute-force (mutual) nearest-neighbour matcher.
#[derive(Debug, Clone)]
pub struct MnnMatcher {
    config: MnnConfig,
}

/// Queries per matrix product: the distance block (`QUERY_BLOCK × n_train` floats, 2 MB for
/// 2000 train rows) is reduced while it is still in cache.
const QUERY_BLOCK: usize = 256;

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
                if self.config.cross_check && cols[r.index] as usize != q {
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

/// Per-query best rows and, for the cross check, every train row's nearest query.
type Nearest = (Vec<RowBest>, Vec<u32>);

/// For every query its nearest and second-nearest train row (squared distances), and when
/// `reverse` is set, for every train row its nearest query.
///
/// Each block of queries is one matrix product into a buffer reused across blocks (small
/// enough to stay in L2 while it is reduced); the row and column reductions then run over it
/// in parallel.
fn nearest(
    a: &[f32],
    na: &[f32],
    b: &[f32],
    nb: &[f32],
    dim: usize,
    reverse: bool,
) -> Result<Nearest> {
    let n_train = nb.len();
    if u32::try_from(na.len()).is_err() {
        return Err(Error::msg(format!(
            "mnn matcher: {} query descriptors are more than it indexes (2^32)",
            na.len()
        )));
    }
    let mut rows = Vec::with_capacity(na.len());
    let mut col_best = vec![f32::INFINITY; if reverse { n_train } else { 0 }];
    let mut col_query = vec![u32::MAX; col_best.len()];
    let mut d = vec![0.0f32; QUERY_BLOCK.min(na.len()) * n_train];
    for q0 in (0..na.len()).step_by(QUERY_BLOCK) {
        let m = QUERY_BLOCK.min(na.len() - q0);
        let d = &mut d[..m * n_train];
        // Dot products with every train row (`m × n_train`).
        linear_rows_into(&a[q0 * dim..(q0 + m) * dim], dim, b, None, d)?;
        rows.par_extend(
            d.par_chunks_mut(n_train)
                .zip(&na[q0..q0 + m])
                .map(|(row, &nq)| {
                    for (v, &nt) in row.iter_mut().zip(nb) {
                        *v = nq + nt - 2.0 * *v;
                    }
                    row_best(row)
                }),
        );
        if reverse {
            let d = &*d;
            col_best
                .par_chunks_mut(COLUMN_RUN)
                .zip(col_query.par_chunks_mut(COLUMN_RUN))
                .enumerate()
                .for_each(|(c, (best, query))| {
                    let t0 = c * COLUMN_RUN;
                    for (q, row) in d.chunks_exact(n_train).enumerate() {
                        // `q0 + q` < na.len(), which fits in u32 (checked above).
                        columns_update(&row[t0..t0 + best.len()], (q0 + q) as u32, best, query);
                    }
                });
        }
    }
    Ok((rows, col_query))
}

/// The smallest value of `d` (+∞ when empty), with lanes the compiler can vectorise.
fn min_of(d: &[f32]) -> f32 {
    const LANES: usize = 16;
    let mut acc = [f32::INFINITY; LANES];
    let chunks = d.chunks_exact(LANES);
    let mut m = chunks
        .remainder()
        .iter()
        .fold(f32::INFINITY, |m, &v| if v < m { v } else { m });
    for c in chunks {
        for (a, &v) in acc.iter_mut().zip(c) {
            *a = if v < *a { v } else { *a };
        }
    }
    for v in acc {
        if v < m {
            m = v;
        }
    }
    m
}

/// The first smallest entry of a non-empty row of finite squared distances, and the smallest
/// of the others (the second best, equal to the best on a tie).
fn row_best(d: &[f32]) -> RowBest {
    let low = min_of(d);
    let index = d.iter().position(|&v| v == low).unwrap_or(0);
    RowBest {
        best: d[index],
        index,
        second: min_of(&d[..index]).min(min_of(&d[index + 1..])),
    }
}

/// Folds one query's distances to a run of train rows into their nearest queries so far.
/// Queries arrive in increasing order and only a strictly smaller distance replaces: ties go
/// to the lower query index.
fn columns_update(d: &[f32], q: u32, best: &mut [f32], query: &mut [u32]) {
    for ((&v, b), i) in d.iter().zip(best.iter_mut()).zip(query.iter_mut()) {
        let closer = v < *b;
        *b = if closer { v } else { *b };
        *i = if closer { q } else { *i };
    }
}

#[cfg(test)]
mod tests;
