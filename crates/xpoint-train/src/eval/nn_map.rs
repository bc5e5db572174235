//! NN-mAP and precision/recall of descriptors in the evaluation (fidelity §7.5): what each pair
//! keeps of its matches (one cached row each) and the pooled curves the report gives.
//!
//! The reference pools: all pairs' matches are ranked together by descriptor distance and the
//! ground-truth counts summed, so a pair keeps every match's distance and error and its
//! ground-truth count per threshold, not a per-pair score.

use serde::{Deserialize, Serialize};
use xpoint_core::{Homography, Match, Point, Result};
use xpoint_geometry::metrics::{nn_map_pair, NnMapEvidence, PrCurve};

/// Errors and distances beyond this are stored as this (JSON has no infinity or NaN): a warp
/// off the plane is never within a threshold, and an undefined distance ranks last.
const CAP: f64 = 1e9;

/// One direction of one pair (first → second, or the reverse).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DirectionEvidence {
    /// Descriptor distance of each match, in match order.
    pub distances: Vec<f32>,
    /// Reprojection error of each match under the ground truth, pixels.
    pub errors: Vec<f64>,
    /// Query keypoints with a ground-truth partner within each threshold (`n_gt`).
    pub n_gt: Vec<usize>,
}

/// Both directions of one pair.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NnMapRow {
    /// First → second, warped by `H_gt`.
    pub first: DirectionEvidence,
    /// Second → first, warped by `H_gt⁻¹`.
    pub second: DirectionEvidence,
}

impl DirectionEvidence {
    fn of(e: &NnMapEvidence, thresholds: &[f64]) -> Self {
        let cap = |v: f64| if v.is_nan() { CAP } else { v.min(CAP) };
        DirectionEvidence {
            distances: e
                .matches
                .iter()
                .map(|m| {
                    if m.distance.is_finite() {
                        m.distance
                    } else {
                        f32::MAX
                    }
                })
                .collect(),
            errors: e.matches.iter().map(|m| cap(m.error)).collect(),
            n_gt: thresholds.iter().map(|&th| e.n_gt(th)).collect(),
        }
    }
}

impl NnMapRow {
    /// The evidence of one pair: keypoints, mutual matches (`query` indexes `first`) and the
    /// ground truth, counted at each of `thresholds`.
    pub fn measure(
        first: &[Point],
        second: &[Point],
        matches: &[Match],
        h_gt: &Homography,
        thresholds: &[f64],
    ) -> Result<Self> {
        let pair = nn_map_pair(first, second, matches, h_gt)?;
        Ok(NnMapRow {
            first: DirectionEvidence::of(&pair.first, thresholds),
            second: DirectionEvidence::of(&pair.second, thresholds),
        })
    }
}

/// The pooled curves of both directions at the `index`-th threshold `th`, or `None` when a
/// row lacks the evidence (rows cached before NN-mAP was measured) or that threshold.
pub fn pooled_curves(rows: &[Option<&NnMapRow>], index: usize, th: f64) -> Option<[PrCurve; 2]> {
    let rows: Vec<&NnMapRow> = rows.iter().copied().collect::<Option<_>>()?;
    let curve = |pick: fn(&NnMapRow) -> &DirectionEvidence| -> Option<PrCurve> {
        let mut ranked: Vec<(f32, bool)> = Vec::new();
        let mut n_gt = 0;
        for r in &rows {
            let d = pick(r);
            n_gt += d.n_gt.get(index)?;
            ranked.extend(
                d.distances
                    .iter()
                    .zip(&d.errors)
                    .map(|(&s, &e)| (s, e <= th)),
            );
        }
        // Stable: equal distances keep pair order, then match order.
        ranked.sort_by(|a, b| a.0.total_cmp(&b.0));
        let correct: Vec<bool> = ranked.iter().map(|r| r.1).collect();
        Some(PrCurve::from_ranked(&correct, n_gt))
    };
    Some([curve(|r| &r.first)?, curve(|r| &r.second)?])
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    fn shift(dx: f64) -> Homography {
        Homography::from_rows([[1.0, 0.0, dx], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap()
    }

    fn m(query: usize, train: usize, distance: f32) -> Match {
        Match {
            query,
            train,
            distance,
        }
    }

    #[test]
    fn pooling_ranks_all_pairs_together_and_sums_the_ground_truth() {
        let ths = [1.0, 3.0];
        let a = [Point::new(10.0, 10.0), Point::new(30.0, 10.0)];
        // Second image shifted by 1 px: the first point's partner is exact, the second's 2 px off.
        let b = [Point::new(11.0, 10.0), Point::new(33.0, 10.0)];
        let one =
            NnMapRow::measure(&a, &b, &[m(0, 0, 0.5), m(1, 1, 0.1)], &shift(1.0), &ths).unwrap();
        assert_eq!(one.first.n_gt, vec![1, 2]);
        assert_eq!(one.first.errors, vec![0.0, 2.0]);
        // A pair whose only match is wrong at both thresholds, ranked first overall.
        let c = [Point::new(50.0, 50.0)];
        let d = [Point::new(80.0, 50.0)];
        let two = NnMapRow::measure(&c, &d, &[m(0, 0, 0.01)], &shift(1.0), &ths).unwrap();
        assert_eq!(two.first.n_gt, vec![0, 0]);
        let rows = [Some(&one), Some(&two)];
        // At 1 px: ranking wrong (0.01), wrong (0.1, 2 px off), right (0.5); n_gt 1.
        let [f, _] = pooled_curves(&rows, 0, 1.0).unwrap();
        assert_eq!((f.n_gt, f.n_correct), (1, 1));
        assert!((f.average_precision - 1.0 / 3.0).abs() < 1e-12);
        assert!((f.precision_all() - 1.0 / 3.0).abs() < 1e-12);
        // At 3 px: wrong, right, right; n_gt 2: AP = (2/3 + 2/3) / 2.
        let [f, _] = pooled_curves(&rows, 1, 3.0).unwrap();
        assert!((f.average_precision - 2.0 / 3.0).abs() < 1e-12);
        assert!((f.recall_all() - 1.0).abs() < 1e-12);
        // A row without evidence (an old cache line) leaves NN-mAP undefined.
        assert!(pooled_curves(&[Some(&one), None], 0, 1.0).is_none());
    }

    #[test]
    fn infinite_and_undefined_values_are_stored_capped() {
        let h = Homography::from_rows([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [1.0, 0.0, 1.0]]).unwrap();
        // The point on the horizon line x = -1 warps to infinity.
        let a = [Point::new(-1.0, 5.0)];
        let b = [Point::new(3.0, 5.0)];
        let row = NnMapRow::measure(&a, &b, &[m(0, 0, f32::NAN)], &h, &[5.0]).unwrap();
        let json = serde_json::to_string(&row).unwrap();
        let back: NnMapRow = serde_json::from_str(&json).unwrap();
        assert_eq!(back, row);
        assert!(row.first.errors[0] <= CAP && row.first.distances[0] == f32::MAX);
        assert_eq!(row.first.n_gt, vec![0]);
    }
}
