//! The training path of a `pad → conv 3×3 (+ bias)` unit as one custom op: the padding
//! (reflection or zeros) is written only into the per-image buffer that the shifted-view GEMMs
//! read, and the bias is added while the result is cut out of the padded width. Composed, the
//! same unit stores a padded copy and a biased copy of full-size tensors, and its backward
//! adds a reduction for the bias and a fold pass for the padding.
//!
//! Backward: the input gradient is the full convolution of the output gradient with the
//! flipped, transposed kernel (the gradient with respect to the padded input), folded back
//! onto the image (reflection) or cropped (zeros); the kernel gradient is `Σ_b` of the
//! shifted-view GEMMs against the padded input; the bias gradient is the per-channel sum.
//!
//! Shapes: `B×C×H×W` input, `O×C×kh×kw` kernel, `O` bias, `B×O×Ho×Wo` output with
//! `Ho = H + 2·pad − kh + 1`.

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::layers::Conv2d;
use super::pad::reflection_pad2d;
use super::util::{f32_slice, with_f32};
use crate::Result;
use xpoint_kernels::conv_direct::{
    add_weight_grad, conv_padded, crop_into, pad_plane, reflect, widen, PadMode, Plane,
};

#[derive(Clone, Copy, Debug)]
struct ConvTrain {
    b: usize,
    /// Per-image geometry, `ph = pw =` the padding.
    p: Plane,
    mode: PadMode,
}

impl ConvTrain {
    fn chw(&self) -> usize {
        self.p.c * self.p.h * self.p.w
    }

    fn ohw(&self) -> usize {
        let (ho, wo) = self.p.out_hw();
        self.p.o * ho * wo
    }

    /// The geometry of the input-gradient convolution (input `O×Ho×Wo`, output `C×…`): full
    /// (padded-input-sized) for reflection, directly the image for zeros.
    fn back_plane(&self) -> Plane {
        let p = self.p;
        let (ho, wo) = p.out_hw();
        let (ph, pw) = match self.mode {
            PadMode::Reflect => (p.kh - 1, p.kw - 1),
            PadMode::Zeros => (p.kh - 1 - p.ph, p.kw - 1 - p.pw),
        };
        Plane {
            c: p.o,
            h: ho,
            w: wo,
            o: p.c,
            kh: p.kh,
            kw: p.kw,
            ph,
            pw,
        }
    }

    /// The kernel flipped in space and transposed in channels (`C×O×kh×kw`).
    fn flipped(&self, w: &[f32]) -> Vec<f32> {
        let p = self.p;
        let taps = p.kh * p.kw;
        let mut f = vec![0f32; w.len()];
        for oc in 0..p.o {
            for ci in 0..p.c {
                for t in 0..taps {
                    f[(ci * p.o + oc) * taps + taps - 1 - t] = w[(oc * p.c + ci) * taps + t];
                }
            }
        }
        f
    }

    /// Input gradient of one image from its output gradient `g` (`O×Ho×Wo`) into `dst`.
    fn input_grad(&self, g: &[f32], flipped: &[f32], dst: &mut [f32]) {
        let q = self.back_plane();
        let padded = pad_plane(g, &q, PadMode::Zeros);
        let full = conv_padded(&padded, flipped, &q);
        match self.mode {
            PadMode::Zeros => crop_into(&full, &q, dst, &|_, v| v),
            PadMode::Reflect => self.fold(&full, &q, dst),
        }
    }

    /// Adds the padded-input gradient (padded-width layout of `q`) onto the image pixels that
    /// each padded position copied.
    fn fold(&self, full: &[f32], q: &Plane, dst: &mut [f32]) {
        let p = self.p;
        let (hp, wp) = p.padded();
        let (_, wq) = q.padded();
        let (hq, _) = q.out_hw();
        let cols: Vec<usize> = (0..wp)
            .map(|x| reflect(x as isize - p.pw as isize, p.w))
            .collect();
        dst.par_chunks_mut(p.h * p.w)
            .enumerate()
            .for_each(|(ci, plane)| {
                let src = &full[ci * hq * wq..(ci + 1) * hq * wq];
                for y in 0..hp {
                    let row = &mut plane[reflect(y as isize - p.ph as isize, p.h) * p.w..][..p.w];
                    let s = &src[y * wq..y * wq + wp];
                    // Interior columns map one to one; the borders mirror.
                    for (d, &v) in row.iter_mut().zip(&s[p.pw..p.pw + p.w]) {
                        *d += v;
                    }
                    for x in (0..p.pw).chain(p.pw + p.w..wp) {
                        row[cols[x]] += s[x];
                    }
                }
            });
    }
}

impl CustomOp3 for ConvTrain {
    fn name(&self) -> &'static str {
        "conv2d-train"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s1, l1, self.name())?;
        let w = f32_slice(s2, l2, self.name())?;
        let bias = f32_slice(s3, l3, self.name())?;
        let (chw, ohw) = (self.chw(), self.ohw());
        let mut out = vec![0f32; self.b * ohw];
        for (bi, dst) in out.chunks_exact_mut(ohw).enumerate() {
            let padded = pad_plane(&x[bi * chw..(bi + 1) * chw], &self.p, self.mode);
            let y = conv_padded(&padded, w, &self.p);
            crop_into(&y, &self.p, dst, &|oc, v| v + bias[oc]);
        }
        let (ho, wo) = self.p.out_hw();
        Ok((
            CpuStorage::F32(out),
            Shape::from((self.b, self.p.o, ho, wo)),
        ))
    }

    fn bwd(
        &self,
        x: &Tensor,
        kernel: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let p = self.p;
        let (chw, ohw) = (self.chw(), self.ohw());
        let hw = ohw / p.o.max(1);
        let want_dx = x.track_op();
        let (dx, dw, db) = with_f32(x, self.name(), |xs| {
            with_f32(&grad, self.name(), |g| {
                with_f32(kernel, self.name(), |w| {
                    let db: Vec<f32> = (0..p.o)
                        .into_par_iter()
                        .map(|oc| {
                            let mut acc = 0f64;
                            for bi in 0..self.b {
                                let s = &g[bi * ohw + oc * hw..][..hw];
                                acc += s.iter().map(|&v| f64::from(v)).sum::<f64>();
                            }
                            acc as f32
                        })
                        .collect();
                    let mut dw = vec![0f32; w.len()];
                    for bi in 0..self.b {
                        let padded = pad_plane(&xs[bi * chw..(bi + 1) * chw], &p, self.mode);
                        let wide = widen(&g[bi * ohw..(bi + 1) * ohw], &p);
                        add_weight_grad(&padded, &wide, &p, &mut dw);
                    }
                    let dx = want_dx.then(|| {
                        let flipped = self.flipped(w);
                        let mut dx = vec![0f32; xs.len()];
                        for (bi, dst) in dx.chunks_exact_mut(chw).enumerate() {
                            self.input_grad(&g[bi * ohw..(bi + 1) * ohw], &flipped, dst);
                        }
                        dx
                    });
                    (dx, dw, db)
                })
            })
        })???;
        let dev = x.device();
        let dx = match dx {
            Some(v) => Some(Tensor::from_vec(v, x.shape(), dev)?),
            None => None,
        };
        Ok((
            dx,
            Some(Tensor::from_vec(dw, kernel.shape(), dev)?),
            Some(Tensor::from_vec(db, p.o, dev)?),
        ))
    }
}

/// `conv.forward(reflection_pad2d(x, [reflect_pad; 4]))` (with `reflect_pad` 0, the
/// convolution's own zero padding) as one op with gradients. f32 CPU tensors, stride 1 and
/// one kind of padding take the fused kernel; anything else the composed layers.
pub(crate) fn conv2d_train(x: &Tensor, conv: &Conv2d, reflect_pad: usize) -> Result<Tensor> {
    let composed = || -> Result<Tensor> {
        let x = if reflect_pad > 0 {
            reflection_pad2d(x, [reflect_pad; 4])?
        } else {
            x.clone()
        };
        conv.forward(&x)
    };
    let Ok((b, c, h, w)) = x.dims4() else {
        return composed();
    };
    let (o, ck, kh, kw) = conv.weight().dims4()?;
    let pad = reflect_pad.max(conv.padding());
    let fits = ck == c
        && conv.stride() == 1
        && (reflect_pad == 0 || conv.padding() == 0)
        && pad < kh.min(kw)
        && (reflect_pad == 0 || (reflect_pad < h && reflect_pad < w))
        && h + 2 * pad >= kh
        && w + 2 * pad >= kw;
    let f32_cpu = |t: &Tensor| t.dtype() == DType::F32 && t.device().is_cpu();
    if !fits || !f32_cpu(x) || !f32_cpu(conv.weight()) || !conv.bias().is_none_or(f32_cpu) {
        return composed();
    }
    let bias = match conv.bias() {
        Some(t) => t.contiguous()?,
        None => Tensor::zeros(o, DType::F32, x.device())?,
    };
    let op = ConvTrain {
        b,
        p: Plane {
            c,
            h,
            w,
            o,
            kh,
            kw,
            ph: pad,
            pw: pad,
        },
        mode: if reflect_pad > 0 {
            PadMode::Reflect
        } else {
            PadMode::Zeros
        },
    };
    Ok(x.contiguous()?
        .apply_op3(&conv.weight().contiguous()?, &bias, op)?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ops::gradcheck::check_gradient;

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

    /// Fused and composed forward and gradients (input, kernel, bias) agree.
    #[test]
    fn matches_the_composed_layers() {
        // (c, o, k, conv zero padding, reflection padding)
        for (c, o, k, zp, rp) in [
            (1, 8, 3, 0, 1),
            (17, 6, 3, 0, 1),
            (17, 6, 3, 1, 0),
            (5, 4, 1, 0, 0),
            (3, 4, 3, 0, 0),
        ] {
            let x = crate::ops::random::normal_var(1, 0f32, 1., (2, c, 7, 9));
            let w = crate::ops::random::normal_var(2, 0f32, 0.3, (o, c, k, k));
            let b = crate::ops::random::normal_var(3, 0f32, 0.3, o);
            let conv =
                Conv2d::new(w.as_tensor().clone(), Some(b.as_tensor().clone()), zp, 1).unwrap();
            let fused = conv.forward_padded(x.as_tensor(), rp).unwrap();
            let padded = if rp > 0 {
                reflection_pad2d(x.as_tensor(), [rp; 4]).unwrap()
            } else {
                x.as_tensor().clone()
            };
            let composed = conv.forward(&padded).unwrap();
            let case = format!("c{c} o{o} k{k} zp{zp} rp{rp}");
            assert_eq!(fused.dims(), composed.dims(), "{case}");
            assert!(max_diff(&fused, &composed) < 1e-4, "{case}");
            let r = crate::ops::seeded_normal(4, 0f32, 1., fused.shape()).unwrap();
            let gf = (&fused * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            let gc = (&composed * &r)
                .unwrap()
                .sum_all()
                .unwrap()
                .backward()
                .unwrap();
            for v in [x.as_tensor(), w.as_tensor(), b.as_tensor()] {
                let (a, t) = (gf.get(v).unwrap(), gc.get(v).unwrap());
                let scale: f32 = t.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
                let d = max_diff(a, t);
                assert!(d <= 1e-4 * scale.max(1.0), "{case}: |Δ| {d}");
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let x = crate::ops::seeded_normal(5, 0f32, 1., (2, 3, 5, 6)).unwrap();
        let w = crate::ops::seeded_normal(6, 0f32, 0.5, (4, 3, 3, 3)).unwrap();
        let b = crate::ops::seeded_normal(7, 0f32, 0.5, 4).unwrap();
        for (zp, rp) in [(0, 1), (1, 0)] {
            let (wc, bc) = (w.clone(), b.clone());
            check_gradient(
                |t| Conv2d::new(wc.clone(), Some(bc.clone()), zp, 1)?.forward_padded(t, rp),
                &x,
                1e-2,
                2e-3,
            )
            .unwrap();
            let (xc, bc) = (x.clone(), b.clone());
            check_gradient(
                |t| Conv2d::new(t.clone(), Some(bc.clone()), zp, 1)?.forward_padded(&xc, rp),
                &w,
                1e-2,
                2e-3,
            )
            .unwrap();
            let (xc, wc) = (x.clone(), w.clone());
            check_gradient(
                |t| Conv2d::new(wc.clone(), Some(t.clone()), zp, 1)?.forward_padded(&xc, rp),
                &b,
                1e-2,
                2e-3,
            )
            .unwrap();
        }
    }
}
