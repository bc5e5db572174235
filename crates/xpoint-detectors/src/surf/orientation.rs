//! Dominant orientation from Haar-wavelet responses (Bay et al., CVIU 2008, §4.1).
//!
//! With `s = 1.2 · size / 9` (the Gaussian scale of the detection), Haar responses of side
//! `4s` (rounded to an even number) are sampled at the integer offsets of a disc of radius 6
//! (in units of `s`), weighted by a Gaussian of σ = 2.5 (i.e. 2.5 s), and a window of π/3
//! slides in 5° steps; the longest summed vector gives the orientation in degrees `[0, 360)`.

use super::integral::{round_i, scale_pattern, HaarBox, Integral};

/// Radius of the sampling disc, in units of `s`.
const ORI_RADIUS: i32 = 6;
/// σ of the sample weights, in units of `s`.
const ORI_SIGMA: f64 = 2.5;
/// Angular step of the sliding window, degrees.
const ORI_SEARCH_INC: usize = 5;
/// Width of the sliding window, degrees.
const ORI_WIN: i32 = 60;

/// Horizontal Haar wavelet on a 4-pixel grid: left half −1, right half +1.
const HAAR_X: [[i32; 5]; 2] = [[0, 0, 2, 4, -1], [2, 0, 4, 4, 1]];
/// Vertical Haar wavelet on a 4-pixel grid: top half +1, bottom half −1.
const HAAR_Y: [[i32; 5]; 2] = [[0, 0, 4, 2, 1], [0, 2, 4, 4, -1]];

/// Sample offsets `(dx, dy)` of the disc and their Gaussian weights.
#[derive(Clone, Debug)]
pub(crate) struct OrientationSampler {
    offsets: Vec<(f32, f32, f32)>,
}

/// A normalised 1-D Gaussian of `n` taps centred at `(n − 1) / 2`, as f32.
pub(crate) fn gaussian_kernel(n: usize, sigma: f64) -> Vec<f32> {
    let c = (n as f64 - 1.0) * 0.5;
    let raw: Vec<f64> = (0..n)
        .map(|i| (-(i as f64 - c).powi(2) / (2.0 * sigma * sigma)).exp())
        .collect();
    let sum: f64 = raw.iter().sum();
    raw.iter().map(|v| (v / sum) as f32).collect()
}

impl OrientationSampler {
    /// Precomputes the disc.
    pub fn new() -> Self {
        let g = gaussian_kernel((2 * ORI_RADIUS + 1) as usize, ORI_SIGMA);
        let mut offsets = Vec::new();
        for i in -ORI_RADIUS..=ORI_RADIUS {
            for j in -ORI_RADIUS..=ORI_RADIUS {
                if i * i + j * j <= ORI_RADIUS * ORI_RADIUS {
                    let w = g[(i + ORI_RADIUS) as usize] * g[(j + ORI_RADIUS) as usize];
                    offsets.push((i as f32, j as f32, w));
                }
            }
        }
        OrientationSampler { offsets }
    }

    /// Orientation in degrees of a keypoint at `(x, y)` with diameter `size`, or `None` when
    /// no wavelet fits inside the image (the keypoint is then dropped).
    pub fn orientation(&self, ii: &Integral, x: f32, y: f32, size: f32) -> Option<f32> {
        let s = size * 1.2 / 9.0;
        let wav = 2 * round_i(2.0 * s);
        let wav_u = usize::try_from(wav).ok()?;
        let haar_x: [HaarBox; 2] = scale_pattern(&HAAR_X, 4, wav, ii.stride);
        let haar_y: [HaarBox; 2] = scale_pattern(&HAAR_Y, 4, wav, ii.stride);
        let half = (wav - 1) as f32 / 2.0;
        let mut samples: Vec<(f32, f32, i32)> = Vec::with_capacity(self.offsets.len());
        for &(dx, dy, w) in &self.offsets {
            let px = round_i(x + dx * s - half);
            let py = round_i(y + dy * s - half);
            if py < 0 || px < 0 {
                continue;
            }
            let (px, py) = (px as usize, py as usize);
            if py + wav_u >= ii.rows || px + wav_u >= ii.stride {
                continue;
            }
            let origin = py * ii.stride + px;
            let vx = ii.eval(origin, &haar_x) * w;
            let vy = ii.eval(origin, &haar_y) * w;
            samples.push((vx, vy, round_i(fast_atan2_deg(vy, vx))));
        }
        if samples.is_empty() {
            return None;
        }
        // A sample is in the window when its rounded angle is within 30° of the start, with
        // wrap-around; the bounds are exclusive on both sides, as OpenCV's. All 72 windows
        // accumulate side by side, each in sample order (adding 0.0 for samples outside
        // leaves a sum bit-identical), which lets the inner loop vectorise.
        const N_WIN: usize = 360 / ORI_SEARCH_INC;
        let mut sum_x = [0.0f32; N_WIN];
        let mut sum_y = [0.0f32; N_WIN];
        for &(vx, vy, a) in &samples {
            for (w, (sx, sy)) in sum_x.iter_mut().zip(sum_y.iter_mut()).enumerate() {
                let d = (a - (w * ORI_SEARCH_INC) as i32).abs();
                let inside = !(ORI_WIN / 2..=360 - ORI_WIN / 2).contains(&d);
                *sx += if inside { vx } else { 0.0 };
                *sy += if inside { vy } else { 0.0 };
            }
        }
        let (mut best_x, mut best_y, mut best_mod) = (0.0f32, 0.0f32, 0.0f32);
        for (&sx, &sy) in sum_x.iter().zip(&sum_y) {
            let m = sx * sx + sy * sy;
            if m > best_mod {
                best_mod = m;
                best_x = sx;
                best_y = sy;
            }
        }
        let angle = fast_atan2_deg(-best_y, best_x);
        // The approximation can return exactly 360 for tiny negative y; keep `[0, 360)`.
        Some(if angle >= 360.0 { angle - 360.0 } else { angle })
    }
}

/// `atan2(y, x)` in degrees `[0, 360]`, by the 7th-order minimax polynomial OpenCV uses
/// (error ≈ 0.01°); using it keeps the per-sample angle bins identical to OpenCV's.
pub(crate) fn fast_atan2_deg(y: f32, x: f32) -> f32 {
    const K: f32 = 180.0 / std::f32::consts::PI;
    const P1: f32 = 0.999_787_84 * K;
    const P3: f32 = -0.325_808_4 * K;
    const P5: f32 = 0.155_578_65 * K;
    const P7: f32 = -0.044_326_556 * K;
    let (ax, ay) = (x.abs(), y.abs());
    let eps = f64::EPSILON as f32;
    let poly = |c: f32| {
        let c2 = c * c;
        (((P7 * c2 + P5) * c2 + P3) * c2 + P1) * c
    };
    let mut a = if ax >= ay {
        poly(ay / (ax + eps))
    } else {
        90.0 - poly(ax / (ay + eps))
    };
    if x < 0.0 {
        a = 180.0 - a;
    }
    if y < 0.0 {
        a = 360.0 - a;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_atan_is_close() {
        for k in 0..720 {
            let t = (k as f32 * 0.5 + 0.1).to_radians();
            let (y, x) = (t.sin() * 3.0, t.cos() * 3.0);
            let want = y.atan2(x).to_degrees().rem_euclid(360.0);
            let got = fast_atan2_deg(y, x);
            let d = (got - want).abs().min(360.0 - (got - want).abs());
            assert!(d < 0.02, "{k}: {got} vs {want}");
        }
    }

    #[test]
    fn disc_has_113_samples() {
        let s = OrientationSampler::new();
        assert_eq!(s.offsets.len(), 113);
        let total: f32 = s.offsets.iter().map(|o| o.2).sum();
        assert!(total < 1.0 && total > 0.9);
    }
}
