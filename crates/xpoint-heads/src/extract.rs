//! Keypoint extraction from the interest-point probability map and descriptor sampling from
//! the dense descriptor map (XPoint, arXiv 2411.07430; fidelity §2.5, §7.1, §7.2).
//!
//! Shapes: probabilities `H×W` (one image), descriptors `D×Hc×Wc`. Keypoints come out in
//! row-major order (as the reference's `torch.nonzero`), as `(x, y) = (col, row)`.

use candle_core::{DType, Tensor};
use xpoint_core::{Error, Keypoint, Result};
use xpoint_geometry::warp::{GridSampleOptions, Interpolation, Padding};
use xpoint_nn::{grid_sample, l2_normalize};

/// Settings of [`extract_keypoints`] (reference inference defaults).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ExtractConfig {
    /// Keep pixels whose probability exceeds this (0.015 or 0.001 in the paper's tables).
    pub detection_threshold: f32,
    /// Side of the square NMS box in pixels (8); 0 disables NMS.
    pub nms_size: usize,
    /// IoU above which a box suppresses another (0.1).
    pub nms_iou: f32,
    /// Keep at most this many keypoints, the highest scores first (0: all).
    pub top_k: usize,
    /// Drop keypoints closer than this many pixels to the image border (the reference: 0).
    pub border: usize,
}

impl Default for ExtractConfig {
    fn default() -> Self {
        ExtractConfig {
            detection_threshold: 0.015,
            nms_size: 8,
            nms_iou: 0.1,
            top_k: 0,
            border: 0,
        }
    }
}

/// Greedy box NMS (torchvision semantics): candidates above `min_prob`, in descending score
/// order (ties: row-major index first, fidelity §9 item 28), each suppressing the later ones whose
/// `size×size` box overlaps its own with IoU > `iou`. Returns the kept `(row, col, score)` in
/// that order; `size == 0` keeps every candidate.
pub fn box_nms(
    prob: &[f32],
    h: usize,
    w: usize,
    size: usize,
    min_prob: f32,
    iou: f32,
) -> Vec<(usize, usize, f32)> {
    let mut cand: Vec<usize> = (0..h * w).filter(|&i| prob[i] > min_prob).collect();
    // Row-major index ascending among equal scores: a stable sort of an ascending list.
    cand.sort_by(|&a, &b| prob[b].total_cmp(&prob[a]));
    if size == 0 {
        return cand.into_iter().map(|i| (i / w, i % w, prob[i])).collect();
    }
    let suppresses = overlap_table(size, iou);
    let reach = size - 1;
    let mut kept_map = vec![false; h * w];
    let mut kept = Vec::new();
    for i in cand {
        let (r, c) = (i / w, i % w);
        let (c0, c1) = (c.saturating_sub(reach), (c + reach).min(w - 1));
        let (r0, r1) = (r.saturating_sub(reach), (r + reach).min(h - 1));
        let hit = (r0..=r1).any(|rr| {
            (c0..=c1).any(|cc| {
                kept_map[rr * w + cc] && suppresses[rr.abs_diff(r) * size + cc.abs_diff(c)]
            })
        });
        if !hit {
            kept_map[i] = true;
            kept.push((r, c, prob[i]));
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

/// Keypoints of one probability map `H×W` (multiply by a valid mask beforehand where needed).
pub fn extract_keypoints(prob: &Tensor, cfg: &ExtractConfig) -> Result<Vec<Keypoint>> {
    let (h, w) = prob.dims2().map_err(|_| Error::SizeMismatch {
        what: format!(
            "extract_keypoints: expected an H×W map, got {:?}",
            prob.dims()
        ),
    })?;
    let p = prob.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
    let mut kept = box_nms(&p, h, w, cfg.nms_size, cfg.detection_threshold, cfg.nms_iou);
    let b = cfg.border;
    kept.retain(|&(r, c, _)| r >= b && c >= b && r + b < h && c + b < w);
    if cfg.top_k > 0 && kept.len() > cfg.top_k {
        kept.truncate(cfg.top_k); // already in descending score order
    }
    kept.sort_by_key(|&(r, c, _)| r * w + c);
    Ok(kept
        .into_iter()
        .map(|(r, c, s)| Keypoint::new(c as f32, r as f32, s))
        .collect())
}

/// Descriptors `N×D` of keypoints in an `height×width` image, bilinearly sampled from the
/// dense map `D×Hc×Wc` at the reference's normalised coordinates `(x/(W/2) − 1, y/(H/2) − 1)`
/// with `align_corners = true` (fidelity §7.2, §9 item 8), then L2-normalised.
pub fn sample_descriptors(
    desc: &Tensor,
    keypoints: &[Keypoint],
    height: usize,
    width: usize,
) -> Result<Tensor> {
    let (d, _, _) = desc.dims3().map_err(|_| Error::SizeMismatch {
        what: format!(
            "sample_descriptors: expected a D×Hc×Wc map, got {:?}",
            desc.dims()
        ),
    })?;
    if keypoints.is_empty() {
        return Ok(Tensor::zeros((0, d), DType::F32, desc.device())?);
    }
    let (hw, ww) = (height as f32 / 2.0, width as f32 / 2.0);
    let grid: Vec<f32> = keypoints
        .iter()
        .flat_map(|k| [k.x / ww - 1.0, k.y / hw - 1.0])
        .collect();
    let grid = Tensor::from_vec(grid, (1, 1, keypoints.len(), 2), desc.device())?;
    let input = desc.to_dtype(DType::F32)?.unsqueeze(0)?;
    let opts = GridSampleOptions::new(Interpolation::Bilinear, Padding::Zeros, true);
    let s = grid_sample(&input, &grid, opts)?;
    let s = s.squeeze(0)?.squeeze(1)?.t()?;
    l2_normalize(&s, 1, 1e-12)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn size_8_suppression_matches_the_spec_table() {
        // (|dy|, largest suppressed |dx|), fidelity §2.5.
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
    fn ties_keep_the_first_pixel_in_row_major_order_and_edges_are_safe() {
        let (w, h) = (20, 20);
        let mut p = vec![0.0f32; w * h];
        for (x, y, v) in [
            (5, 5, 1.0),
            (4, 5, 1.0),
            (5, 4, 1.0),
            (15, 15, 0.5),
            (19, 19, 0.2),
        ] {
            p[y * w + x] = v;
        }
        let kept = box_nms(&p, h, w, 8, 0.015, 0.1);
        assert_eq!(kept, vec![(4, 5, 1.0), (15, 15, 0.5)]);
        assert_eq!(box_nms(&p, h, w, 0, 0.015, 0.1).len(), 5);
        assert_eq!(box_nms(&p, h, w, 3, 0.015, 0.1).len(), 3);
    }
}
