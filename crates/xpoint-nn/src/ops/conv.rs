//! 2-D convolution (stride 1, zero padding, no groups) as a custom op on candle's GEMM, with
//! a backward that candle's own conv2d lacks in speed: the input gradient is a convolution of
//! the output gradient with the flipped, transposed kernel, and the weight gradient is one GEMM
//! per image of the output gradient with the im2col matrix.
//!
//! Shapes: input `B×C×H×W`, kernel `O×C×kh×kw`, output `B×O×Ho×Wo` with
//! `Ho = H + 2·ph − kh + 1`. Per image, `out (O × Ho·Wo) = W (O × C·kh·kw) · col (C·kh·kw × Ho·Wo)`.

use candle_core::backend::BackendStorage;
use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::util::f32_slice;
use crate::{Error, Result};
use xpoint_kernels::conv_direct::{self, PadMode, Plane};

#[derive(Clone, Copy, Debug)]
struct Geometry {
    b: usize,
    c: usize,
    h: usize,
    w: usize,
    o: usize,
    kh: usize,
    kw: usize,
    ph: usize,
    pw: usize,
}

impl Geometry {
    fn out_hw(&self) -> (usize, usize) {
        (
            self.h + 2 * self.ph + 1 - self.kh,
            self.w + 2 * self.pw + 1 - self.kw,
        )
    }
    fn ckk(&self) -> usize {
        self.c * self.kh * self.kw
    }
    fn is_pointwise(&self) -> bool {
        self.kh == 1 && self.kw == 1 && self.ph == 0 && self.pw == 0
    }
    fn plane(&self) -> Plane {
        Plane {
            c: self.c,
            h: self.h,
            w: self.w,
            o: self.o,
            kh: self.kh,
            kw: self.kw,
            ph: self.ph,
            pw: self.pw,
        }
    }
    fn direct(&self) -> bool {
        conv_direct::direct_pays(self.c, self.kh, self.kw)
    }
}

/// Output rows per GEMM tile: the unfolded tile stays near the caches (a whole 512×640 image
/// at 64 channels would unfold to 755 MB) while the GEMM stays large enough to run well.
fn tile_rows(g: &Geometry) -> usize {
    let (ho, wo) = g.out_hw();
    let budget = (1usize << 20) / g.ckk().max(1); // ~4 MB of f32 per tile
    (budget / wo.max(1)).clamp(1, ho.max(1))
}

/// Unfolds output rows `r0..r1` of one image (`C×H×W`) into the `(C·kh·kw) × ((r1−r0)·Wo)`
/// matrix of their receptive fields.
fn im2col(x: &[f32], g: &Geometry, r0: usize, r1: usize) -> Vec<f32> {
    let (_, wo) = g.out_hw();
    let n = (r1 - r0) * wo;
    let mut col = vec![0f32; g.ckk() * n];
    col.par_chunks_mut(n.max(1))
        .enumerate()
        .for_each(|(row, dst)| {
            let ci = row / (g.kh * g.kw);
            let ky = (row / g.kw) % g.kh;
            let kx = row % g.kw;
            let plane = &x[ci * g.h * g.w..(ci + 1) * g.h * g.w];
            // Output columns whose input column `ox + kx − pw` lies inside the image.
            let x_lo = g.pw.saturating_sub(kx);
            let x_hi = (g.w + g.pw).saturating_sub(kx).min(wo);
            for oy in r0..r1 {
                let iy = oy + ky;
                if iy < g.ph || iy >= g.h + g.ph || x_lo >= x_hi {
                    continue;
                }
                let src = &plane[(iy - g.ph) * g.w..(iy - g.ph + 1) * g.w];
                let start = x_lo + kx - g.pw;
                let d = (oy - r0) * wo;
                dst[d + x_lo..d + x_hi].copy_from_slice(&src[start..start + x_hi - x_lo]);
            }
        });
    col
}

fn f32_vec(s: CpuStorage) -> candle_core::Result<Vec<f32>> {
    match s {
        CpuStorage::F32(v) => Ok(v),
        _ => Err(candle_core::Error::Msg(
            "conv2d: expected f32 GEMM output".into(),
        )),
    }
}

#[derive(Clone, Copy, Debug)]
struct Conv2dOp(Geometry);

impl CustomOp2 for Conv2dOp {
    fn name(&self) -> &'static str {
        "xpoint-conv2d"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = f32_slice(s1, l1, self.name())?;
        f32_slice(s2, l2, self.name())?;
        let (ho, wo) = g.out_hw();
        let (hw, ckk, chw) = (ho * wo, g.ckk(), g.c * g.h * g.w);
        let w_layout = Layout::contiguous_with_offset((g.o, ckk), l2.start_offset());
        let mut out = vec![0f32; g.b * g.o * hw];
        let w = f32_slice(s2, l2, self.name())?;
        for (b, dst) in out.chunks_exact_mut(g.o * hw).enumerate() {
            if g.direct() {
                let p = g.plane();
                let padded = conv_direct::pad_plane(&x[b * chw..(b + 1) * chw], &p, PadMode::Zeros);
                let y = conv_direct::conv_padded(&padded, w, &p);
                conv_direct::crop_into(&y, &p, dst, &|_, v| v);
                continue;
            }
            if g.is_pointwise() {
                let layout = Layout::contiguous_with_offset((ckk, hw), l1.start_offset() + b * chw);
                let y = s2.matmul(s1, (1, g.o, hw, ckk), &w_layout, &layout)?;
                dst.copy_from_slice(&f32_vec(y)?);
                continue;
            }
            let rows = tile_rows(&g);
            for r0 in (0..ho).step_by(rows) {
                let r1 = (r0 + rows).min(ho);
                let n = (r1 - r0) * wo;
                let col = CpuStorage::F32(im2col(&x[b * chw..(b + 1) * chw], &g, r0, r1));
                let cl = Layout::contiguous((ckk, n));
                let y = f32_vec(s2.matmul(&col, (1, g.o, n, ckk), &w_layout, &cl)?)?;
                for (o, seg) in y.chunks_exact(n).enumerate() {
                    dst[o * hw + r0 * wo..o * hw + r1 * wo].copy_from_slice(seg);
                }
            }
        }
        Ok((CpuStorage::F32(out), Shape::from((g.b, g.o, ho, wo))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        kernel: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let g = self.0;
        let grad = grad.contiguous()?;
        let (ho, wo) = g.out_hw();
        let grad_x = if x.track_op() {
            // Convolving the output gradient with the kernel flipped in space and transposed
            // in channels, padded by k−1−p, is the adjoint of the forward convolution.
            let rev = |n: usize| {
                Tensor::from_vec(
                    (0..n as u32).rev().collect::<Vec<u32>>(),
                    n,
                    kernel.device(),
                )
            };
            let flipped = kernel
                .index_select(&rev(g.kh)?, 2)?
                .index_select(&rev(g.kw)?, 3)?
                .transpose(0, 1)?
                .contiguous()?;
            let back = Geometry {
                b: g.b,
                c: g.o,
                h: ho,
                w: wo,
                o: g.c,
                kh: g.kh,
                kw: g.kw,
                ph: g.kh - 1 - g.ph,
                pw: g.kw - 1 - g.pw,
            };
            Some(grad.apply_op2_no_bwd(&flipped, &Conv2dOp(back))?)
        } else {
            None
        };
        let grad_w = x.contiguous()?.apply_op2_no_bwd(&grad, &WeightGrad(g))?;
        Ok((grad_x, Some(grad_w)))
    }
}

/// The kernel gradient `Σ_b grad_b (O × Ho·Wo) · col_bᵀ (Ho·Wo × C·kh·kw)`.
struct WeightGrad(Geometry);

impl CustomOp2 for WeightGrad {
    fn name(&self) -> &'static str {
        "xpoint-conv2d-weight-grad"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = self.0;
        let x = f32_slice(s1, l1, self.name())?;
        f32_slice(s2, l2, self.name())?;
        let (ho, wo) = g.out_hw();
        let (hw, ckk, chw) = (ho * wo, g.ckk(), g.c * g.h * g.w);
        let mut acc = vec![0f32; g.o * ckk];
        if g.direct() {
            let gr = f32_slice(s2, l2, self.name())?;
            let p = g.plane();
            for b in 0..g.b {
                let padded = conv_direct::pad_plane(&x[b * chw..(b + 1) * chw], &p, PadMode::Zeros);
                let wide = conv_direct::widen(&gr[b * g.o * hw..(b + 1) * g.o * hw], &p);
                conv_direct::add_weight_grad(&padded, &wide, &p, &mut acc);
            }
            return Ok((CpuStorage::F32(acc), Shape::from((g.o, g.c, g.kh, g.kw))));
        }
        let mut add = |y: CpuStorage| -> candle_core::Result<()> {
            for (a, v) in acc.iter_mut().zip(f32_vec(y)?) {
                *a += v;
            }
            Ok(())
        };
        for b in 0..g.b {
            let g_off = l2.start_offset() + b * g.o * hw;
            if g.is_pointwise() {
                let gl = Layout::contiguous_with_offset((g.o, hw), g_off);
                let t = Layout::new(
                    Shape::from((hw, ckk)),
                    vec![1, hw],
                    l1.start_offset() + b * chw,
                );
                add(s2.matmul(s1, (1, g.o, ckk, hw), &gl, &t)?)?;
                continue;
            }
            let rows = tile_rows(&g);
            for r0 in (0..ho).step_by(rows) {
                let r1 = (r0 + rows).min(ho);
                let n = (r1 - r0) * wo;
                let col = CpuStorage::F32(im2col(&x[b * chw..(b + 1) * chw], &g, r0, r1));
                // The output-gradient tile: O rows of n values, hw apart.
                let gl = Layout::new(Shape::from((g.o, n)), vec![hw, 1], g_off + r0 * wo);
                let t = Layout::new(Shape::from((n, ckk)), vec![1, n], 0);
                add(s2.matmul(&col, (1, g.o, ckk, n), &gl, &t)?)?;
            }
        }
        Ok((CpuStorage::F32(acc), Shape::from((g.o, g.c, g.kh, g.kw))))
    }
}

/// Convolves `x` (`B×C×H×W`) with `kernel` (`O×C×kh×kw`), zero padding `padding` on every side,
/// stride `stride`, no bias. Stride 1 on f32 CPU tensors runs the custom op above; anything
/// else goes to candle's own `conv2d`.
pub fn conv2d(x: &Tensor, kernel: &Tensor, padding: usize, stride: usize) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("conv2d: input must be B×C×H×W, got {:?}", x.dims()),
    })?;
    let (o, ck, kh, kw) = kernel.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("conv2d: kernel must be O×C×kh×kw, got {:?}", kernel.dims()),
    })?;
    if c != ck {
        return Err(Error::SizeMismatch {
            what: format!("conv2d: input has {c} channels, kernel expects {ck}"),
        });
    }
    if h + 2 * padding < kh || w + 2 * padding < kw || kh == 0 || kw == 0 {
        return Err(Error::SizeMismatch {
            what: format!(
                "conv2d: input {h}x{w} (+{padding} padding) smaller than kernel {kh}x{kw}"
            ),
        });
    }
    let fast = stride == 1
        && x.dtype() == candle_core::DType::F32
        && kernel.dtype() == candle_core::DType::F32
        && x.device().is_cpu()
        && padding < kh.min(kw);
    if !fast {
        return Ok(x.conv2d(kernel, padding, stride, 1, 1)?);
    }
    let g = Geometry {
        b,
        c,
        h,
        w,
        o,
        kh,
        kw,
        ph: padding,
        pw: padding,
    };
    Ok(x.contiguous()?
        .apply_op2(&kernel.contiguous()?, Conv2dOp(g))?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
        (a - b)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap()
    }

    #[test]
    fn forward_matches_candle() {
        for (c, o, k, p) in [
            (3, 4, 3, 1),
            (3, 5, 3, 0),
            (4, 6, 1, 0),
            (2, 3, 3, 2),
            (2, 2, 5, 2),
        ] {
            let x = crate::ops::seeded_normal(1, 0f32, 1., (2, c, 7, 9)).unwrap();
            let w = crate::ops::seeded_normal(2, 0f32, 1., (o, c, k, k)).unwrap();
            let ours = conv2d(&x, &w, p, 1).unwrap();
            let theirs = x.conv2d(&w, p, 1, 1, 1).unwrap();
            assert_eq!(ours.dims(), theirs.dims());
            assert!(max_diff(&ours, &theirs) < 1e-4, "c{c} o{o} k{k} p{p}");
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        for (k, p) in [(3, 1), (3, 0), (1, 0)] {
            let x = crate::ops::seeded_normal(3, 0f32, 1., (2, 3, 5, 6)).unwrap();
            let w = crate::ops::seeded_normal(4, 0f32, 1., (4, 3, k, k)).unwrap();
            let wc = w.clone();
            check_gradient(|t| conv2d(t, &wc, p, 1), &x, 1e-2, 2e-3).unwrap();
            let xc = x.clone();
            check_gradient(|t| conv2d(&xc, t, p, 1), &w, 1e-2, 2e-3).unwrap();
        }
    }

    #[test]
    fn gradients_match_candle_at_network_sizes() {
        for (b, c, o, h, w, k, p) in [
            (2, 128, 256, 10, 12, 3, 0),
            (2, 64, 128, 16, 20, 3, 1),
            (2, 1, 64, 18, 22, 3, 0),
            (1, 64, 8, 40, 64, 3, 1),
        ] {
            let x = crate::ops::random::normal_var(5, 0f32, 1., (b, c, h, w));
            let k_ = crate::ops::random::normal_var(6, 0f32, 0.1, (o, c, k, k));
            let ho = h + 2 * p + 1 - k;
            let wo = w + 2 * p + 1 - k;
            let r = crate::ops::seeded_normal(7, 0f32, 1., (b, o, ho, wo)).unwrap();
            let ours = (conv2d(x.as_tensor(), k_.as_tensor(), p, 1).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let theirs = (x.as_tensor().conv2d(k_.as_tensor(), p, 1, 1, 1).unwrap() * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for v in [x.as_tensor(), k_.as_tensor()] {
                let a = ours.get(v).unwrap();
                let t = theirs.get(v).unwrap();
                let scale: f32 = t.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
                let d = max_diff(a, t);
                assert!(
                    d <= 1e-4 * scale.max(1.0),
                    "b{b} c{c} o{o} k{k} p{p}: |Δ| {d} (scale {scale})"
                );
            }
        }
    }

    #[test]
    fn rejects_mismatched_channels() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((1, 2, 4, 4), candle_core::DType::F32, &dev).unwrap();
        let w = Tensor::zeros((1, 3, 3, 3), candle_core::DType::F32, &dev).unwrap();
        assert!(conv2d(&x, &w, 1, 1).is_err());
    }
}
