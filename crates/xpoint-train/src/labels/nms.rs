//! The reference's greedy box NMS (fidelity §2.5, tie-break of fidelity §9.28) on a label probability
//! map: [`xpoint_heads::extract::box_nms`] with pixels as `(x, y)` peaks.

use xpoint_core::traits::ProbMap;
use xpoint_heads::extract;

/// A kept detection: pixel `(x, y)` and its score.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Peak {
    /// Column.
    pub x: usize,
    /// Row.
    pub y: usize,
    /// The map's value there.
    pub score: f32,
}

/// Candidates are pixels with value `> min_prob`; each gets a square box of side `size`
/// centred on it; in order of score (descending, ties by row-major index ascending) a box is
/// kept unless its IoU with a kept box exceeds `iou` (0.1 in the reference). `size == 0` keeps
/// every candidate. `top_k > 0` keeps the first `top_k` survivors. Returns them in that order.
pub fn box_nms(map: &ProbMap, size: usize, min_prob: f32, iou: f32, top_k: usize) -> Vec<Peak> {
    let limit = if top_k == 0 { usize::MAX } else { top_k };
    extract::box_nms(&map.data, map.height, map.width, size, min_prob, iou)
        .into_iter()
        .take(limit)
        .map(|(y, x, score)| Peak { x, y, score })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map_with(w: usize, h: usize, pts: &[(usize, usize, f32)]) -> ProbMap {
        let mut m = ProbMap::zeros(w, h);
        for &(x, y, v) in pts {
            m.data[y * w + x] = v;
        }
        m
    }

    #[test]
    fn ties_keep_the_first_pixel_in_row_major_order() {
        let m = map_with(
            20,
            20,
            &[(5, 5, 1.0), (4, 5, 1.0), (5, 4, 1.0), (15, 15, 0.5)],
        );
        let kept = box_nms(&m, 8, 0.015, 0.1, 0);
        assert_eq!(kept.len(), 2);
        assert_eq!((kept[0].x, kept[0].y), (5, 4));
        assert_eq!((kept[1].x, kept[1].y, kept[1].score), (15, 15, 0.5));
    }

    #[test]
    fn stronger_neighbour_wins_and_threshold_applies() {
        let m = map_with(
            20,
            20,
            &[(5, 5, 0.5), (8, 5, 0.9), (14, 5, 0.4), (0, 0, 0.01)],
        );
        let kept = box_nms(&m, 8, 0.015, 0.1, 0);
        let xs: Vec<usize> = kept.iter().map(|p| p.x).collect();
        // 8 suppresses 5 (dx 3) and 14 (dx 6); 0.01 is below the threshold.
        assert_eq!(xs, vec![8]);
        assert_eq!(box_nms(&m, 0, 0.015, 0.1, 0).len(), 3);
        assert_eq!(box_nms(&m, 0, 0.015, 0.1, 2).len(), 2);
    }
}
