//! The SURF descriptor (Bay et al., CVIU 2008, §4.2): 64-D, or 128-D when `extended`.
//!
//! A square window of side `20s` (`s = 1.2 · size / 9`), aligned with the keypoint
//! orientation, is resampled from the 8-bit image and area-averaged down to a `21 × 21` patch
//! so that one patch pixel spans `s`. Gradients of side `2s` (2 × 2 pixel differences of the
//! patch) on the resulting `20 × 20` grid are weighted by a Gaussian of σ = 3.3 s centred on
//! the window and summed over `4 × 4` subregions of `5 × 5` samples into
//! `(Σdx, Σdy, Σ|dx|, Σ|dy|)` (or the 8 sign-split sums when extended); the vector is then
//! L2-normalised. Patch rows run along the keypoint direction rotated by −90°, as OpenCV lays
//! them out, so descriptors are comparable with OpenCV's element by element.

use super::orientation::gaussian_kernel;
use super::window::{self, GrayView};

/// Side of the gradient grid.
const PATCH: usize = 20;
/// σ of the descriptor weights, in patch samples.
const DESC_SIGMA: f64 = 3.3;

/// Precomputed Gaussian weights of the `20 × 20` gradient grid.
#[derive(Clone, Debug)]
pub(crate) struct Describer {
    weights: Vec<f32>,
    extended: bool,
}

impl Describer {
    /// A describer producing 64-D (or 128-D when `extended`) vectors.
    pub fn new(extended: bool) -> Self {
        let g = gaussian_kernel(PATCH, DESC_SIGMA);
        let weights = (0..PATCH * PATCH)
            .map(|k| g[k / PATCH] * g[k % PATCH])
            .collect();
        Describer { weights, extended }
    }

    /// Descriptor length.
    pub fn dim(&self) -> usize {
        if self.extended {
            128
        } else {
            64
        }
    }

    /// Describes a keypoint at `(x, y)` with diameter `size`; `angle` is in degrees, `None`
    /// for upright keypoints.
    pub fn describe(
        &self,
        img: &GrayView<'_>,
        x: f32,
        y: f32,
        size: f32,
        angle: Option<f32>,
    ) -> Vec<f32> {
        let s = size * 1.2 / 9.0;
        let win_size = ((PATCH as f32 + 1.0) * s) as usize;
        let patch = window::patch(img, x, y, angle, win_size, PATCH + 1);
        let n = PATCH + 1;
        let mut dx = [0.0f32; PATCH * PATCH];
        let mut dy = [0.0f32; PATCH * PATCH];
        for i in 0..PATCH {
            for j in 0..PATCH {
                let p = |r: usize, c: usize| i32::from(patch[r * n + c]);
                let w = self.weights[i * PATCH + j];
                dx[i * PATCH + j] =
                    (p(i, j + 1) - p(i, j) + p(i + 1, j + 1) - p(i + 1, j)) as f32 * w;
                dy[i * PATCH + j] =
                    (p(i + 1, j) - p(i, j) + p(i + 1, j + 1) - p(i, j + 1)) as f32 * w;
            }
        }
        let mut vec = vec![0.0f32; self.dim()];
        let width = if self.extended { 8 } else { 4 };
        let mut square_mag = 0.0f64;
        for bi in 0..4 {
            for bj in 0..4 {
                let v = &mut vec[(bi * 4 + bj) * width..(bi * 4 + bj + 1) * width];
                for r in bi * 5..bi * 5 + 5 {
                    for c in bj * 5..bj * 5 + 5 {
                        let (tx, ty) = (dx[r * PATCH + c], dy[r * PATCH + c]);
                        if self.extended {
                            let o = if ty >= 0.0 { 0 } else { 2 };
                            v[o] += tx;
                            v[o + 1] += tx.abs();
                            let o = if tx >= 0.0 { 4 } else { 6 };
                            v[o] += ty;
                            v[o + 1] += ty.abs();
                        } else {
                            v[0] += tx;
                            v[1] += ty;
                            v[2] += tx.abs();
                            v[3] += ty.abs();
                        }
                    }
                }
                square_mag += v.iter().map(|&a| f64::from(a * a)).sum::<f64>();
            }
        }
        // Unit length gives invariance to contrast.
        let scale = (1.0 / (square_mag.sqrt() + f64::from(f32::EPSILON))) as f32;
        vec.iter_mut().for_each(|v| *v *= scale);
        vec
    }
}
