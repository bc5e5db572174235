//! Conversion of detections into the reference's probability map (XPoint reference
//! `ClassicDetectors`, fidelity §3.1 steps 3–4), used by the pseudo-label stage.
//!
//! Output: a row-major `height × width` map, 1.0 at every keypoint rounded to the nearest
//! pixel (NumPy's round-half-to-even), optionally smoothed by a normalised `k × k` Gaussian
//! with σ = 0.3·((k − 1)/2 − 1) + 0.8 after zero padding.

use xpoint_core::Features;

/// σ of the reference's smoothing Gaussian for an odd kernel side `k` (0.8 for 3, 1.1 for 5).
pub fn smoothing_sigma(kernel_size: usize) -> f64 {
    0.3 * ((kernel_size as f64 - 1.0) / 2.0 - 1.0) + 0.8
}

/// The normalised `k × k` Gaussian (row-major) the reference smooths with; an even `k` is
/// widened to `k + 1` so the kernel has a centre pixel.
pub fn smoothing_kernel(kernel_size: usize) -> Vec<f32> {
    let k = kernel_size.max(1) | 1;
    let sigma = smoothing_sigma(k);
    let c = (k as f64 - 1.0) / 2.0;
    let g: Vec<f64> = (0..k)
        .map(|i| (-(i as f64 - c).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let total: f64 = g.iter().sum::<f64>().powi(2);
    (0..k * k)
        .map(|i| (g[i / k] * g[i % k] / total) as f32)
        .collect()
}

/// The reference's detection map of `features` on a `width × height` image.
///
/// Each keypoint sets the pixel nearest to it (NumPy `round`, ties to even) to 1.0; keypoints
/// that round outside the image are ignored. With `prob_smoothing` the map is convolved with
/// [`smoothing_kernel`]`(kernel_size)` under zero padding, as `F.conv2d` with padding `k/2`
/// does in the reference. Returns a row-major `height × width` vector.
pub fn detections_to_prob_map(
    features: &Features,
    width: usize,
    height: usize,
    prob_smoothing: bool,
    kernel_size: usize,
) -> Vec<f32> {
    let mut prob = vec![0.0f32; width * height];
    for kp in &features.keypoints {
        let (x, y) = (kp.x.round_ties_even(), kp.y.round_ties_even());
        let inside = x >= 0.0 && y >= 0.0 && (x as usize) < width && (y as usize) < height;
        if !inside {
            continue;
        }
        prob[y as usize * width + x as usize] = 1.0;
    }
    if !prob_smoothing {
        return prob;
    }
    let k = kernel_size.max(1) | 1;
    let kernel = smoothing_kernel(k);
    let r = (k / 2) as isize;
    let mut out = vec![0.0f32; width * height];
    for (idx, &v) in prob.iter().enumerate() {
        if v == 0.0 {
            continue;
        }
        // The kernel is symmetric, so scattering each spike equals the correlation.
        let (px, py) = ((idx % width) as isize, (idx / width) as isize);
        for dy in -r..=r {
            let y = py + dy;
            if y < 0 || y >= height as isize {
                continue;
            }
            for dx in -r..=r {
                let x = px + dx;
                if x < 0 || x >= width as isize {
                    continue;
                }
                let w = kernel[((dy + r) as usize) * k + (dx + r) as usize];
                out[y as usize * width + x as usize] += v * w;
            }
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_core::Keypoint;

    #[test]
    fn kernel_matches_reference_weights() {
        let k3 = smoothing_kernel(3);
        assert!((k3[4] - 0.2725).abs() < 1e-4);
        assert!((k3[1] - 0.1248).abs() < 1e-4);
        assert!((k3[0] - 0.0571).abs() < 1e-4);
        assert!((smoothing_kernel(5)[12] - 0.1366).abs() < 1e-4);
    }

    #[test]
    fn rounding_is_half_to_even() {
        let f = Features::new(
            vec![Keypoint::new(2.5, 1.5, 1.0), Keypoint::new(-3.0, 0.0, 1.0)],
            None,
        )
        .unwrap();
        let m = detections_to_prob_map(&f, 4, 3, false, 3);
        assert_eq!(m[2 * 4 + 2], 1.0);
        assert_eq!(m.iter().sum::<f32>(), 1.0);
        let s = detections_to_prob_map(&f, 4, 3, true, 3);
        assert!((s[2 * 4 + 2] - 0.2725).abs() < 1e-4);
    }
}
