//! The SURF descriptor's window (Bay et al., CVIU 2008, §4.2, as OpenCV samples it): a
//! `win × win` square around the keypoint, rotated to its orientation and sampled from the
//! 8-bit image, then area-averaged down to the `dst × dst` patch the gradients are taken on.
//!
//! Large keypoints have windows of hundreds of pixels a side, so the window is not stored:
//! each row is sampled into one line buffer and reduced horizontally at once, and only the
//! `win × dst` reduced rows are kept for the vertical pass. The arithmetic (sample positions,
//! rounding, the order of every sum) is that of sampling the whole window and resizing it.

use super::integral::round_i;
use super::window_avx512::{self, PAD};
use xpoint_geometry::floor_i;

/// Window rows sampled at once (the vector rows' lanes).
const BLOCK: usize = 8;

/// A row-major 8-bit gray image borrowed for sampling.
#[derive(Clone, Copy, Debug)]
pub(crate) struct GrayView<'a> {
    /// Pixels, `height × width`.
    pub data: &'a [u8],
    /// `data` followed by at least [`PAD`] more bytes (for the vector rows), or just `data`.
    pub padded: &'a [u8],
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
}

/// `pixels` with [`PAD`] zero bytes after them, the buffer of [`GrayView::new`].
pub(crate) fn padded(pixels: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(pixels.len() + PAD);
    out.extend_from_slice(pixels);
    out.extend([0; PAD]);
    out
}

impl<'a> GrayView<'a> {
    /// A view of the `width × height` image at the start of `buf` (see [`padded`]).
    pub fn new(buf: &'a [u8], width: usize, height: usize) -> Self {
        let n = (width * height).min(buf.len());
        GrayView {
            data: &buf[..n],
            padded: buf,
            width,
            height,
        }
    }

    #[inline]
    fn at(&self, x: usize, y: usize) -> u8 {
        self.data[y * self.width + x]
    }
}

/// The `dst × dst` patch of the window of side `win` at `(x, y)`: rotated by `angle`
/// (degrees) and sampled bilinearly, or upright (`None`) and sampled at the nearest pixel.
pub(crate) fn patch(
    img: &GrayView<'_>,
    x: f32,
    y: f32,
    angle: Option<f32>,
    win: usize,
    dst: usize,
) -> Vec<u8> {
    if win == dst || win == 2 * dst {
        let window = match angle {
            Some(a) => rotated_window(img, x, y, a, win),
            None => upright_window(img, x, y, win),
        };
        return area_resize(&window, win, dst);
    }
    match angle {
        Some(a) => {
            let mut rows = RotatedRows::new(img, x, y, a, win);
            area_resize_rows(win, dst, |block| rows.fill(block, win))
        }
        None => {
            let mut rows = UprightRows::new(img, x, y, win);
            area_resize_rows(win, dst, |block| {
                block.chunks_exact_mut(win).for_each(|row| rows.next(row))
            })
        }
    }
}

/// The rows of a rotated window, in order.
struct RotatedRows<'a> {
    img: &'a GrayView<'a>,
    sin_dir: f32,
    cos_dir: f32,
    start_x: f32,
    start_y: f32,
}

impl<'a> RotatedRows<'a> {
    fn new(img: &'a GrayView<'a>, x: f32, y: f32, angle_deg: f32, win: usize) -> Self {
        let dir = angle_deg * (std::f64::consts::PI / 180.0) as f32;
        let sin_dir = -dir.sin();
        let cos_dir = dir.cos();
        let off = -((win as f32 - 1.0) / 2.0);
        RotatedRows {
            img,
            sin_dir,
            cos_dir,
            start_x: x + off * cos_dir + off * sin_dir,
            start_y: y - off * sin_dir + off * cos_dir,
        }
    }

    /// Samples the next rows into `block` (whole rows of `win`), eight at a time on the
    /// vector rows where they serve.
    fn fill(&mut self, block: &mut [u8], win: usize) {
        #[cfg(target_arch = "x86_64")]
        if window_avx512::usable(self.img) {
            let lanes = block.len() / win;
            let (mut xs, mut ys) = ([0.0f64; BLOCK], [0.0f64; BLOCK]);
            for l in 0..BLOCK {
                // Lanes past `lanes` sample a repeat of the last row and are not stored.
                (xs[l], ys[l]) = (f64::from(self.start_x), f64::from(self.start_y));
                if l + 1 < lanes {
                    self.start_x += self.sin_dir;
                    self.start_y += self.cos_dir;
                }
            }
            self.start_x += self.sin_dir;
            self.start_y += self.cos_dir;
            let (step_x, step_y) = (f64::from(self.cos_dir), -f64::from(self.sin_dir));
            // SAFETY: `usable` holds, `lanes ≤ BLOCK` rows of `win` fill `block`.
            unsafe { window_avx512::rows(self.img, &xs, &ys, step_x, step_y, win, lanes, block) };
            return;
        }
        block.chunks_exact_mut(win).for_each(|row| self.next(row));
    }

    /// Samples the next row into `row`: bilinearly inside the image, from the nearest
    /// border pixel outside it.
    fn next(&mut self, row: &mut [u8]) {
        let img = self.img;
        let width = img.width;
        let (last_col, last_row) = (width as i64 - 1, img.height as i64 - 1);
        // Steps accumulate in f64 along a row and in f32 across rows, as OpenCV does, so the
        // sample positions (and thus rounding) agree with it.
        let (step_x, step_y) = (f64::from(self.cos_dir), -f64::from(self.sin_dir));
        let mut px = f64::from(self.start_x);
        let mut py = f64::from(self.start_y);
        // The floors are tracked, not recomputed: a step is at most one pixel, so each moves
        // by at most one, and comparing with the current integer is exact and cheap (a float
        // to integer conversion is not, on the x86-64 baseline).
        let (mut fx, mut fy) = (Floor::new(px), Floor::new(py));
        for v in row.iter_mut() {
            let (ix, iy) = (fx.int, fy.int);
            *v = if ix >= 0 && ix < last_col && iy >= 0 && iy < last_row {
                let a = (px - fx.float) as f32;
                let b = (py - fy.float) as f32;
                let base = iy as usize * width + ix as usize;
                let (top, bottom) = (&img.data[base..base + 2], &img.data[base + width..]);
                let p00 = f32::from(top[0]);
                let p01 = f32::from(top[1]);
                let p10 = f32::from(bottom[0]);
                let p11 = f32::from(bottom[1]);
                let val = p00 * (1.0 - a) * (1.0 - b)
                    + p01 * a * (1.0 - b)
                    + p10 * (1.0 - a) * b
                    + p11 * a * b;
                round_small(val).clamp(0, 255) as u8
            } else {
                let cx = (px.round_ties_even() as i64).clamp(0, last_col.max(0)) as usize;
                let cy = (py.round_ties_even() as i64).clamp(0, last_row.max(0)) as usize;
                img.at(cx, cy)
            };
            px += step_x;
            py += step_y;
            fx.follow(px);
            fy.follow(py);
        }
        self.start_x += self.sin_dir;
        self.start_y += self.cos_dir;
    }
}

/// `floor(x)` of a coordinate that moves by at most 1 per step, as an integer and a float.
#[derive(Clone, Copy, Debug)]
struct Floor {
    int: i64,
    float: f64,
}

impl Floor {
    fn new(x: f64) -> Self {
        let int = floor_i(x);
        Floor {
            int,
            float: int as f64,
        }
    }

    /// Moves to `floor(x)`, given that `x` is within one of the previous coordinate.
    #[inline]
    fn follow(&mut self, x: f64) {
        let up = i64::from(x >= self.float + 1.0);
        let down = i64::from(x < self.float);
        self.int += up - down;
        self.float += (up - down) as f64;
    }
}

/// Round half to even of `|v| < 2²²` by its bits: adding 1.5 · 2²³ rounds in the default
/// mode and leaves the rounded value in the low mantissa bits, with no conversion.
#[inline]
fn round_small(v: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    if v.abs() < 4_194_304.0 {
        ((v + MAGIC).to_bits() & 0x007F_FFFF) as i32 - 0x0040_0000
    } else {
        round_i(v)
    }
}

/// The rows of an upright window (angle 270°: an axis-aligned transposed crop), sampled at
/// the nearest pixel with border replication.
struct UprightRows<'a> {
    img: &'a GrayView<'a>,
    start_x: i64,
    start_y: i64,
    row: i64,
}

impl<'a> UprightRows<'a> {
    fn new(img: &'a GrayView<'a>, x: f32, y: f32, win: usize) -> Self {
        let off = -((win as f32 - 1.0) / 2.0);
        UprightRows {
            img,
            start_x: i64::from(round_i(x + off)),
            start_y: i64::from(round_i(y - off)),
            row: 0,
        }
    }

    fn next(&mut self, row: &mut [u8]) {
        let img = self.img;
        let (last_col, last_row) = (img.width as i64 - 1, img.height as i64 - 1);
        let px = (self.start_x + self.row).clamp(0, last_col) as usize;
        for (j, v) in row.iter_mut().enumerate() {
            let py = (self.start_y - j as i64).clamp(0, last_row) as usize;
            *v = img.at(px, py);
        }
        self.row += 1;
    }
}

/// Samples a whole `win × win` rotated window.
fn rotated_window(img: &GrayView<'_>, x: f32, y: f32, angle_deg: f32, win: usize) -> Vec<u8> {
    let mut rows = RotatedRows::new(img, x, y, angle_deg, win);
    let mut out = vec![0u8; win * win];
    out.chunks_exact_mut(win).for_each(|row| rows.next(row));
    out
}

/// Samples a whole `win × win` upright window.
fn upright_window(img: &GrayView<'_>, x: f32, y: f32, win: usize) -> Vec<u8> {
    let mut rows = UprightRows::new(img, x, y, win);
    let mut out = vec![0u8; win * win];
    out.chunks_exact_mut(win).for_each(|row| rows.next(row));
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

/// Shrinks a `src × src` window whose rows `next_rows` yields in order (filling blocks of up to
/// [`BLOCK`] whole rows) to `dst × dst`, as
/// [`area_resize`] shrinks the stored window (the same taps, in the same order).
fn area_resize_rows(src: usize, dst: usize, mut next_rows: impl FnMut(&mut [u8])) -> Vec<u8> {
    let taps = area_taps(src, dst);
    let mut block = vec![0u8; BLOCK * src];
    let mut rows = vec![0.0f32; src * dst];
    for outs in rows.chunks_mut(BLOCK * dst) {
        let lines = &mut block[..outs.len() / dst * src];
        next_rows(lines);
        for (line, out) in lines.chunks_exact(src).zip(outs.chunks_exact_mut(dst)) {
            for &(d, s, w) in &taps {
                out[d] += f32::from(line[s]) * w;
            }
        }
    }
    blend_rows(&rows, &taps, dst)
}

/// The vertical pass of the area resize over horizontally reduced rows (`src × dst`).
fn blend_rows(rows: &[f32], taps: &[(usize, usize, f32)], dst: usize) -> Vec<u8> {
    let mut acc = vec![0.0f32; dst * dst];
    for &(d, s, w) in taps {
        let (out, row) = (
            &mut acc[d * dst..(d + 1) * dst],
            &rows[s * dst..(s + 1) * dst],
        );
        for (a, r) in out.iter_mut().zip(row) {
            *a += r * w;
        }
    }
    acc.iter()
        .map(|&v| round_i(v).clamp(0, 255) as u8)
        .collect()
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
    blend_rows(&rows, &taps, dst)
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

    /// The streamed path gives the bytes of sampling the whole window and resizing it, for
    /// windows inside the image, across its borders and partly outside it, at any angle.
    #[test]
    fn streamed_patch_equals_stored_window() {
        let (w, h) = (97, 71);
        let data: Vec<u8> = (0..w * h)
            .map(|i| ((i * 7919 + (i / w) * 104_729) % 251) as u8)
            .collect();
        let buf = padded(&data);
        let img = GrayView::new(&buf, w, h);
        let mut checked = 0;
        for (k, win) in [22, 25, 30, 41, 43, 57, 64, 100, 131]
            .into_iter()
            .enumerate()
        {
            for (x, y) in [(48.3, 35.7), (3.2, 4.9), (90.0, 66.5), (-5.0, 80.0)] {
                for angle in [
                    None,
                    Some(0.0),
                    Some(33.3 + k as f32),
                    Some(271.9),
                    Some(359.99),
                ] {
                    let stored = match angle {
                        Some(a) => rotated_window(&img, x, y, a, win),
                        None => upright_window(&img, x, y, win),
                    };
                    let expect = area_resize(&stored, win, 21);
                    assert_eq!(
                        patch(&img, x, y, angle, win, 21),
                        expect,
                        "{win} {x} {y} {angle:?}"
                    );
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 9 * 4 * 5);
    }

    #[test]
    fn bit_rounding_is_round_half_to_even() {
        for v in [
            0.0f32,
            0.5,
            1.5,
            2.5,
            254.5,
            255.49,
            -0.5,
            -1.5,
            -3.7,
            1e5 + 0.5,
            5e6,
            -5e6,
        ] {
            assert_eq!(round_small(v), v.round_ties_even() as i32, "{v}");
        }
    }

    #[test]
    fn tracked_floor_follows_unit_steps() {
        for step in [1.0f64, -1.0, 0.999_999_9, -0.3, 1e-9, 0.5] {
            let mut x = -3.25f64;
            let mut f = Floor::new(x);
            for _ in 0..200 {
                x += step;
                f.follow(x);
                assert_eq!(f.int, x.floor() as i64, "{x} {step}");
                assert_eq!(f.float, x.floor());
            }
        }
    }
}
