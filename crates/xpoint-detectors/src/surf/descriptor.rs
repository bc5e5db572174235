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

use super::integral::round_i;
use super::orientation::gaussian_kernel;
use xpoint_geometry::floor_i;

/// Side of the gradient grid.
const PATCH: usize = 20;
/// σ of the descriptor weights, in patch samples.
const DESC_SIGMA: f64 = 3.3;

/// A row-major 8-bit gray image borrowed for sampling.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GrayView<'a> {
    /// Pixels, `height × width`.
    pub data: &'a [u8],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

impl GrayView<'_> {
    #[inline]
    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }
}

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
        let win = match angle {
            Some(a) => rotated_window(img, x, y, a, win_size),
            None => upright_window(img, x, y, win_size),
        };
        let patch = area_resize(&win, win_size, PATCH + 1);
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

/// Samples a `win × win` window centred at `(x, y)`, rotated by `angle_deg`, bilinearly
/// inside the image and from the nearest border pixel outside it.
fn rotated_window(img: &GrayView<'_>, x: f32, y: f32, angle_deg: f32, win: usize) -> Vec<u8> {
    let dir = angle_deg * (std::f64::consts::PI / 180.0) as f32;
    let sin_dir = -dir.sin();
    let cos_dir = dir.cos();
    let off = -((win as f32 - 1.0) / 2.0);
    let mut start_x = x + off * cos_dir + off * sin_dir;
    let mut start_y = y - off * sin_dir + off * cos_dir;
    let (last_col, last_row) = (img.width as i64 - 1, img.height as i64 - 1);
    let mut out = vec![0u8; win * win];
    for row in out.chunks_exact_mut(win) {
        // Steps accumulate in f64 along a row and in f32 across rows, as OpenCV does, so the
        // sample positions (and thus rounding) agree with it.
        let mut px = f64::from(start_x);
        let mut py = f64::from(start_y);
        for v in row.iter_mut() {
            let ix = floor_i(px);
            let iy = floor_i(py);
            *v = if ix >= 0 && ix < last_col && iy >= 0 && iy < last_row {
                let a = (px - ix as f64) as f32;
                let b = (py - iy as f64) as f32;
                let base = iy as usize * img.width + ix as usize;
                let p00 = f32::from(img.data[base]);
                let p01 = f32::from(img.data[base + 1]);
                let p10 = f32::from(img.data[base + img.width]);
                let p11 = f32::from(img.data[base + img.width + 1]);
                let val = p00 * (1.0 - a) * (1.0 - b)
                    + p01 * a * (1.0 - b)
                    + p10 * (1.0 - a) * b
                    + p11 * a * b;
                round_i(val).clamp(0, 255) as u8
            } else {
                let cx = (px.round_ties_even() as i64).clamp(0, last_col.max(0)) as usize;
                let cy = (py.round_ties_even() as i64).clamp(0, last_row.max(0)) as usize;
                img.at(cx, cy)
            };
            px += f64::from(cos_dir);
            py -= f64::from(sin_dir);
        }
        start_x += sin_dir;
        start_y += cos_dir;
    }
    out
}

/// The upright case of [`rotated_window`] (angle 270°, an axis-aligned transposed crop) with
/// nearest-pixel sampling and border replication.
fn upright_window(img: &GrayView<'_>, x: f32, y: f32, win: usize) -> Vec<u8> {
    let off = -((win as f32 - 1.0) / 2.0);
    let start_x = i64::from(round_i(x + off));
    let start_y = i64::from(round_i(y - off));
    let (last_col, last_row) = (img.width as i64 - 1, img.height as i64 - 1);
    let mut out = vec![0u8; win * win];
    for (i, row) in out.chunks_exact_mut(win).enumerate() {
        let px = (start_x + i as i64).clamp(0, last_col) as usize;
        for (j, v) in row.iter_mut().enumerate() {
            let py = (start_y - j as i64).clamp(0, last_row) as usize;
            *v = img.at(px, py);
        }
    }
    out
}

/// Area-weighted taps `(dst, src, weight)` for shrinking `src_len` samples to `dst_len`.
fn area_taps(src_len: usize, dst_len: usize) -> Vec<(usize, usize, f32)> {
    let scale = src_len as f64 / dst_len as f64;
    let mut taps = Vec::with_capacity(src_len * 2);
    for d in 0..dst_len {
        let f1 = d as f64 * scale;
        let f2 = f1 + scale;
        let cell = scale.min(src_len as f64 - f1);
        let s2 = (f2.floor() as usize).min(src_len - 1);
        let s1 = (f1.ceil() as usize).min(s2);
        // Partial pixels below 1e-3 are ignored, which keeps integer ratios to whole pixels.
        if s1 as f64 - f1 > 1e-3 {
            taps.push((d, s1 - 1, ((s1 as f64 - f1) / cell) as f32));
        }
        for sx in s1..s2 {
            taps.push((d, sx, (1.0 / cell) as f32));
        }
        if f2 - s2 as f64 > 1e-3 {
            taps.push((d, s2, ((f2 - s2 as f64).min(1.0).min(cell) / cell) as f32));
        }
    }
    taps
}

/// Shrinks a square `src × src` 8-bit image to `dst × dst` by pixel-area averaging.
fn area_resize(img: &[u8], src: usize, dst: usize) -> Vec<u8> {
    if src == dst {
        return img.to_vec();
    }
    if src == 2 * dst {
        // OpenCV's dedicated 2 × 2 path rounds ties up (`(sum + 2) >> 2`), unlike the general
        // path; a quarter of all 2 × 2 sums are ties, so this matters for size-15 keypoints.
        let mut out = vec![0u8; dst * dst];
        for (k, v) in out.iter_mut().enumerate() {
            let (r, c) = (2 * (k / dst), 2 * (k % dst));
            let sum: u32 = [(r, c), (r, c + 1), (r + 1, c), (r + 1, c + 1)]
                .iter()
                .map(|&(y, x)| u32::from(img[y * src + x]))
                .sum();
            *v = ((sum + 2) >> 2) as u8;
        }
        return out;
    }
    let taps = area_taps(src, dst);
    // Rows first: every source row is reduced horizontally, then rows are blended.
    let mut rows = vec![0.0f32; src * dst];
    for (r, line) in img.chunks_exact(src).enumerate() {
        let out = &mut rows[r * dst..(r + 1) * dst];
        for &(d, s, w) in &taps {
            out[d] += f32::from(line[s]) * w;
        }
    }
    let mut acc = vec![0.0f32; dst * dst];
    for &(d, s, w) in &taps {
        for c in 0..dst {
            acc[d * dst + c] += rows[s * dst + c] * w;
        }
    }
    acc.iter()
        .map(|&v| round_i(v).clamp(0, 255) as u8)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn area_taps_sum_to_one() {
        for src in [21, 25, 30, 42, 63, 100] {
            let taps = area_taps(src, 21);
            for d in 0..21 {
                let s: f32 = taps.iter().filter(|t| t.0 == d).map(|t| t.2).sum();
                assert!((s - 1.0).abs() < 1e-4, "{src} {d} {s}");
            }
        }
    }

    #[test]
    fn integer_ratio_averages_blocks() {
        let img: Vec<u8> = (0..16).map(|i| (i * 10) as u8).collect();
        let out = area_resize(&img, 4, 2);
        // Block (0,0) holds 0, 10, 40, 50: the tie 25 stays; (0, 1, 1, 0) rounds 0.5 up.
        assert_eq!(out[0], 25);
        assert_eq!(area_resize(&[0, 1, 1, 0], 2, 1), vec![1]);
    }
}
