//! ReDFeat's upscaling of small images (fidelity §6.1, §9.18), `train.upscale_to`: before the
//! crop, a pair whose images have a side under the minimum is resized bilinearly (OpenCV's
//! `INTER_LINEAR`) so that both sides reach it, and its labels are scaled with it.
//!
//! The reference (`resize_image_and_keypoints`, for datasets whose path contains "redfeat")
//! reads column 0 of its `(row, col)` labels as x: it scales and clips the row with the
//! width's factor and bound and the column with the height's, and truncates; an image already
//! large enough still gets its rows clipped to `w − 1` and its columns to `h − 1`.
//! `train.upscale_mixed_axes` reproduces that; by default each axis takes its own factor and a
//! label moves to the pixel holding its old pixel centre.

use xpoint_core::{Image, Result};

use crate::data::ImagePair;
use crate::labels::PairLabels;

/// The size a `w × h` image is resized to so that both sides are at least `min_side`, as the
/// reference computes it (one factor for both axes, rounded up); `None` when no side is short.
pub fn upscaled_size(w: usize, h: usize, min_side: usize) -> Option<(usize, usize)> {
    if w >= min_side && h >= min_side {
        return None;
    }
    let m = min_side as f64;
    let factor = |n: usize| if n < min_side { m / n as f64 } else { 1.0 };
    let scale = factor(h).max(factor(w));
    let side = |n: usize| ((n as f64 * scale).ceil() as usize).max(min_side);
    Some((side(w), side(h)))
}

/// One axis of OpenCV's `INTER_LINEAR` resize: for each output index the two source indices
/// and the weight of the second (the source position `(d + ½)·n/new − ½`, clamped to the edge).
fn taps(n: usize, new: usize) -> Vec<(usize, usize, f32)> {
    // OpenCV: scale = 1 / (new / n), the position in f64 then rounded to f32.
    let scale = 1.0 / (new as f64 / n as f64);
    (0..new)
        .map(|d| {
            let f = ((d as f64 + 0.5) * scale - 0.5) as f32;
            let s = f.floor();
            let (mut i, mut t) = (s as isize, f - s);
            if i < 0 {
                (i, t) = (0, 0.0);
            }
            if i as usize >= n - 1 {
                (i, t) = (n as isize - 1, 0.0);
            }
            let i = i as usize;
            (i, (i + 1).min(n - 1), t)
        })
        .collect()
}

/// `img` (gray) resized to `new_w × new_h` with OpenCV's `INTER_LINEAR` rule: rows
/// interpolated first, then columns, in f32.
pub fn resize_bilinear(img: &Image, new_w: usize, new_h: usize) -> Result<Image> {
    let src = img.to_gray();
    let (w, h) = (src.width(), src.height());
    let (xs, ys) = (taps(w, new_w), taps(h, new_h));
    let d = src.data();
    let row = |y: usize| -> Vec<f32> {
        xs.iter()
            .map(|&(a, b, t)| d[y * w + a] * (1.0 - t) + d[y * w + b] * t)
            .collect()
    };
    let mut out = Vec::with_capacity(new_w * new_h);
    for &(a, b, t) in &ys {
        let (r0, r1) = (row(a), row(b));
        out.extend(r0.iter().zip(&r1).map(|(p, q)| p * (1.0 - t) + q * t));
    }
    Image::from_gray(new_w, new_h, out)
}

/// Labels `[x, y]` of a `w × h` image moved onto its `new_w × new_h` resize.
pub fn scale_points(
    p: &[[u32; 2]],
    (w, h): (usize, usize),
    (new_w, new_h): (usize, usize),
    mixed_axes: bool,
) -> Vec<[u32; 2]> {
    let (sx, sy) = (new_w as f64 / w as f64, new_h as f64 / h as f64);
    let clip = |v: f64, n: usize| v.clamp(0.0, n.saturating_sub(1) as f64) as u32;
    p.iter()
        .map(|&[x, y]| {
            let (x, y) = (f64::from(x), f64::from(y));
            if mixed_axes {
                // The reference's (row, col) array scaled as if it were (x, y), truncated.
                [clip(x * sy, new_h), clip(y * sx, new_w)]
            } else {
                [
                    clip(((x + 0.5) * sx).floor(), new_w),
                    clip(((y + 0.5) * sy).floor(), new_h),
                ]
            }
        })
        .collect()
}

/// The pair and its labels upscaled so that both sides are at least `min_side`; `None` when
/// nothing changes. Labels are in the pair's image frame (checked by the caller).
pub fn upscale_pair(
    pair: &ImagePair,
    labels: &PairLabels,
    min_side: usize,
    mixed_axes: bool,
) -> Result<Option<(ImagePair, PairLabels)>> {
    let (w, h) = (pair.first.width(), pair.first.height());
    let (new_w, new_h) = match upscaled_size(w, h, min_side) {
        Some(s) => s,
        // The reference clips even when it does not resize; with the right axes that is a no-op.
        None if mixed_axes => (w, h),
        None => return Ok(None),
    };
    let image = |img: &Image| {
        if (new_w, new_h) == (w, h) {
            Ok(img.clone())
        } else {
            resize_bilinear(img, new_w, new_h)
        }
    };
    let scaled = |p: &[[u32; 2]]| scale_points(p, (w, h), (new_w, new_h), mixed_axes);
    let out_pair = ImagePair {
        name: pair.name.clone(),
        first: image(&pair.first)?,
        second: image(&pair.second)?,
    };
    let out_labels = PairLabels {
        name: labels.name.clone(),
        width: new_w,
        height: new_h,
        shared: labels.shared,
        first: scaled(&labels.first),
        second: scaled(&labels.second),
    };
    Ok(Some((out_pair, out_labels)))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn sizes_follow_the_reference_formula() {
        // One factor, the larger of the two, rounded up; sides never under the minimum.
        assert_eq!(upscaled_size(300, 200, 256), Some((384, 256)));
        assert_eq!(upscaled_size(100, 400, 256), Some((256, 1024)));
        assert_eq!(upscaled_size(88, 72, 96), Some((118, 96)));
        assert_eq!(upscaled_size(256, 300, 256), None);
    }

    #[test]
    fn bilinear_matches_opencv_on_a_doubling() {
        // cv2.resize([[0, 1], [2, 3]], (4, 4), INTER_LINEAR) as float32.
        let img = Image::from_gray(2, 2, vec![0.0, 1.0, 2.0, 3.0]).unwrap();
        let r = resize_bilinear(&img, 4, 4).unwrap();
        let want = [
            0.0, 0.25, 0.75, 1.0, 0.5, 0.75, 1.25, 1.5, 1.5, 1.75, 2.25, 2.5, 2.0, 2.25, 2.75, 3.0,
        ];
        assert_eq!(r.data(), &want);
        // The same size is the identity.
        assert_eq!(resize_bilinear(&img, 2, 2).unwrap().data(), img.data());
    }

    #[test]
    fn labels_scale_per_axis_or_with_the_reference_mix_up() {
        // 100 × 50 → 512 × 256: 5.12 on both axes; a label moves to the pixel holding its
        // old centre, (x + ½)·5.12 rounded down.
        let p = [[10u32, 40], [99, 0]];
        let right = scale_points(&p, (100, 50), (512, 256), false);
        assert_eq!(right, vec![[53, 207], [509, 2]]);
        // Reference: the row (40) scaled by new_w / w and clipped to new_w − 1, the column by
        // new_h / h and clipped to new_h − 1, then truncated: (row, col) (40, 10) → (204, 51).
        let mixed = scale_points(&p, (100, 50), (512, 256), true);
        assert_eq!(mixed, vec![[51, 204], [255, 0]]);
        // With different factors per axis each coordinate takes the other axis' factor.
        let mixed = scale_points(&[[10, 40]], (100, 50), (256, 512), true);
        assert_eq!(mixed, vec![[102, 102]]);
    }

    #[test]
    fn a_large_enough_pair_is_left_alone_unless_mixed_axes_clip_it() {
        let img = Image::from_gray(6, 4, (0..24).map(|v| v as f32).collect()).unwrap();
        let pair = ImagePair {
            name: "p".into(),
            first: img.clone(),
            second: img,
        };
        let labels = PairLabels {
            name: "p".into(),
            width: 6,
            height: 4,
            shared: true,
            first: vec![[5, 1]],
            second: vec![[5, 1]],
        };
        assert!(upscale_pair(&pair, &labels, 4, false).unwrap().is_none());
        // Reference: columns clipped to h − 1 = 3, rows to w − 1 = 5.
        let (p, l) = upscale_pair(&pair, &labels, 4, true).unwrap().unwrap();
        assert_eq!((p.first.width(), l.first.clone()), (6, vec![[3, 1]]));
        let (p, l) = upscale_pair(&pair, &labels, 8, false).unwrap().unwrap();
        assert_eq!((p.first.width(), p.first.height()), (12, 8));
        assert_eq!((l.width, l.height, l.first.clone()), (12, 8, vec![[11, 3]]));
    }
}
