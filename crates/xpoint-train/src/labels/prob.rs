//! Probability maps from detections (fidelity §3.1) and the Gaussian smoothing of fidelity §2.3.

use serde::{Deserialize, Serialize};
use xpoint_core::traits::ProbMap;
use xpoint_core::{Error, Image, Keypoint, Result};

/// The binary map of `ClassicDetectors`: 1 at each keypoint rounded half to even (NumPy's
/// `round`), 0 elsewhere. Keypoints that round outside the image, or are not finite, are
/// dropped; duplicates collapse onto one pixel.
pub fn detections_to_prob_map(keypoints: &[Keypoint], width: usize, height: usize) -> ProbMap {
    let mut map = ProbMap::zeros(width, height);
    for kp in keypoints {
        let (x, y) = (
            f64::from(kp.x).round_ties_even(),
            f64::from(kp.y).round_ties_even(),
        );
        if !(x.is_finite() && y.is_finite()) || x < 0.0 || y < 0.0 {
            continue;
        }
        let (x, y) = (x as usize, y as usize);
        if x < width && y < height {
            map.data[y * width + x] = 1.0;
        }
    }
    map
}

/// A gray image holding a map's values, for the warpers.
pub fn map_to_image(map: &ProbMap) -> Result<Image> {
    Image::from_gray(map.width, map.height, map.data.clone())
}

/// The map of a gray image's values.
pub fn image_to_map(image: &Image) -> Result<ProbMap> {
    if image.channels() != 1 {
        return Err(Error::invalid(
            "channels",
            image.channels(),
            "a probability map has one channel",
        ));
    }
    Ok(ProbMap {
        width: image.width(),
        height: image.height(),
        data: image.data().to_vec(),
    })
}

/// What the Gaussian smoothing reads beyond the image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SmoothingPadding {
    /// Mirror without repeating the edge (`ReflectionPad2d`): the adaptation-level
    /// `filter_size` smoothing of the reference.
    #[default]
    Reflect,
    /// Zeros: the detector-level `prob_smoothing` of `ClassicDetectors`.
    Zeros,
}

/// The 1-D normalised Gaussian of the reference's `get_gaussian_filter`
/// (σ = 0.3·((k−1)/2 − 1) + 0.8); the 2-D kernel is its outer product.
pub fn gaussian_kernel_1d(size: usize) -> Vec<f64> {
    let sigma = 0.3 * ((size as f64 - 1.0) / 2.0 - 1.0) + 0.8;
    let c = (size as f64 - 1.0) / 2.0;
    let w: Vec<f64> = (0..size)
        .map(|i| (-(i as f64 - c).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = w.iter().sum();
    w.into_iter().map(|v| v / sum).collect()
}

/// Index `i` of an axis of length `n` under reflection, or `None` for zero padding.
fn pad_index(i: i64, n: usize, padding: SmoothingPadding) -> Option<usize> {
    let len = n as i64;
    if (0..len).contains(&i) {
        return Some(i as usize);
    }
    match padding {
        SmoothingPadding::Zeros => None,
        SmoothingPadding::Reflect if len == 1 => Some(0),
        SmoothingPadding::Reflect => {
            let period = 2 * len - 2;
            let m = i.rem_euclid(period);
            Some(if m < len { m } else { period - m } as usize)
        }
    }
}

/// Smooths `map` with the `size × size` Gaussian (separable; `size` odd, 0 or 1 = no-op).
pub fn gaussian_smooth(map: &ProbMap, size: usize, padding: SmoothingPadding) -> ProbMap {
    if size <= 1 {
        return map.clone();
    }
    let k = gaussian_kernel_1d(size);
    let r = (size / 2) as i64;
    let (w, h) = (map.width, map.height);
    let mut tmp = vec![0.0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (t, kv) in k.iter().enumerate() {
                if let Some(xi) = pad_index(x as i64 + t as i64 - r, w, padding) {
                    acc += kv * f64::from(map.data[y * w + xi]);
                }
            }
            tmp[y * w + x] = acc;
        }
    }
    let mut out = ProbMap::zeros(w, h);
    for y in 0..h {
        for x in 0..w {
            let mut acc = 0.0;
            for (t, kv) in k.iter().enumerate() {
                if let Some(yi) = pad_index(y as i64 + t as i64 - r, h, padding) {
                    acc += kv * tmp[yi * w + x];
                }
            }
            out.data[y * w + x] = acc as f32;
        }
    }
    out
}

/// `S(p) = Σ map(q)` over the `size × size` window centred at `p`, zero padded (fidelity §2.4).
pub fn window_sum(map: &ProbMap, size: usize) -> ProbMap {
    let (w, h) = (map.width, map.height);
    let r = size / 2;
    // Row sums then column sums: O(w·h·size), exact for the small windows used.
    let mut rows = vec![0.0f64; w * h];
    for y in 0..h {
        for x in 0..w {
            let (lo, hi) = (x.saturating_sub(r), (x + r).min(w - 1));
            rows[y * w + x] = (lo..=hi).map(|i| f64::from(map.data[y * w + i])).sum();
        }
    }
    let mut out = ProbMap::zeros(w, h);
    for y in 0..h {
        let (lo, hi) = (y.saturating_sub(r), (y + r).min(h - 1));
        for x in 0..w {
            out.data[y * w + x] = (lo..=hi).map(|j| rows[j * w + x]).sum::<f64>() as f32;
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_core::Features;

    #[test]
    fn keypoints_round_half_to_even() {
        let kps = [(0.5, 0.5), (1.5, 2.5), (3.49, 0.0), (-0.4, 0.0), (9.6, 0.0)];
        let f = Features::new(
            kps.iter().map(|&(x, y)| Keypoint::new(x, y, 1.0)).collect(),
            None,
        )
        .unwrap();
        let m = detections_to_prob_map(&f.keypoints, 10, 4);
        let ones: Vec<usize> = (0..40).filter(|&i| m.data[i] == 1.0).collect();
        // (0.5,0.5)→(0,0); (1.5,2.5)→(2,2); (3.49,0)→(3,0); (−0.4,0)→(0,0); 9.6 → 10 dropped.
        assert_eq!(ones, vec![0, 3, 22]);
    }

    #[test]
    fn gaussian_weights_match_the_reference() {
        let k3 = gaussian_kernel_1d(3);
        assert!((k3[1] * k3[1] - 0.2725).abs() < 1e-4);
        assert!((k3[0] * k3[1] - 0.1248).abs() < 1e-4);
        assert!((k3[0] * k3[0] - 0.0571).abs() < 1e-4);
        let k5 = gaussian_kernel_1d(5);
        assert!((k5[2] * k5[2] - 0.1366).abs() < 1e-4);
    }

    #[test]
    fn smoothing_keeps_interior_mass_and_pads_as_told() {
        let mut m = ProbMap::zeros(15, 15);
        m.data[7 * 15 + 7] = 1.0;
        let s = gaussian_smooth(&m, 5, SmoothingPadding::Reflect);
        let sum: f32 = s.data.iter().sum();
        assert!((sum - 1.0).abs() < 1e-5);
        // Next to a corner, reflection also reads the point's mirror images; zeros do not.
        let mut c = ProbMap::zeros(7, 5);
        c.data[7 + 1] = 1.0;
        let z: f32 = gaussian_smooth(&c, 3, SmoothingPadding::Zeros)
            .data
            .iter()
            .sum();
        let r: f32 = gaussian_smooth(&c, 3, SmoothingPadding::Reflect)
            .data
            .iter()
            .sum();
        assert!((z - 1.0).abs() < 1e-5 && r > 1.1, "{z} {r}");
    }

    #[test]
    fn window_sum_counts_neighbours() {
        let mut m = ProbMap::zeros(8, 8);
        m.data[0] = 1.0;
        m.data[3 * 8 + 3] = 2.0;
        let s = window_sum(&m, 5);
        assert_eq!(s.data[0], 1.0);
        assert_eq!(s.data[2 * 8 + 2], 3.0);
        assert_eq!(s.data[5 * 8 + 5], 2.0);
        assert_eq!(s.data[6 * 8 + 6], 0.0);
    }
}
