//! The fused training-mode batch norm kernel, optionally preceded by a ReLU (the networks'
//! `conv → ReLU → BN` units): statistics accumulated in f64 (a plain f32 sum over the
//! ~10⁵–10⁶ elements of a channel drifts by ~1e-5, which PyTorch's pairwise sums do not) and
//! an analytic backward. With the ReLU folded in, the rectified tensor is never stored and
//! its backward (a mask and a product over the full tensor) is one factor in the same pass.
//!
//! Shapes: `x` is `B×C×…` (statistics per channel, dimension 1); `weight`, `bias` are `C`.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::util::{f32_slice, with_f32};
use crate::Result;

/// Per-channel statistics of one call, shared between the forward, the backward and the
/// caller (for the running statistics).
#[derive(Debug, Default)]
struct BnStats {
    mean: Vec<f64>,
    var: Vec<f64>,
    invstd: Vec<f64>,
}

struct BnTrain {
    eps: f64,
    /// Batch, channels and elements per (batch, channel) plane.
    dims: (usize, usize, usize),
    /// Normalise `max(x, 0)` instead of `x`.
    pre_relu: bool,
    stats: Arc<Mutex<BnStats>>,
}

fn lock_err() -> candle_core::Error {
    candle_core::Error::Msg("batch norm statistics lock poisoned".into())
}

/// The value that is normalised: `max(x, 0)` with the ReLU folded in (`R`), else `x`.
#[inline(always)]
fn val<const R: bool>(v: f32) -> f64 {
    f64::from(if R { v.max(0.0) } else { v })
}

/// `Σ f(a_i, b_i)` in four f64 lanes (independent chains, so that the adds pipeline).
#[inline(always)]
fn lane_sum(a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f64) -> f64 {
    let mut acc = [0f64; 4];
    let (ca, cb) = (a.chunks_exact(4), b.chunks_exact(4));
    let tail: f64 = ca
        .remainder()
        .iter()
        .zip(cb.remainder())
        .map(|(&x, &y)| f(x, y))
        .sum();
    for (x, y) in ca.zip(cb) {
        for l in 0..4 {
            acc[l] += f(x[l], y[l]);
        }
    }
    acc.iter().sum::<f64>() + tail
}

impl BnTrain {
    /// Sum over the batch and spatial positions of channel `c` of `f(a_i, b_i)`.
    fn channel_sum(&self, c: usize, a: &[f32], b: &[f32], f: impl Fn(f32, f32) -> f64) -> f64 {
        let (batch, ch, s) = self.dims;
        (0..batch)
            .map(|bi| {
                let r = (bi * ch + c) * s..(bi * ch + c + 1) * s;
                lane_sum(&a[r.clone()], &b[r], &f)
            })
            .sum()
    }

    /// Per-channel mean and biased variance (two passes, f64).
    fn moments<const R: bool>(&self, x: &[f32]) -> Vec<(f64, f64)> {
        let (b, ch, s) = self.dims;
        let n = (b * s) as f64;
        (0..ch)
            .into_par_iter()
            .map(|c| {
                let mean = self.channel_sum(c, x, x, |v, _| val::<R>(v)) / n;
                let var = self.channel_sum(c, x, x, |v, _| {
                    let d = val::<R>(v) - mean;
                    d * d
                }) / n;
                (mean, var)
            })
            .collect()
    }

    /// The input gradient and per-channel `(Σ g, Σ g·x̂)`.
    fn backward<const R: bool>(
        &self,
        xs: &[f32],
        g: &[f32],
        w: &[f64],
        st: &BnStats,
    ) -> (Vec<f32>, Vec<(f64, f64)>) {
        let (b, ch, s) = self.dims;
        let n = (b * s) as f64;
        let sums: Vec<(f64, f64)> = (0..ch)
            .into_par_iter()
            .map(|c| {
                let m = st.mean[c];
                let sg = self.channel_sum(c, g, g, |v, _| f64::from(v));
                let sgc = self.channel_sum(c, g, xs, |gv, xv| f64::from(gv) * (val::<R>(xv) - m));
                (sg, sgc * st.invstd[c])
            })
            .collect();
        let mut dx = vec![0f32; xs.len()];
        dx.par_chunks_mut(s.max(1))
            .zip(xs.par_chunks(s.max(1)).zip(g.par_chunks(s.max(1))))
            .enumerate()
            .for_each(|(p, (dp, (xp, gp)))| {
                let c = p % ch;
                let (sg, sgx) = sums[c];
                let (m, is, k) = (st.mean[c], st.invstd[c], w[c] * st.invstd[c]);
                for ((o, &xv), &gv) in dp.iter_mut().zip(xp).zip(gp) {
                    let xhat = (val::<R>(xv) - m) * is;
                    let d = (k * (f64::from(gv) - sg / n - xhat * sgx / n)) as f32;
                    // The ReLU passes no gradient where its input is not positive.
                    *o = if R && xv <= 0.0 { 0.0 } else { d };
                }
            });
        (dx, sums)
    }
}

impl CustomOp3 for BnTrain {
    fn name(&self) -> &'static str {
        "batch-norm-train"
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
        let (_, ch, s) = self.dims;
        let moments = if self.pre_relu {
            self.moments::<true>(x)
        } else {
            self.moments::<false>(x)
        };
        let mut st = self.stats.lock().map_err(|_| lock_err())?;
        st.mean = moments.iter().map(|m| m.0).collect();
        st.var = moments.iter().map(|m| m.1).collect();
        st.invstd = st.var.iter().map(|v| 1.0 / (v + self.eps).sqrt()).collect();
        let scale: Vec<f32> = (0..ch)
            .map(|c| (w[c] as f64 * st.invstd[c]) as f32)
            .collect();
        let shift: Vec<f32> = (0..ch)
            .map(|c| (bias[c] as f64 - w[c] as f64 * st.invstd[c] * st.mean[c]) as f32)
            .collect();
        let relu = self.pre_relu;
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(s.max(1))
            .zip(x.par_chunks(s.max(1)))
            .enumerate()
            .for_each(|(p, (yp, xp))| {
                let c = p % ch;
                let (a, t) = (scale[c], shift[c]);
                if relu {
                    for (o, &v) in yp.iter_mut().zip(xp) {
                        *o = v.max(0.0) * a + t;
                    }
                } else {
                    for (o, &v) in yp.iter_mut().zip(xp) {
                        *o = v * a + t;
                    }
                }
            });
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        weight: &Tensor,
        _bias: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let ch = self.dims.1;
        let st = self.stats.lock().map_err(|_| lock_err())?;
        let grad = grad.contiguous()?;
        let w = weight.to_dtype(DType::F64)?.to_vec1::<f64>()?;
        let (dx, dw, db) = with_f32(x, self.name(), |xs| {
            with_f32(&grad, self.name(), |g| {
                let (dx, sums) = if self.pre_relu {
                    self.backward::<true>(xs, g, &w, &st)
                } else {
                    self.backward::<false>(xs, g, &w, &st)
                };
                let dw: Vec<f32> = sums.iter().map(|v| v.1 as f32).collect();
                let db: Vec<f32> = sums.iter().map(|v| v.0 as f32).collect();
                (dx, dw, db)
            })
        })??;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), dev)?),
            Some(Tensor::from_vec(dw, ch, dev)?),
            Some(Tensor::from_vec(db, ch, dev)?),
        ))
    }
}

/// Runs the fused kernel on f32 CPU tensors (the caller checks dtypes, devices and shapes):
/// the output, the batch mean and the biased batch variance (both `C`, detached).
pub(crate) fn fused_batch_norm_train(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    pre_relu: bool,
) -> Result<(Tensor, Tensor, Tensor)> {
    let (b, c) = (x.dims()[0], x.dims()[1]);
    let s = x.dims()[2..].iter().product();
    let stats = Arc::new(Mutex::new(BnStats::default()));
    let op = BnTrain {
        eps,
        dims: (b, c, s),
        pre_relu,
        stats: stats.clone(),
    };
    let y = x
        .contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?;
    let st = stats
        .lock()
        .map_err(|_| crate::Error::msg("batch norm statistics lock poisoned"))?;
    let vec = |v: &[f64]| Tensor::from_vec(v.iter().map(|&v| v as f32).collect(), c, x.device());
    Ok((y, vec(&st.mean)?, vec(&st.var)?))
}
