//! Depthwise `k×k` convolution (stride 1, zero padding `k/2`, no bias), the local mixing of
//! VMamba's SS2D (VMamba, arXiv 2401.10166), as a custom op with its own backward.
//!
//! Shapes: input `B×C×H×W`, kernel `C×1×k×k` (odd `k`), output `B×C×H×W`.
//!
//! Why a custom op: candle 0.11 runs a grouped convolution as one convolution per group (a
//! `chunk` / `cat` over `C` groups), which is slow for `C` in the hundreds, and its backward
//! goes through the same per-group path. Here every `(b, c)` plane is an independent 2-D
//! correlation, run in parallel over the planes.

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor};
use rayon::prelude::*;
use xpoint_core::{Error, Result};

/// Sizes of one depthwise convolution.
#[derive(Clone, Copy, Debug)]
struct Dims {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    k: usize,
}

impl Dims {
    fn plane(&self) -> usize {
        self.h * self.w
    }
}

/// Start of the source row span, of the destination row span, and their length, for output
/// row `i`, tap offset `(oy, ox)` and valid columns `j0..j1` (all in range by construction).
fn span(i: isize, oy: isize, ox: isize, j0: isize, j1: isize, w: isize) -> (usize, usize, usize) {
    (
        ((i + oy) * w + ox + j0) as usize,
        (i * w + j0) as usize,
        (j1 - j0) as usize,
    )
}

/// `out[i, j] += Σ w[di, dj] · x[i + di − p, j + dj − p]` over one plane (zero outside).
fn correlate(x: &[f32], w: &[f32], out: &mut [f32], d: Dims, flip: bool) {
    let (h, w_, k) = (d.h as isize, d.w as isize, d.k);
    let p = (k / 2) as isize;
    for di in 0..k {
        for dj in 0..k {
            // The transposed (input-gradient) correlation uses the kernel rotated by 180°.
            let wv = if flip {
                w[(k - 1 - di) * k + (k - 1 - dj)]
            } else {
                w[di * k + dj]
            };
            let (oy, ox) = (di as isize - p, dj as isize - p);
            let j0 = (-ox).max(0);
            let j1 = (w_ - ox).min(w_);
            if j0 >= j1 {
                continue;
            }
            for i in (-oy).max(0)..(h - oy).min(h) {
                let (src, dst, n) = span(i, oy, ox, j0, j1, w_);
                let (s, o) = (&x[src..src + n], &mut out[dst..dst + n]);
                for (ov, sv) in o.iter_mut().zip(s) {
                    *ov += wv * sv;
                }
            }
        }
    }
}

/// `Σ_ij g[i, j] · x[i + di − p, j + dj − p]` for every kernel tap of one plane.
fn kernel_grad(x: &[f32], g: &[f32], d: Dims) -> Vec<f32> {
    let (h, w_, k) = (d.h as isize, d.w as isize, d.k);
    let p = (k / 2) as isize;
    let mut out = vec![0f32; k * k];
    for di in 0..k {
        for dj in 0..k {
            let (oy, ox) = (di as isize - p, dj as isize - p);
            let j0 = (-ox).max(0);
            let j1 = (w_ - ox).min(w_);
            let mut acc = 0f64;
            if j0 < j1 {
                for i in (-oy).max(0)..(h - oy).min(h) {
                    let (src, dst, n) = span(i, oy, ox, j0, j1, w_);
                    let (s, gg) = (&x[src..src + n], &g[dst..dst + n]);
                    acc += s.iter().zip(gg).map(|(a, b)| a * b).sum::<f32>() as f64;
                }
            }
            out[di * k + dj] = acc as f32;
        }
    }
    out
}

fn contiguous_f32<'a>(s: &'a CpuStorage, l: &Layout) -> candle_core::Result<&'a [f32]> {
    let CpuStorage::F32(v) = s else {
        return Err(candle_core::Error::Msg("dwconv: expects f32".into()));
    };
    match l.contiguous_offsets() {
        Some((a, b)) => Ok(&v[a..b]),
        None => Err(candle_core::Error::Msg("dwconv: expects contiguous".into())),
    }
}

/// Runs `correlate` over every `(b, c)` plane of `x` with channel `c`'s kernel.
fn planes(x: &[f32], w: &[f32], d: Dims, flip: bool) -> Vec<f32> {
    let mut out = vec![0f32; d.b * d.c * d.plane()];
    let kk = d.k * d.k;
    out.par_chunks_mut(d.plane())
        .zip(x.par_chunks(d.plane()))
        .enumerate()
        .for_each(|(i, (o, xp))| {
            let c = i % d.c;
            correlate(xp, &w[c * kk..(c + 1) * kk], o, d, flip);
        });
    out
}

struct DwConvOp(Dims);

impl CustomOp2 for DwConvOp {
    fn name(&self) -> &'static str {
        "vmamba-dwconv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let d = self.0;
        let x = contiguous_f32(s1, l1)?;
        let w = contiguous_f32(s2, l2)?;
        Ok((
            CpuStorage::F32(planes(x, w, d, false)),
            Shape::from((d.b, d.c, d.h, d.w)),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let d = self.0;
        let xv = x.flatten_all()?.to_vec1::<f32>()?;
        let wv = w.flatten_all()?.to_vec1::<f32>()?;
        let gv = grad.to_dtype(DType::F32)?.flatten_all()?.to_vec1::<f32>()?;
        let gx = planes(&gv, &wv, d, true);
        let kk = d.k * d.k;
        let per_plane: Vec<Vec<f32>> = xv
            .par_chunks(d.plane())
            .zip(gv.par_chunks(d.plane()))
            .map(|(xp, gp)| kernel_grad(xp, gp, d))
            .collect();
        let mut gw = vec![0f32; d.c * kk];
        for (i, g) in per_plane.iter().enumerate() {
            let c = i % d.c;
            for (a, b) in gw[c * kk..(c + 1) * kk].iter_mut().zip(g) {
                *a += b;
            }
        }
        let gx = Tensor::from_vec(gx, (d.b, d.c, d.h, d.w), x.device())?;
        let gw = Tensor::from_vec(gw, w.shape(), w.device())?;
        Ok((Some(gx), Some(gw)))
    }
}

/// Depthwise convolution of `x` (`B×C×H×W`) with `kernel` (`C×1×k×k`, odd `k`), zero padding
/// `k/2`, stride 1, no bias; differentiable in both. f32 CPU tensors run the custom op, others
/// candle's grouped convolution.
pub fn depthwise_conv2d(x: &Tensor, kernel: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("depthwise conv: input must be B×C×H×W, got {:?}", x.dims()),
    })?;
    let (kc, one, k, k2) = kernel.dims4().map_err(|_| Error::SizeMismatch {
        what: format!(
            "depthwise conv: kernel must be C×1×k×k, got {:?}",
            kernel.dims()
        ),
    })?;
    if kc != c || one != 1 || k != k2 || k % 2 == 0 {
        return Err(Error::SizeMismatch {
            what: format!(
                "depthwise conv: kernel {:?} for {c} channels (need C×1×k×k, k odd)",
                kernel.dims()
            ),
        });
    }
    let fast = [x, kernel]
        .iter()
        .all(|t| t.dtype() == DType::F32 && t.device().is_cpu());
    if !fast {
        return Ok(x.conv2d(kernel, k / 2, 1, 1, c)?);
    }
    let op = DwConvOp(Dims { b, c, h, w, k });
    Ok(x.contiguous()?.apply_op2(&kernel.contiguous()?, op)?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::Device;
    use xpoint_nn::gradcheck::check_gradient;

    fn rand(shape: &[usize], seed: u64) -> Tensor {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n as u64)
            .map(|i| (((i * 2654435761 + seed * 97) % 1000) as f32 / 500.0) - 1.0)
            .collect();
        Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn forward_matches_candle_grouped_conv() {
        for (shape, k) in [([2, 3, 5, 7], 3), ([1, 4, 6, 4], 5), ([1, 2, 1, 1], 3)] {
            let x = rand(&shape, 1);
            let w = rand(&[shape[1], 1, k, k], 2);
            let got = depthwise_conv2d(&x, &w).unwrap();
            let want = x.conv2d(&w, k / 2, 1, 1, shape[1]).unwrap();
            let d: f32 = (got - want)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(d < 1e-5, "{shape:?} k{k}: {d}");
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let x = rand(&[2, 3, 5, 6], 3);
        let w = rand(&[3, 1, 3, 3], 4);
        check_gradient(|t| depthwise_conv2d(t, &w), &x, 1e-2, 5e-3).unwrap();
        check_gradient(|t| depthwise_conv2d(&x, t), &w, 1e-2, 5e-3).unwrap();
    }

    #[test]
    fn bad_kernels_are_errors() {
        let x = rand(&[1, 3, 4, 4], 1);
        assert!(depthwise_conv2d(&x, &rand(&[2, 1, 3, 3], 1)).is_err());
        assert!(depthwise_conv2d(&x, &rand(&[3, 1, 2, 2], 1)).is_err());
    }
}
