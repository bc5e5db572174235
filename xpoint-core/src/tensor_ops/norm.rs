//! Batch normalisation (training and evaluation forms) and L2 normalisation, composed of
//! differentiable candle ops (candle's fused norms detach, see the module docs).
//!
//! Shapes: `x` is `B×C×…` (the statistics are per channel, dimension 1); `weight`, `bias`,
//! `mean` and `var` are `C`.

use std::sync::{Arc, Mutex};

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Storage, Tensor};
use rayon::prelude::*;

use super::util::f32_slice;
use crate::{Error, Result};

/// Shape `1×C×1×…` for broadcasting per-channel vectors against `x`.
fn channel_shape(x: &Tensor) -> Vec<usize> {
    let mut s = vec![1usize; x.rank()];
    s[1] = x.dims()[1];
    s
}

fn check(x: &Tensor, v: &Tensor, what: &str) -> Result<()> {
    if x.rank() < 2 || v.dims() != [x.dims()[1]] {
        return Err(Error::SizeMismatch {
            what: format!(
                "batch norm: {what} {:?} does not match input {:?}",
                v.dims(),
                x.dims()
            ),
        });
    }
    Ok(())
}

/// Per-channel statistics of one training-mode batch norm call, shared between the forward,
/// the backward and the caller (for the running statistics).
#[derive(Debug, Default)]
struct BnStats {
    mean: Vec<f64>,
    var: Vec<f64>,
    invstd: Vec<f64>,
}

/// Fused training-mode batch norm: statistics accumulated in f64 (a plain f32 sum over the
/// ~10⁵–10⁶ elements of a channel drifts by ~1e-5, which PyTorch's pairwise sums do not) and
/// an analytic backward, in a few passes instead of the dozen of the composed form.
struct BnTrain {
    eps: f64,
    /// Batch, channels and elements per (batch, channel) plane.
    dims: (usize, usize, usize),
    stats: Arc<Mutex<BnStats>>,
}

fn lock_err() -> candle_core::Error {
    candle_core::Error::Msg("batch norm statistics lock poisoned".into())
}

impl BnTrain {
    /// Sum over the batch and spatial positions of channel `c` of `f(plane, i)`.
    fn channel_sum(&self, c: usize, f: impl Fn(usize, usize) -> f64) -> f64 {
        let (b, ch, s) = self.dims;
        let mut acc = 0.0f64;
        for bi in 0..b {
            let base = (bi * ch + c) * s;
            let mut part = 0.0f64;
            for i in base..base + s {
                part += f(c, i);
            }
            acc += part;
        }
        acc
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
        let (b, ch, s) = self.dims;
        let n = (b * s) as f64;
        let moments: Vec<(f64, f64)> = (0..ch)
            .into_par_iter()
            .map(|c| {
                let mean = self.channel_sum(c, |_, i| x[i] as f64) / n;
                let var = self.channel_sum(c, |_, i| {
                    let d = x[i] as f64 - mean;
                    d * d
                }) / n;
                (mean, var)
            })
            .collect();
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
        let mut y = vec![0f32; x.len()];
        y.par_chunks_mut(s.max(1))
            .zip(x.par_chunks(s.max(1)))
            .enumerate()
            .for_each(|(p, (yp, xp))| {
                let c = p % ch;
                for (o, &v) in yp.iter_mut().zip(xp) {
                    *o = v * scale[c] + shift[c];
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
        let (b, ch, s) = self.dims;
        let n = (b * s) as f64;
        let st = self.stats.lock().map_err(|_| lock_err())?;
        let grad = grad.contiguous()?;
        let w = weight.to_dtype(DType::F64)?.to_vec1::<f64>()?;
        let (dx, dw, db) = with_f32(x, |xs| {
            with_f32(&grad, |g| {
                let sums: Vec<(f64, f64)> = (0..ch)
                    .into_par_iter()
                    .map(|c| {
                        let sg = self.channel_sum(c, |_, i| g[i] as f64);
                        let sgx = self.channel_sum(c, |c, i| {
                            g[i] as f64 * (xs[i] as f64 - st.mean[c]) * st.invstd[c]
                        });
                        (sg, sgx)
                    })
                    .collect();
                let mut dx = vec![0f32; xs.len()];
                dx.par_chunks_mut(s.max(1)).enumerate().for_each(|(p, dp)| {
                    let c = p % ch;
                    let (sg, sgx) = sums[c];
                    let (m, is, k) = (st.mean[c], st.invstd[c], w[c] * st.invstd[c]);
                    for (j, o) in dp.iter_mut().enumerate() {
                        let i = p * s + j;
                        let xhat = (xs[i] as f64 - m) * is;
                        *o = (k * (g[i] as f64 - sg / n - xhat * sgx / n)) as f32;
                    }
                });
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

/// Runs `f` on the contiguous f32 CPU data of `t`.
fn with_f32<R>(t: &Tensor, f: impl FnOnce(&[f32]) -> R) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        Storage::Cpu(cpu) => Ok(f(f32_slice(cpu, layout, "batch norm")?)),
        _ => Err(candle_core::Error::Msg(
            "batch norm: expected a CPU tensor".into(),
        )),
    }
}

/// Training-mode batch norm: normalises with the batch statistics. Returns the output, the
/// batch mean and the biased batch variance (both `C`, detached: callers update running
/// statistics from them, with the unbiased correction `n/(n−1)` as PyTorch does). f32 CPU
/// tensors take the fused kernel; others the composed form.
pub fn batch_norm_train(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
) -> Result<(Tensor, Tensor, Tensor)> {
    check(x, weight, "weight")?;
    check(x, bias, "bias")?;
    let fused = [x, weight, bias]
        .iter()
        .all(|t| t.dtype() == DType::F32 && t.device().is_cpu());
    if !fused {
        return batch_norm_train_composed(x, weight, bias, eps);
    }
    let (b, c) = (x.dims()[0], x.dims()[1]);
    let s = x.dims()[2..].iter().product();
    let stats = Arc::new(Mutex::new(BnStats::default()));
    let op = BnTrain {
        eps,
        dims: (b, c, s),
        stats: stats.clone(),
    };
    let y = x
        .contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?;
    let st = stats
        .lock()
        .map_err(|_| crate::Error::msg("batch norm statistics lock poisoned"))?;
    let mean = Tensor::from_vec(
        st.mean.iter().map(|&v| v as f32).collect::<Vec<_>>(),
        c,
        x.device(),
    )?;
    let var = Tensor::from_vec(
        st.var.iter().map(|&v| v as f32).collect::<Vec<_>>(),
        c,
        x.device(),
    )?;
    Ok((y, mean, var))
}

/// The composed (any dtype, any device) form of [`batch_norm_train`].
fn batch_norm_train_composed(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
) -> Result<(Tensor, Tensor, Tensor)> {
    let dims: Vec<usize> = std::iter::once(0).chain(2..x.rank()).collect();
    let n = (x.elem_count() / x.dims()[1]) as f64;
    let cs = channel_shape(x);
    let mean = (x.sum_keepdim(dims.clone())? / n)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = (centred.sqr()?.sum_keepdim(dims)? / n)?;
    let scale = (var.clone() + eps)?
        .sqrt()?
        .recip()?
        .broadcast_mul(&weight.reshape(cs.clone())?)?;
    let y = centred
        .broadcast_mul(&scale)?
        .broadcast_add(&bias.reshape(cs)?)?;
    Ok((y, mean.flatten_all()?.detach(), var.flatten_all()?.detach()))
}

/// Evaluation-mode batch norm with running statistics.
pub fn batch_norm_eval(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    mean: &Tensor,
    var: &Tensor,
    eps: f64,
) -> Result<Tensor> {
    for (t, what) in [
        (weight, "weight"),
        (bias, "bias"),
        (mean, "running mean"),
        (var, "running var"),
    ] {
        check(x, t, what)?;
    }
    let cs = channel_shape(x);
    let scale = ((var + eps)?.sqrt()?.recip()? * weight)?;
    let shift = (bias - (mean * &scale)?)?;
    Ok(x.broadcast_mul(&scale.reshape(cs.clone())?)?
        .broadcast_add(&shift.reshape(cs)?)?)
}

/// `x / max(‖x‖₂, eps)` along `dim` (PyTorch `F.normalize`). The clamp is applied to the
/// squared norm so that a zero vector gets a zero gradient rather than NaN.
pub fn l2_normalize(x: &Tensor, dim: usize, eps: f64) -> Result<Tensor> {
    let sq = x.sqr()?.sum_keepdim(dim)?;
    let norm = sq.maximum(eps * eps)?.sqrt()?;
    Ok(x.broadcast_div(&norm)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::tensor_ops::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn train_statistics_and_gradient() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0.5f32, 2., (3, 4, 2, 5), &dev).unwrap();
        let w = Tensor::new(&[1f32, 0.5, 2., -1.], &dev).unwrap();
        let b = Tensor::new(&[0f32, 0.1, -0.2, 0.3], &dev).unwrap();
        let (y, _, var) = batch_norm_train(&x, &w, &b, 1e-5).unwrap();
        let ym: Vec<f32> = y.mean((0, 2, 3)).unwrap().to_vec1().unwrap();
        for (m, want) in ym.iter().zip([0f32, 0.1, -0.2, 0.3]) {
            assert!((m - want).abs() < 1e-5);
        }
        assert!(var.to_vec1::<f32>().unwrap().iter().all(|&v| v > 0.0));
        let (wc, bc) = (w.clone(), b.clone());
        check_gradient(
            |t| Ok(batch_norm_train(t, &wc, &bc, 1e-5)?.0),
            &x,
            1e-2,
            5e-3,
        )
        .unwrap();
        let xc = x.clone();
        check_gradient(
            |t| Ok(batch_norm_train(&xc, t, &bc, 1e-5)?.0),
            &w,
            1e-2,
            5e-3,
        )
        .unwrap();
    }

    #[test]
    fn fused_matches_composed() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0.5f32, 2., (3, 4, 2, 5), &dev).unwrap();
        let w = Tensor::new(&[1f32, 0.5, 2., -1.], &dev).unwrap();
        let b = Tensor::new(&[0f32, 0.1, -0.2, 0.3], &dev).unwrap();
        let (y1, m1, v1) = batch_norm_train(&x, &w, &b, 1e-5).unwrap();
        let (y2, m2, v2) = batch_norm_train_composed(&x, &w, &b, 1e-5).unwrap();
        for (a, c) in [(y1, y2), (m1, m2), (v1, v2)] {
            assert!(
                (a - c)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
                    < 1e-5
            );
        }
        let x2 = Tensor::randn(0f32, 1., (5, 3), &dev).unwrap();
        let (w2, b2) = (w.narrow(0, 0, 3).unwrap(), b.narrow(0, 0, 3).unwrap());
        check_gradient(
            |t| Ok(batch_norm_train(t, &w2, &b2, 1e-5)?.0),
            &x2,
            1e-2,
            5e-3,
        )
        .unwrap();
        let xc = x2.clone();
        check_gradient(
            |t| Ok(batch_norm_train(&xc, &w2, t, 1e-5)?.0),
            &b2,
            1e-2,
            5e-3,
        )
        .unwrap();
    }

    #[test]
    fn fused_backward_matches_composed_at_network_size() {
        let dev = Device::Cpu;
        let x = candle_core::Var::randn(0.3f32, 1.5, (2, 128, 8, 10), &dev).unwrap();
        let w = candle_core::Var::randn(1f32, 0.2, 128, &dev).unwrap();
        let b = candle_core::Var::randn(0f32, 0.1, 128, &dev).unwrap();
        let r = Tensor::randn(0f32, 1., (2, 128, 8, 10), &dev).unwrap();
        let run = |fused: bool| {
            let (y, _, _) = if fused {
                batch_norm_train(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5).unwrap()
            } else {
                batch_norm_train_composed(x.as_tensor(), w.as_tensor(), b.as_tensor(), 1e-5)
                    .unwrap()
            };
            let g = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            [x.as_tensor(), w.as_tensor(), b.as_tensor()].map(|v| g.get(v).unwrap().clone())
        };
        let (a, c) = (run(true), run(false));
        for (p, q) in a.iter().zip(c.iter()) {
            let scale: f32 = q.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
            let d: f32 = (p - q)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar()
                .unwrap();
            assert!(d <= 1e-4 * scale.max(1e-3), "|Δ| {d} scale {scale}");
        }
    }

    #[test]
    fn eval_and_l2() {
        let dev = Device::Cpu;
        let x = Tensor::randn(0f32, 1., (2, 3, 4), &dev).unwrap();
        let one = Tensor::ones(3, candle_core::DType::F32, &dev).unwrap();
        let zero = one.zeros_like().unwrap();
        let y = batch_norm_eval(&x, &one, &zero, &zero, &one, 0.0).unwrap();
        assert!(
            (y - &x)
                .unwrap()
                .abs()
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
                < 1e-6
        );
        let n = l2_normalize(&x, 1, 1e-12).unwrap();
        let norms: Vec<Vec<f32>> = n.sqr().unwrap().sum(1).unwrap().to_vec2().unwrap();
        assert!(norms.iter().flatten().all(|v| (v - 1.0).abs() < 1e-5));
        check_gradient(|t| l2_normalize(t, 1, 1e-12), &x, 1e-2, 5e-3).unwrap();
    }
}
