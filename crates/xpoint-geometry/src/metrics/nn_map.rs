//! Nearest-neighbour mean average precision of descriptors (NN-mAP) and its precision/recall
//! curve (fidelity §7.5, the reference's `compute_descriptor_for_sample` and
//! `compute_desc_dict`; reported by the reference, not in the paper).
//!
//! Per pair and direction the evidence is threshold-free (each match's reprojection error,
//! each query keypoint's distance to its nearest warped partner); a threshold turns it into
//! correct flags and `n_gt`, and the curve ranks the matches by descriptor distance.

use crate::{Error, Homography, Match, Point, Result};

/// One match as NN-mAP sees it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ScoredMatch {
    /// Descriptor distance; smaller ranks first.
    pub distance: f32,
    /// `‖H·p_query − p_train‖` in pixels; NaN or ∞ when the warp leaves the plane (never
    /// correct).
    pub error: f64,
}

/// What NN-mAP needs from one pair in one direction (query set → train set), at any threshold.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NnMapEvidence {
    /// The matches, in input order.
    pub matches: Vec<ScoredMatch>,
    /// Per query keypoint: distance from its warp to the nearest train keypoint (∞ when the
    /// train set is empty or the warp leaves the plane).
    pub nearest: Vec<f64>,
}

impl NnMapEvidence {
    /// `n_gt` at `th`: the query keypoints whose warp has a train keypoint within `th` pixels.
    /// As the reference, every keypoint counts, inside the image or not.
    pub fn n_gt(&self, th: f64) -> usize {
        self.nearest.iter().filter(|&&d| d <= th).count()
    }
}

/// Both directions of one pair: `first` ranks first → second matches, `second` the reverse.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct NnMapPair {
    /// First → second, warped by `H_gt`.
    pub first: NnMapEvidence,
    /// Second → first, warped by `H_gt⁻¹`.
    pub second: NnMapEvidence,
}

/// The evidence of one direction: keypoints `query` and `train`, `matches` (`query` indexes
/// `query`) and `h` mapping the query image onto the train image. Warps are exact, as in the
/// matching score. Errors when a match indexes outside its keypoint set.
pub fn nn_map_evidence(
    query: &[Point],
    train: &[Point],
    matches: &[Match],
    h: &Homography,
) -> Result<NnMapEvidence> {
    let warped = h.apply_all(query);
    let scored = matches
        .iter()
        .map(|m| match (warped.get(m.query), train.get(m.train)) {
            (Some(w), Some(t)) => Ok(ScoredMatch {
                distance: m.distance,
                error: w.distance(t),
            }),
            _ => Err(Error::invalid(
                "match index",
                format!("({}, {})", m.query, m.train),
                format!(
                    "out of range for {} and {} keypoints",
                    query.len(),
                    train.len()
                ),
            )),
        })
        .collect::<Result<Vec<_>>>()?;
    // `f64::min` skips NaN, so a warp off the plane stays at ∞ and never counts.
    let nearest = warped
        .iter()
        .map(|w| {
            train
                .iter()
                .map(|t| w.distance(t))
                .fold(f64::INFINITY, f64::min)
        })
        .collect();
    Ok(NnMapEvidence {
        matches: scored,
        nearest,
    })
}

/// The evidence of one test pair: keypoints `first` and `second`, the putative `matches`
/// (`query` indexes `first`) and the ground truth `h_gt` (first → second).
///
/// The reference matches twice (first → second and second → first); with mutual nearest
/// neighbours both lists hold the same pairs and distances, so one list serves both, as in
/// the matching score. Another matcher calls [`nn_map_evidence`] once per direction.
pub fn nn_map_pair(
    first: &[Point],
    second: &[Point],
    matches: &[Match],
    h_gt: &Homography,
) -> Result<NnMapPair> {
    let swapped: Vec<Match> = matches
        .iter()
        .map(|m| Match {
            query: m.train,
            train: m.query,
            distance: m.distance,
        })
        .collect();
    Ok(NnMapPair {
        first: nn_map_evidence(first, second, matches, h_gt)?,
        second: nn_map_evidence(second, first, &swapped, &h_gt.inverse())?,
    })
}

/// A precision/recall curve over matches ranked by descriptor distance.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct PrCurve {
    /// Precision after the first `k` ranked matches (`k = 1..n`): correct among them / `k`.
    pub precision: Vec<f64>,
    /// Recall after the first `k`: correct among them / `n_gt`; 0 when `n_gt = 0`.
    pub recall: Vec<f64>,
    /// Ground-truth correspondences (summed over pooled pairs).
    pub n_gt: usize,
    /// Correct matches among all ranked ones.
    pub n_correct: usize,
    /// Average precision: `Σ_k p̂_k (r_k − r_{k−1})` with `r_0 = 0` and the interpolated
    /// precision `p̂_k = max_{j ≥ k} p_j`, i.e. `(1 / n_gt) Σ_{k correct} p̂_k`; 0 when
    /// `n_gt = 0` or there are no matches.
    pub average_precision: f64,
}

impl PrCurve {
    /// The curve of matches whose correct flags are given in rank order, with `n_gt`
    /// ground-truth correspondences.
    pub fn from_ranked(correct: &[bool], n_gt: usize) -> PrCurve {
        let mut precision = Vec::with_capacity(correct.len());
        let mut recall = Vec::with_capacity(correct.len());
        let mut hits = 0usize;
        for (k, &c) in correct.iter().enumerate() {
            hits += usize::from(c);
            precision.push(hits as f64 / (k + 1) as f64);
            // The reference's `div0` makes 0/0 a recall of 1; that changes no AP (no
            // correct match without a ground-truth correspondence), so "nothing" reads 0.
            recall.push(if n_gt > 0 {
                hits as f64 / n_gt as f64
            } else {
                0.0
            });
        }
        let mut best = 0.0f64;
        let mut ap = 0.0;
        for k in (0..precision.len()).rev() {
            best = best.max(precision[k]);
            let prev = if k > 0 { recall[k - 1] } else { 0.0 };
            ap += best * (recall[k] - prev);
        }
        PrCurve {
            precision,
            recall,
            n_gt,
            n_correct: hits,
            average_precision: ap,
        }
    }

    /// Precision of all ranked matches (0 for none).
    pub fn precision_all(&self) -> f64 {
        self.precision.last().copied().unwrap_or(0.0)
    }

    /// Recall of all ranked matches (0 for none or `n_gt = 0`).
    pub fn recall_all(&self) -> f64 {
        self.recall.last().copied().unwrap_or(0.0)
    }
}

/// The curve at threshold `th` (pixels, inclusive) of the pooled `evidence`: the matches of
/// every item ranked together by descriptor distance, `n_gt` summed. One item gives that
/// pair's own curve.
///
/// The sort is stable (ties keep input order; the reference's unstable sort leaves them in
/// any order) and NaN distances rank last.
pub fn pr_curve<'a>(evidence: impl IntoIterator<Item = &'a NnMapEvidence>, th: f64) -> PrCurve {
    let mut ranked: Vec<(f32, bool)> = Vec::new();
    let mut n_gt = 0;
    for e in evidence {
        ranked.extend(e.matches.iter().map(|m| (m.distance, m.error <= th)));
        n_gt += e.n_gt(th);
    }
    ranked.sort_by(|a, b| {
        a.0.partial_cmp(&b.0)
            .unwrap_or_else(|| a.0.is_nan().cmp(&b.0.is_nan()))
    });
    let correct: Vec<bool> = ranked.iter().map(|r| r.1).collect();
    PrCurve::from_ranked(&correct, n_gt)
}

/// NN-mAP at one threshold.
#[derive(Clone, Debug, PartialEq)]
pub struct NnMap {
    /// The distance threshold in pixels.
    pub threshold: f64,
    /// First → second curve.
    pub first: PrCurve,
    /// Second → first curve.
    pub second: PrCurve,
}

impl NnMap {
    /// The reported value: `½ (AP_first + AP_second)`.
    pub fn nn_map(&self) -> f64 {
        0.5 * (self.first.average_precision + self.second.average_precision)
    }
}

/// NN-mAP of a test set at each of `thresholds`, as the reference reports it: per direction
/// the matches of all `pairs` are pooled into one ranking and `n_gt` is summed over pairs
/// (not a mean of per-pair APs; pass one pair for its own value).
///
/// The reference overwrites `n_gt` within a batch (fidelity §9 item 30), keeping only the
/// last pair's count per batch; its benchmark runs batch 1, where that equals this sum.
pub fn nn_map(pairs: &[NnMapPair], thresholds: &[f64]) -> Vec<NnMap> {
    thresholds
        .iter()
        .map(|&th| NnMap {
            threshold: th,
            first: pr_curve(pairs.iter().map(|p| &p.first), th),
            second: pr_curve(pairs.iter().map(|p| &p.second), th),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn m(query: usize, train: usize, distance: f32) -> Match {
        Match {
            query,
            train,
            distance,
        }
    }

    fn close(a: f64, b: f64) -> bool {
        (a - b).abs() < 1e-12
    }

    fn scored(distance: f32, error: f64) -> ScoredMatch {
        ScoredMatch { distance, error }
    }

    #[test]
    fn hand_computed_curve() {
        // Ranked C, I, C, I, C with n_gt = 4: precision 1, 1/2, 2/3, 2/4, 3/5; the
        // interpolated precision at the correct ranks is 1, 2/3, 3/5 (each already the
        // largest to its right), so AP = (1 + 2/3 + 3/5) / 4 = 17/30.
        let c = PrCurve::from_ranked(&[true, false, true, false, true], 4);
        assert_eq!(c.precision, vec![1.0, 0.5, 2.0 / 3.0, 0.5, 0.6]);
        assert_eq!(c.recall, vec![0.25, 0.25, 0.5, 0.5, 0.75]);
        assert_eq!((c.n_gt, c.n_correct), (4, 3));
        assert!(close(c.average_precision, 17.0 / 30.0));
        assert_eq!((c.precision_all(), c.recall_all()), (0.6, 0.75));
    }

    #[test]
    fn interpolation_takes_the_best_precision_to_the_right() {
        // Ranked I, C, I, C, C with n_gt = 3: precision 0, 1/2, 1/3, 2/4, 3/5. The
        // interpolated precision at ranks 2, 4 and 5 is max(…, 3/5) = 3/5 each, so
        // AP = 3 · (3/5) / 3 = 0.6 (uninterpolated it would be 1.6/3).
        let c = PrCurve::from_ranked(&[false, true, false, true, true], 3);
        assert!(close(c.average_precision, 0.6));
    }

    #[test]
    fn evidence_ranks_by_descriptor_distance() {
        // H shifts by +1 in x. First warps to (1,0), (6,5), (11,0), (21,20).
        let h = Homography::from_rows([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let first = [
            Point::new(0.0, 0.0),
            Point::new(5.0, 5.0),
            Point::new(10.0, 0.0),
            Point::new(20.0, 20.0),
        ];
        let second = [
            Point::new(1.0, 0.0),
            Point::new(6.0, 6.5),
            Point::new(11.5, 0.0),
            Point::new(50.0, 50.0),
        ];
        // Nearest second keypoint of each warp: 0, 1.5, 0.5, √407.25 (to (6, 6.5)).
        // Match errors: 0↔0: 0; 1↔1: 1.5; 2↔0: 10; 3↔2: √490.25.
        let matches = [m(0, 0, 0.3), m(1, 1, 0.1), m(2, 0, 0.2), m(3, 2, 0.4)];
        let e = nn_map_evidence(&first, &second, &matches, &h).unwrap();
        assert_eq!(e.nearest[..3], [0.0, 1.5, 0.5]);
        assert!(close(e.nearest[3], 407.25f64.sqrt()));
        assert_eq!((e.n_gt(1.0), e.n_gt(2.0)), (2, 3));
        // Distance order: 1↔1, 2↔0, 0↔0, 3↔2.
        // th = 1: I, I, C, I, n_gt 2 → AP = (1/3) / 2 = 1/6.
        let c = pr_curve([&e], 1.0);
        assert_eq!(c.precision, vec![0.0, 0.0, 1.0 / 3.0, 0.25]);
        assert!(close(c.average_precision, 1.0 / 6.0));
        // th = 2: C, I, C, I, n_gt 3 → AP = (1 + 2/3) / 3 = 5/9.
        let c = pr_curve([&e], 2.0);
        assert!(close(c.average_precision, 5.0 / 9.0));
        assert!(close(c.recall_all(), 2.0 / 3.0));
        // A shift is symmetric: the reverse direction has the same errors and n_gt.
        let pair = nn_map_pair(&first, &second, &matches, &h).unwrap();
        let maps = nn_map(std::slice::from_ref(&pair), &[1.0, 2.0]);
        assert!(close(maps[0].nn_map(), 1.0 / 6.0));
        assert!(close(maps[1].nn_map(), 5.0 / 9.0));
        assert_eq!(maps[1].threshold, 2.0);
    }

    #[test]
    fn directions_use_their_own_warp() {
        // H scales by 2: forward ‖(2,2) − (2,3)‖ = 1, backward ‖(1,1.5) − (1,1)‖ = 0.5.
        let h = Homography::from_rows([[2.0, 0.0, 0.0], [0.0, 2.0, 0.0], [0.0, 0.0, 1.0]]).unwrap();
        let pair = nn_map_pair(
            &[Point::new(1.0, 1.0)],
            &[Point::new(2.0, 3.0)],
            &[m(0, 0, 0.5)],
            &h,
        )
        .unwrap();
        // At 0.75 px only the backward match is correct: ½ (0 + 1) = 0.5.
        let map = &nn_map(&[pair], &[0.75])[0];
        assert_eq!((map.first.n_gt, map.second.n_gt), (0, 1));
        assert_eq!(map.first.average_precision, 0.0);
        assert_eq!(map.second.average_precision, 1.0);
        assert_eq!(map.nn_map(), 0.5);
    }

    #[test]
    fn pooling_ranks_all_pairs_together() {
        // Pair A: 0.5 correct, 0.1 wrong, n_gt 2; pair B: 0.3 correct, n_gt 1.
        let a = NnMapEvidence {
            matches: vec![scored(0.5, 0.0), scored(0.1, 9.0)],
            nearest: vec![0.0, 0.0, 9.0],
        };
        let b = NnMapEvidence {
            matches: vec![scored(0.3, 0.0)],
            nearest: vec![0.2],
        };
        // Pooled: I, C, C with n_gt 3 → precision 0, 1/2, 2/3 → AP = (2/3 + 2/3) / 3 = 4/9.
        let pooled = pr_curve([&a, &b], 1.0);
        assert_eq!(pooled.n_gt, 3);
        assert!(close(pooled.average_precision, 4.0 / 9.0));
        // Per pair: A is I, C with n_gt 2 → 1/4; B → 1. Their mean (0.625) is not the pool.
        assert!(close(pr_curve([&a], 1.0).average_precision, 0.25));
        assert!(close(pr_curve([&b], 1.0).average_precision, 1.0));
    }

    #[test]
    fn nothing_to_measure_is_zero_not_nan() {
        let id = Homography::identity();
        let p = [Point::new(1.0, 1.0)];
        // No keypoints, no matches.
        let pair = nn_map_pair(&[], &[], &[], &id).unwrap();
        let map = &nn_map(&[pair], &[3.0])[0];
        assert_eq!(map.nn_map(), 0.0);
        assert_eq!(map.first, PrCurve::default());
        assert_eq!(
            (map.first.precision_all(), map.first.recall_all()),
            (0.0, 0.0)
        );
        // Keypoints on one side only: nearest is ∞, n_gt 0.
        let e = nn_map_evidence(&p, &[], &[], &id).unwrap();
        assert_eq!((e.nearest.clone(), e.n_gt(1e9)), (vec![f64::INFINITY], 0));
        // Matches but no ground-truth correspondence: all wrong, recall 0, AP 0.
        let far = [Point::new(90.0, 90.0)];
        let e = nn_map_evidence(&p, &far, &[m(0, 0, 0.1)], &id).unwrap();
        let c = pr_curve([&e], 3.0);
        assert_eq!(
            (c.precision.clone(), c.recall.clone()),
            (vec![0.0], vec![0.0])
        );
        assert_eq!(c.average_precision, 0.0);
        // No test pairs at all.
        assert_eq!(nn_map(&[], &[1.0])[0].nn_map(), 0.0);
        assert!(nn_map_pair(&p, &p, &[m(0, 2, 0.0)], &id).is_err());
    }

    #[test]
    fn off_plane_warps_and_nan_distances_rank_safely() {
        // The point (1, 0) maps to w = 0 under this H: its error and nearest are not finite.
        let h =
            Homography::from_rows([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 1.0]]).unwrap();
        let e = nn_map_evidence(
            &[Point::new(1.0, 0.0)],
            &[Point::new(1.0, 0.0)],
            &[m(0, 0, 0.1)],
            &h,
        )
        .unwrap();
        assert_eq!(e.n_gt(1e9), 0);
        assert!(!e.matches[0].error.is_finite());
        // A NaN distance ranks after every number: C, I with n_gt 1 → AP 1.
        let e = NnMapEvidence {
            matches: vec![scored(f32::NAN, 9.0), scored(2.0, 0.0)],
            nearest: vec![0.0],
        };
        assert_eq!(pr_curve([&e], 1.0).average_precision, 1.0);
    }

    proptest! {
        #[test]
        fn all_correct_first_gives_one(n_correct in 1usize..20, n_wrong in 0usize..20) {
            let mut flags = vec![true; n_correct];
            flags.resize(n_correct + n_wrong, false);
            let c = PrCurve::from_ranked(&flags, n_correct);
            prop_assert!(close(c.average_precision, 1.0));
        }

        #[test]
        fn ap_is_bounded_and_order_free(
            flags in proptest::collection::vec(any::<bool>(), 0..40),
            extra_gt in 0usize..5,
            seed in any::<u64>(),
        ) {
            // Distinct distances in a shuffled input order; the ranking must undo the shuffle.
            let n = flags.len();
            let mut order: Vec<usize> = (0..n).collect();
            let mut s = seed;
            for i in (1..n).rev() {
                s = s.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407);
                order.swap(i, (s >> 33) as usize % (i + 1));
            }
            let n_correct = flags.iter().filter(|&&f| f).count();
            let e = NnMapEvidence {
                matches: order.iter().map(|&k| scored(k as f32, if flags[k] { 0.0 } else { 5.0 }))
                    .collect(),
                nearest: vec![0.0; n_correct + extra_gt],
            };
            let c = pr_curve([&e], 1.0);
            prop_assert_eq!(&c, &PrCurve::from_ranked(&flags, n_correct + extra_gt));
            let ap = c.average_precision;
            prop_assert!(ap.is_finite() && ap >= 0.0);
            // Every p̂ ≤ 1, so AP ≤ recall of all matches.
            prop_assert!(ap <= c.recall_all() + 1e-12);
        }
    }
}
