//! Convolution without im2col: with the input padded once, the receptive field of tap
//! `(ky, kx)` for every output pixel is the padded plane read from offset `ky·Wp + kx` with the
//! plane's own row stride, so a `kh×kw` convolution is `kh·kw` accumulating GEMMs on strided
//! views of the padded input (`out (O × Ho·Wp) += W_tap (O × C) · P_shift (C × Ho·Wp)`).
//! The output is computed on the padded width `Wp`; its last `Wp − Wo` columns are garbage
//! and dropped. Nothing of the 9× larger im2col matrix is ever written.
//!
//! Shapes: input `C×H×W` per image, kernel `O×C×kh×kw`, padded plane `C×Hp×Wp` with
//! `Hp = H + 2·ph`, `Wp = W + 2·pw`, output `O×Ho×Wo`.

use gemm::{gemm, Parallelism};
use rayon::prelude::*;

use crate::pool::Pool;

/// How the border is filled.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PadMode {
    /// Zeros (the convolution's own padding).
    Zeros,
    /// Mirror without repeating the edge (PyTorch's `ReflectionPad2d`).
    Reflect,
}

/// One image's convolution geometry.
#[derive(Clone, Copy, Debug)]
pub struct Plane {
    pub c: usize,
    pub h: usize,
    pub w: usize,
    pub o: usize,
    pub kh: usize,
    pub kw: usize,
    pub ph: usize,
    pub pw: usize,
}

impl Plane {
    pub fn padded(&self) -> (usize, usize) {
        (self.h + 2 * self.ph, self.w + 2 * self.pw)
    }
    pub fn out_hw(&self) -> (usize, usize) {
        let (hp, wp) = self.padded();
        (hp + 1 - self.kh, wp + 1 - self.kw)
    }
    /// Elements of the padded buffer: the planes plus the overrun of the last taps' views.
    fn padded_len(&self) -> usize {
        let (hp, wp) = self.padded();
        self.c * hp * wp + self.kw
    }
}

pub fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let mut i = i;
    if i < 0 {
        i = -i;
    }
    if i >= n {
        i = 2 * (n - 1) - i;
    }
    i.clamp(0, n - 1) as usize
}

/// The padded copy of one image `C×H×W` (see [`Plane::padded_len`]).
pub fn pad_plane(x: &[f32], p: &Plane, mode: PadMode) -> Vec<f32> {
    let mut out = Vec::new();
    pad_plane_into(x, p, mode, &mut out);
    out
}

/// [`pad_plane`] into `out`, whose earlier contents are all overwritten.
pub fn pad_plane_into(x: &[f32], p: &Plane, mode: PadMode, out: &mut Vec<f32>) {
    let (hp, wp) = p.padded();
    resize_stale(out, p.padded_len());
    let (planes, tail) = out.split_at_mut(p.c * hp * wp);
    tail.fill(0.0);
    planes
        .par_chunks_mut(hp * wp)
        .enumerate()
        .for_each(|(ci, dst)| {
            let src = &x[ci * p.h * p.w..(ci + 1) * p.h * p.w];
            for yp in 0..hp {
                let y = yp as isize - p.ph as isize;
                let d = &mut dst[yp * wp..(yp + 1) * wp];
                let row = match mode {
                    PadMode::Zeros if y < 0 || y >= p.h as isize => {
                        d.fill(0.0);
                        continue;
                    }
                    PadMode::Zeros => y as usize,
                    PadMode::Reflect => reflect(y, p.h),
                };
                let s = &src[row * p.w..(row + 1) * p.w];
                d[p.pw..p.pw + p.w].copy_from_slice(s);
                for k in 0..p.pw {
                    let (left, right) = match mode {
                        PadMode::Zeros => (0.0, 0.0),
                        PadMode::Reflect => (
                            s[reflect(k as isize + 1, p.w)],
                            s[reflect(p.w as isize - 2 - k as isize, p.w)],
                        ),
                    };
                    d[p.pw - 1 - k] = left;
                    d[p.pw + p.w + k] = right;
                }
            }
        });
}

/// Sets `v`'s length to `len` without clearing what it held (only new elements are zeroed):
/// for buffers that are overwritten entirely.
pub(crate) fn resize_stale(v: &mut Vec<f32>, len: usize) {
    if v.len() >= len {
        v.truncate(len);
    } else {
        v.resize(len, 0.0);
    }
}

/// Scratch buffers of earlier eval convolutions (padded planes and padded-width outputs of up
/// to 64×514×642 floats): reusing them spares the page faults and zeroing of fresh memory on
/// every layer.
pub static SCRATCH: Pool<Vec<f32>> = Pool::new(2);

/// Output columns (on the padded width) per GEMM tile: a tile of the output and of each view
/// stays in the caches across the `kh·kw` accumulations.
const TILE: usize = 2048;

/// `O × Ho·Wp` (padded-width layout) convolution of one padded image with `kernel`
/// (`O×C×kh×kw`, the PyTorch layout) — garbage in the last `Wp − Wo` columns of each row.
pub fn conv_padded(padded: &[f32], kernel: &[f32], p: &Plane) -> Vec<f32> {
    let mut out = Vec::new();
    conv_padded_into(padded, kernel, p, &mut out);
    out
}

/// [`conv_padded`] into `out`, whose earlier contents are all overwritten (the first tap's
/// GEMM does not read its destination).
pub fn conv_padded_into(padded: &[f32], kernel: &[f32], p: &Plane, out: &mut Vec<f32>) {
    let (hp, wp) = p.padded();
    let (ho, _) = p.out_hw();
    let n = ho * wp;
    let taps = p.kh * p.kw;
    let ckk = p.c * taps;
    resize_stale(out, p.o * n);
    // Tiles own disjoint column ranges of every output row; each is computed by one thread.
    let tiles: Vec<(usize, usize)> = (0..n)
        .step_by(TILE)
        .map(|s| (s, (s + TILE).min(n)))
        .collect();
    let out_ptr = SendPtr(out.as_mut_ptr());
    tiles.par_iter().for_each(|&(s, e)| {
        let dst = out_ptr;
        for t in 0..taps {
            let (ky, kx) = (t / p.kw, t % p.kw);
            let off = ky * wp + kx + s;
            // SAFETY: the tile writes columns s..e of the O rows (stride n) only, which no other
            // tile touches; the view reads stay inside `padded` (its tail covers the overrun of
            // the last taps); the kernel view is O×C with strides (ckk, taps) from tap t.
            unsafe {
                gemm(
                    p.o,
                    e - s,
                    p.c,
                    dst.0.add(s),
                    1,
                    n as isize,
                    t > 0,
                    kernel.as_ptr().add(t),
                    taps as isize,
                    ckk as isize,
                    padded.as_ptr().add(off),
                    1,
                    (hp * wp) as isize,
                    1.0,
                    1.0,
                    false,
                    false,
                    false,
                    Parallelism::None,
                );
            }
        }
    });
}

/// Spreads an output gradient `O×Ho×Wo` onto the padded width (`O×Ho·Wp`, zero garbage
/// columns) so that it lines up with the shifted views.
pub fn widen(grad: &[f32], p: &Plane) -> Vec<f32> {
    let (_, wp) = p.padded();
    let (ho, wo) = p.out_hw();
    let mut out = vec![0f32; p.o * ho * wp];
    out.par_chunks_mut(ho * wp)
        .zip(grad.par_chunks(ho * wo))
        .for_each(|(d, s)| {
            for y in 0..ho {
                d[y * wp..y * wp + wo].copy_from_slice(&s[y * wo..(y + 1) * wo]);
            }
        });
    out
}

/// Adds one image's kernel gradient to `acc` (`O×C×kh×kw`): per tap,
/// `dW_tap (O × C) += G (O × Ho·Wp) · P_shiftᵀ (Ho·Wp × C)`, with `G` from [`widen`].
pub fn add_weight_grad(padded: &[f32], wide_grad: &[f32], p: &Plane, acc: &mut [f32]) {
    let (hp, wp) = p.padded();
    let (ho, _) = p.out_hw();
    let n = ho * wp;
    let taps = p.kh * p.kw;
    let acc_ptr = SendPtr(acc.as_mut_ptr());
    (0..taps).into_par_iter().for_each(|t| {
        let dst = acc_ptr;
        let (ky, kx) = (t / p.kw, t % p.kw);
        // SAFETY: tap t writes only the elements (o, c, ky, kx) of `acc`, disjoint across taps;
        // the views stay inside `padded` and `wide_grad` (see `conv_padded`).
        unsafe {
            gemm(
                p.o,
                p.c,
                n,
                dst.0.add(t),
                taps as isize,
                (p.c * taps) as isize,
                true,
                wide_grad.as_ptr(),
                1,
                n as isize,
                padded.as_ptr().add(ky * wp + kx),
                (hp * wp) as isize,
                1,
                1.0,
                1.0,
                false,
                false,
                false,
                Parallelism::None,
            );
        }
    });
}

#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: used only to hand disjoint column ranges of one buffer to rayon tasks.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

/// Whether the direct path pays off: enough input channels for the per-tap GEMMs to be
/// efficient (the first layer, with one channel, keeps im2col).
pub fn direct_pays(c: usize, kh: usize, kw: usize) -> bool {
    c >= 16 && kh * kw > 1
}

/// Writes the valid `Ho×Wo` part of a padded-width result into `dst` (`O×Ho×Wo`), through
/// `f(o, value)` (the identity, or a fused bias / activation / batch-norm epilogue).
pub fn crop_into<F: Fn(usize, f32) -> f32 + Sync>(
    padded_out: &[f32],
    p: &Plane,
    dst: &mut [f32],
    f: &F,
) {
    let (_, wp) = p.padded();
    let (ho, wo) = p.out_hw();
    dst.par_chunks_mut(ho * wo)
        .enumerate()
        .for_each(|(o, plane)| {
            let src = &padded_out[o * ho * wp..(o + 1) * ho * wp];
            for y in 0..ho {
                let s = &src[y * wp..y * wp + wo];
                for (d, &v) in plane[y * wo..(y + 1) * wo].iter_mut().zip(s) {
                    *d = f(o, v);
                }
            }
        });
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Plain nested-loop convolution on the padded plane.
    fn naive(padded: &[f32], k: &[f32], p: &Plane) -> Vec<f32> {
        let (hp, wp) = p.padded();
        let (ho, wo) = p.out_hw();
        let mut out = vec![0f32; p.o * ho * wo];
        for o in 0..p.o {
            for y in 0..ho {
                for x in 0..wo {
                    let mut acc = 0f64;
                    for c in 0..p.c {
                        for ky in 0..p.kh {
                            for kx in 0..p.kw {
                                acc += f64::from(padded[c * hp * wp + (y + ky) * wp + x + kx])
                                    * f64::from(k[((o * p.c + c) * p.kh + ky) * p.kw + kx]);
                            }
                        }
                    }
                    out[(o * ho + y) * wo + x] = acc as f32;
                }
            }
        }
        out
    }

    #[test]
    fn matches_the_nested_loops_for_both_paddings() {
        let p = Plane {
            c: 17,
            h: 9,
            w: 23,
            o: 5,
            kh: 3,
            kw: 3,
            ph: 1,
            pw: 1,
        };
        let x: Vec<f32> = (0..p.c * p.h * p.w)
            .map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0)
            .collect();
        let k: Vec<f32> = (0..p.o * p.c * 9)
            .map(|i| ((i * 53) % 89) as f32 / 44.0 - 1.0)
            .collect();
        for mode in [PadMode::Zeros, PadMode::Reflect] {
            let padded = pad_plane(&x, &p, mode);
            let want = naive(&padded, &k, &p);
            let (ho, wo) = p.out_hw();
            let mut got = vec![0f32; p.o * ho * wo];
            crop_into(&conv_padded(&padded, &k, &p), &p, &mut got, &|_, v| v);
            let d = want
                .iter()
                .zip(&got)
                .map(|(a, b)| (a - b).abs())
                .fold(0f32, f32::max);
            assert!(d < 1e-4, "{mode:?}: {d}");
        }
    }

    #[test]
    fn reflection_mirrors_without_the_edge() {
        let p = Plane {
            c: 1,
            h: 3,
            w: 4,
            o: 1,
            kh: 3,
            kw: 3,
            ph: 1,
            pw: 1,
        };
        let x: Vec<f32> = (0..12).map(|i| i as f32).collect();
        let padded = pad_plane(&x, &p, PadMode::Reflect);
        // Row -1 mirrors row 1; column -1 mirrors column 1.
        assert_eq!(&padded[0..6], &[5.0, 4.0, 5.0, 6.0, 7.0, 6.0]);
        assert_eq!(&padded[6..12], &[1.0, 0.0, 1.0, 2.0, 3.0, 2.0]);
    }
}
