//! Perspective warping of images: OpenCV `warpPerspective` semantics with exact float math, and
//! the reference's kornia tensor warper (fidelity §1.4) for label export.

use nalgebra::{Matrix3, Vector3};
use rayon::prelude::*;

use crate::floor_i;
use crate::warp::grid_sample::{taps, GridSampleOptions, Padding};
use crate::{Error, Homography, Image, Result};

/// How pixel values are interpolated between source pixel centres.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Interpolation {
    /// The nearest source pixel (`floor(X + 0.5)` in [`warp_perspective`]).
    Nearest,
    /// Bilinear interpolation of the four surrounding pixels.
    Bilinear,
}

/// What [`warp_perspective`] reads outside the source image (OpenCV border modes).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Border {
    /// A constant value (`BORDER_CONSTANT` with this `borderValue`).
    Constant(f32),
    /// The nearest edge pixel: `aaa|abcd|ddd` (`BORDER_REPLICATE`).
    Replicate,
    /// Mirror including the edge pixel: `cba|abcd|dcb` (`BORDER_REFLECT`).
    Reflect,
    /// Mirror about the edge pixel: `dcb|abcd|cba` (`BORDER_REFLECT_101`, the reference's
    /// augmentation border).
    Reflect101,
}

/// Coordinates beyond this are clamped so that integer arithmetic on them cannot overflow;
/// such points are far outside any image anyway.
const COORD_LIMIT: f64 = (1u64 << 40) as f64;

/// Warps `img` by `h` into an `out_width × out_height` image: `dst(x, y) = src(H⁻¹ · (x, y))`,
/// as OpenCV's `warpPerspective` without `WARP_INVERSE_MAP`.
///
/// The source position is computed exactly in f64 (no 1/32-pixel quantisation); a destination
/// pixel on the horizon of `H⁻¹` samples at source position `(0, 0)`, as OpenCV does. Works for
/// any channel count; rows are processed in parallel.
///
/// Errors when the output size is zero (or too large to allocate).
///
/// ```
/// use xpoint_geometry::warp::{warp_perspective, Border, Interpolation};
/// use xpoint_core::{Homography, Image};
///
/// let img = Image::filled(64, 48, 0.5)?;
/// let shift = Homography::from_rows([[1.0, 0.0, 3.0], [0.0, 1.0, -2.0], [0.0, 0.0, 1.0]])?;
/// let out = warp_perspective(&img, &shift, 64, 48, Interpolation::Bilinear, Border::Constant(0.0))?;
/// assert_eq!(out.get(0, 0, 0), 0.0); // its source (-3, 2) is outside
/// assert_eq!(out.get(10, 10, 0), 0.5);
/// # Ok::<(), xpoint_core::Error>(())
/// ```
pub fn warp_perspective(
    img: &Image,
    h: &Homography,
    out_width: usize,
    out_height: usize,
    interpolation: Interpolation,
    border: Border,
) -> Result<Image> {
    check_out_size(out_width, out_height, img.channels())?;
    let inv = *h.inverse().matrix();
    let (w, hgt, ch) = (img.width(), img.height(), img.channels());
    let src = img.data();
    let mut out = vec![0.0f32; out_width * out_height * ch];
    out.par_chunks_mut(out_width * ch)
        .enumerate()
        .for_each(|(y, row)| {
            for (x, px) in row.chunks_exact_mut(ch).enumerate() {
                let (sx, sy) = source_position(&inv, x as f64, y as f64);
                match interpolation {
                    Interpolation::Nearest => {
                        let xi = floor_i(sx + 0.5);
                        let yi = floor_i(sy + 0.5);
                        match (border_index(xi, w, border), border_index(yi, hgt, border)) {
                            (Some(xi), Some(yi)) => {
                                let base = (yi * w + xi) * ch;
                                px.copy_from_slice(&src[base..base + ch]);
                            }
                            _ => px.fill(constant_of(border)),
                        }
                    }
                    Interpolation::Bilinear => bilinear(src, w, hgt, ch, sx, sy, border, px),
                }
            }
        });
    Image::new(out_width, out_height, ch, out)
}

/// The source position `H⁻¹ · (x, y)` of a destination pixel, clamped to a safe range.
///
/// `w == 0` gives `(0, 0)`: OpenCV replaces `1/w` by 0 there.
pub(crate) fn source_position(inv: &Matrix3<f64>, x: f64, y: f64) -> (f64, f64) {
    let v = inv * Vector3::new(x, y, 1.0);
    let s = if v.z == 0.0 { 0.0 } else { 1.0 / v.z };
    let clamp = |c: f64| {
        if c.is_nan() {
            COORD_LIMIT
        } else {
            c.clamp(-COORD_LIMIT, COORD_LIMIT)
        }
    };
    (clamp(v.x * s), clamp(v.y * s))
}

/// The source index read for index `i` on an axis of length `n`; `None` for a constant border.
fn border_index(i: i64, n: usize, border: Border) -> Option<usize> {
    let len = n as i64;
    if (0..len).contains(&i) {
        return Some(i as usize);
    }
    let r = match border {
        Border::Constant(_) => return None,
        Border::Replicate => i.clamp(0, len - 1),
        Border::Reflect => {
            let m = i.rem_euclid(2 * len);
            if m < len {
                m
            } else {
                2 * len - 1 - m
            }
        }
        Border::Reflect101 => {
            if len == 1 {
                0
            } else {
                let period = 2 * len - 2;
                let m = i.rem_euclid(period);
                if m < len {
                    m
                } else {
                    period - m
                }
            }
        }
    };
    Some(r as usize)
}

fn constant_of(border: Border) -> f32 {
    match border {
        Border::Constant(v) => v,
        _ => 0.0,
    }
}

/// Bilinear value at `(sx, sy)`; each tap goes through the border rule on its own, as OpenCV's
/// `remap` does near the edges.
#[allow(clippy::too_many_arguments)]
fn bilinear(
    src: &[f32],
    w: usize,
    h: usize,
    ch: usize,
    sx: f64,
    sy: f64,
    border: Border,
    px: &mut [f32],
) {
    let (xi, yi) = (floor_i(sx), floor_i(sy));
    let (fx, fy) = (sx - xi as f64, sy - yi as f64);
    let cols = [border_index(xi, w, border), border_index(xi + 1, w, border)];
    let rows = [border_index(yi, h, border), border_index(yi + 1, h, border)];
    let wx = [1.0 - fx, fx];
    let wy = [1.0 - fy, fy];
    let fill = f64::from(constant_of(border));
    for (c, out) in px.iter_mut().enumerate() {
        let mut acc = 0.0f64;
        for (r, wyk) in rows.iter().zip(wy) {
            for (col, wxk) in cols.iter().zip(wx) {
                let v = match (r, col) {
                    (Some(r), Some(col)) => f64::from(src[(r * w + col) * ch + c]),
                    _ => fill,
                };
                acc += wyk * wxk * v;
            }
        }
        *out = acc as f32;
    }
}

fn check_out_size(out_width: usize, out_height: usize, channels: usize) -> Result<()> {
    let too_big = out_width
        .checked_mul(out_height)
        .and_then(|n| n.checked_mul(channels))
        .is_none_or(|n| n > isize::MAX as usize / 4);
    if out_width == 0 || out_height == 0 || too_big {
        return Err(Error::invalid(
            "output size",
            format!("{out_width}x{out_height}"),
            "must be non-empty and fit in memory",
        ));
    }
    Ok(())
}

/// The reference's tensor warper (kornia 0.1.4 `warp_perspective` on PyTorch ≥ 1.3, fidelity §1.4),
/// used in homographic adaptation; reproduce it where labels must match the reference.
///
/// `h` is normalised to the corner-aligned `[−1, 1]` range, the destination grid is mapped by
/// its inverse (no division where `|w| ≤ 1e-8`) and sampled by `grid_sample` with
/// `align_corners = false`. In source pixels this reads
/// `x_s = x'·W/(W−1) − 0.5`, `y_s = y'·H/(H−1) − 0.5` with `(x', y') = H⁻¹·(x, y)`: even the
/// identity stretches by `W/(W−1)` about the centre. `Padding::Reflection` mirrors about
/// `−0.5` and `W − 0.5` (OpenCV's `BORDER_REFLECT`); nearest rounds ties to even.
///
/// Errors when the source or output has a side shorter than 2 (the normalisation divides by
/// `size − 1`).
pub fn warp_perspective_reference_compat(
    img: &Image,
    h: &Homography,
    out_width: usize,
    out_height: usize,
    interpolation: Interpolation,
    padding: Padding,
) -> Result<Image> {
    check_out_size(out_width, out_height, img.channels())?;
    let (w, hgt, ch) = (img.width(), img.height(), img.channels());
    for (what, a, b) in [
        ("source size", w, hgt),
        ("output size", out_width, out_height),
    ] {
        if a < 2 || b < 2 {
            return Err(Error::invalid(
                what,
                format!("{a}x{b}"),
                "the reference-compatible warper needs at least 2 pixels per side",
            ));
        }
    }
    // Pixel → corner-aligned normalised coordinates, and back for the destination grid.
    let norm = |sw: usize, sh: usize| {
        let (a, b) = (2.0 / (sw as f64 - 1.0), 2.0 / (sh as f64 - 1.0));
        Matrix3::new(a, 0.0, -1.0, 0.0, b, -1.0, 0.0, 0.0, 1.0)
    };
    let n_src = norm(w, hgt);
    // The exact inverse of the matrix as given (not renormalised), so that the 1e-8 test on the
    // homogeneous coordinate sees the same scale as kornia's.
    let m = h.matrix();
    let m_inv = m
        .try_inverse()
        .ok_or_else(|| Error::Degenerate(format!("homography {m:?} is not invertible")))?;
    let (a, b) = (
        (out_width as f64 - 1.0) / 2.0,
        (out_height as f64 - 1.0) / 2.0,
    );
    let n_dst_inv = Matrix3::new(a, 0.0, a, 0.0, b, b, 0.0, 0.0, 1.0);
    let grid_map = n_src * m_inv * n_dst_inv;
    let opts = GridSampleOptions {
        mode: interpolation,
        padding,
        align_corners: false,
    };
    let src = img.data();
    let (sx_w, sy_h) = (
        2.0 / (out_width as f64 - 1.0),
        2.0 / (out_height as f64 - 1.0),
    );
    let mut out = vec![0.0f32; out_width * out_height * ch];
    out.par_chunks_mut(out_width * ch)
        .enumerate()
        .for_each(|(i, row)| {
            let v = i as f64 * sy_h - 1.0;
            for (j, px) in row.chunks_exact_mut(ch).enumerate() {
                let u = j as f64 * sx_w - 1.0;
                let p = grid_map * Vector3::new(u, v, 1.0);
                let s = if p.z.abs() > 1e-8 { 1.0 / p.z } else { 1.0 };
                let t = taps(p.x * s, p.y * s, w, hgt, opts);
                for (c, o) in px.iter_mut().enumerate() {
                    *o = t.apply(|k| src[k * ch + c]) as f32;
                }
            }
        });
    Image::new(out_width, out_height, ch, out)
}

#[cfg(test)]
mod tests;
