//! Mutual nearest-neighbour matching (OpenCV's brute force `NORM_L2` with `crossCheck`, spec
//! §7.3), with optional distance and ratio filters.
//!
//! Distances come from dot products, `‖a − b‖² = ‖a‖² + ‖b‖² − 2·a·b`, computed in blocks of
//! queries (parallel with rayon) against tiles of the train set so that both stay in cache. The
//! reverse nearest neighbours needed by the cross check are reduced in the same pass.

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

/// Queries per parallel work item: large enough to amortise the train tile loads.
const QUERY_BLOCK: usize = 32;
/// Train rows per tile, sized so one tile of 256-D f32 rows stays in L2 cache.
const TRAIN_TILE: usize = 128;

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
        let (rows, cols) = nearest(&a, &na, &b, &nb, dim, self.config.cross_check);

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

/// For every query its nearest and second-nearest train row (squared distances), and when
/// `reverse` is set, for every train row its nearest query as `(d², index)`.
fn nearest(
    a: &[f32],
    na: &[f32],
    b: &[f32],
    nb: &[f32],
    dim: usize,
    reverse: bool,
) -> (Vec<RowBest>, Vec<(f32, usize)>) {
    let n_train = nb.len();
    let empty = RowBest {
        best: f32::INFINITY,
        index: 0,
        second: f32::INFINITY,
    };
    let mut rows = vec![empty; na.len()];
    let no_cols = || vec![(f32::INFINITY, usize::MAX); if reverse { n_train } else { 0 }];
    let cols = rows
        .par_chunks_mut(QUERY_BLOCK)
        .enumerate()
        .fold(no_cols, |mut cols, (blk, out)| {
            let q0 = blk * QUERY_BLOCK;
            let mut dots = [[0f32; 4]; 2];
            for t0 in (0..n_train).step_by(TRAIN_TILE) {
                let t1 = (t0 + TRAIN_TILE).min(n_train);
                // Two queries at a time: each loaded train chunk serves both.
                for (pair, rows2) in out.chunks_mut(2).enumerate() {
                    let q = q0 + 2 * pair;
                    let nq = rows2.len();
                    let qa = &a[q * dim..(q + nq) * dim];
                    let mut j = t0;
                    while j < t1 {
                        let m = (t1 - j).min(4);
                        dot_block(qa, &b[j * dim..(j + m) * dim], dim, nq, m, &mut dots);
                        for (k, row) in rows2.iter_mut().enumerate() {
                            for (o, dot) in dots[k][..m].iter().enumerate() {
                                let t = j + o;
                                let d2 = na[q + k] + nb[t] - 2.0 * dot;
                                if d2 < row.best {
                                    row.second = row.best;
                                    row.best = d2;
                                    row.index = t;
                                } else if d2 < row.second {
                                    row.second = d2;
                                }
                                // Ties go to the lower query index, as a sequential scan would.
                                if reverse && (d2, q + k) < cols[t] {
                                    cols[t] = (d2, q + k);
                                }
                            }
                        }
                        j += m;
                    }
                }
            }
            cols
        })
        .reduce(no_cols, |mut x, y| {
            for (a, b) in x.iter_mut().zip(y) {
                if b < *a {
                    *a = b;
                }
            }
            x
        });
    (rows, cols)
}

/// Dot products of `nq ≤ 2` consecutive query rows with `m ≤ 4` consecutive train rows into
/// `out[query][train]`. The full 2 × 4 case keeps its 8 four-lane accumulators in vector
/// registers (float sums do not reassociate, so the lanes are spelled out).
#[inline]
fn dot_block(
    queries: &[f32],
    rows: &[f32],
    dim: usize,
    nq: usize,
    m: usize,
    out: &mut [[f32; 4]; 2],
) {
    const L: usize = 4;
    if nq == 2 && m == 4 {
        let (q0, q1) = queries.split_at(dim);
        let (r0, rest) = rows.split_at(dim);
        let (r1, rest) = rest.split_at(dim);
        let (r2, r3) = rest.split_at(dim);
        let mut acc = [[[0f32; L]; 4]; 2];
        let lanes = q0
            .chunks_exact(L)
            .zip(q1.chunks_exact(L))
            .zip(r0.chunks_exact(L).zip(r1.chunks_exact(L)))
            .zip(r2.chunks_exact(L).zip(r3.chunks_exact(L)));
        for (((a0, a1), (c0, c1)), (c2, c3)) in lanes {
            for l in 0..L {
                acc[0][0][l] += a0[l] * c0[l];
                acc[0][1][l] += a0[l] * c1[l];
                acc[0][2][l] += a0[l] * c2[l];
                acc[0][3][l] += a0[l] * c3[l];
                acc[1][0][l] += a1[l] * c0[l];
                acc[1][1][l] += a1[l] * c1[l];
                acc[1][2][l] += a1[l] * c2[l];
                acc[1][3][l] += a1[l] * c3[l];
            }
        }
        let tail = dim - dim % L;
        for (k, qk) in [q0, q1].iter().enumerate() {
            for (o, r) in [r0, r1, r2, r3].iter().enumerate() {
                let t: f32 = qk[tail..].iter().zip(&r[tail..]).map(|(x, y)| x * y).sum();
                out[k][o] = acc[k][o].iter().sum::<f32>() + t;
            }
        }
        return;
    }
    for (k, qk) in queries.chunks_exact(dim).take(nq).enumerate() {
        for (o, r) in rows.chunks_exact(dim).take(m).enumerate() {
            let mut acc = [0f32; L];
            for (x, y) in qk.chunks_exact(L).zip(r.chunks_exact(L)) {
                for l in 0..L {
                    acc[l] += x[l] * y[l];
                }
            }
            let tail = dim - dim % L;
            let t: f32 = qk[tail..].iter().zip(&r[tail..]).map(|(x, y)| x * y).sum();
            out[k][o] = acc.iter().sum::<f32>() + t;
        }
    }
}

#[cfg(test)]
#[path = "mnn_tests.rs"]
mod tests;
