//! Greedy box NMS of the reference's `box_nms` (spec §2.5), with the tie-break of spec §9.28.

use xpoint_core::traits::ProbMap;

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
    let w = map.width;
    let mut order: Vec<usize> = (0..map.data.len())
        .filter(|&i| map.data[i] > min_prob)
        .collect();
    // Row-major index ascending among equal scores: a stable sort of an ascending list.
    order.sort_by(|&a, &b| map.data[b].total_cmp(&map.data[a]));
    let limit = if top_k == 0 { usize::MAX } else { top_k };
    if size == 0 {
        return order
            .into_iter()
            .take(limit)
            .map(|i| Peak {
                x: i % w,
                y: i / w,
                score: map.data[i],
            })
            .collect();
    }
    let suppresses = overlap_table(size, iou);
    let reach = size - 1;
    let mut kept_map = vec![false; map.data.len()];
    let mut kept = Vec::new();
    for i in order {
        if kept.len() >= limit {
            break;
        }
        let (x, y) = (i % w, i / w);
        let (x0, x1) = (x.saturating_sub(reach), (x + reach).min(w - 1));
        let (y0, y1) = (y.saturating_sub(reach), (y + reach).min(map.height - 1));
        let hit = (y0..=y1).any(|yy| {
            (x0..=x1).any(|xx| {
                kept_map[yy * w + xx] && suppresses[yy.abs_diff(y) * size + xx.abs_diff(x)]
            })
        });
        if !hit {
            kept_map[i] = true;
            kept.push(Peak {
                x,
                y,
                score: map.data[i],
            });
        }
    }
    kept
}

/// `table[dy·size + dx]`: whether two boxes offset by `(dx, dy)` overlap with IoU > `iou`,
/// computed in f32 as torchvision does.
fn overlap_table(size: usize, iou: f32) -> Vec<bool> {
    let s = size as f32;
    let mut t = vec![false; size * size];
    for dy in 0..size {
        for dx in 0..size {
            let inter = (s - dx as f32) * (s - dy as f32);
            t[dy * size + dx] = inter / (s * s + s * s - inter) > iou;
        }
    }
    t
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
    fn size_8_suppression_matches_the_spec_table() {
        // (|dy|, largest suppressed |dx|), spec §2.5.
        let t = overlap_table(8, 0.1);
        for (dy, max_dx) in [(0, 6), (2, 6), (3, 5), (4, 5), (5, 4), (6, 2)] {
            assert!(t[dy * 8 + max_dx], "dy {dy} dx {max_dx}");
            assert!(
                max_dx == 7 || !t[dy * 8 + max_dx + 1],
                "dy {dy} dx {}",
                max_dx + 1
            );
        }
        assert!((0..8).all(|dx| !t[7 * 8 + dx]));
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
