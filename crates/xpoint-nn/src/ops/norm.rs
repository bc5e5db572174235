//! Batch normalisation (training and evaluation forms) and L2 normalisation, composed of
//! differentiable candle ops (candle's fused norms detach, see the module docs).
//!
//! Shapes: `x` is `B×C×…` (the statistics are per channel, dimension 1); `weight`, `bias`,
//! `mean` and `var` are `C`.

use candle_core::{DType, Tensor};

use super::activation::relu;
use super::bn_train::fused_batch_norm_train;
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
    fused_batch_norm_train(x, weight, bias, eps, false)
}

/// `batch_norm_train(relu(x), …)` in one fused pass (the ReLU's output is never stored).
pub fn relu_batch_norm_train(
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
        return batch_norm_train_composed(&relu(x)?, weight, bias, eps);
    }
    fused_batch_norm_train(x, weight, bias, eps, true)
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
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn train_statistics_and_gradient() {
        let dev = Device::Cpu;
        let x = crate::ops::seeded_normal(1, 0.5f32, 2., (3, 4, 2, 5)).unwrap();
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
        let x = crate::ops::seeded_normal(2, 0.5f32, 2., (3, 4, 2, 5)).unwrap();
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
        let x2 = crate::ops::seeded_normal(3, 0f32, 1., (5, 3)).unwrap();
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
        let x = crate::ops::random::normal_var(4, 0.3f32, 1.5, (2, 128, 8, 10));
        let w = crate::ops::random::normal_var(5, 1f32, 0.2, 128);
        let b = crate::ops::random::normal_var(6, 0f32, 0.1, 128);
        let r = crate::ops::seeded_normal(7, 0f32, 1., (2, 128, 8, 10)).unwrap();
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
    fn relu_fused_matches_composed() {
        let dev = Device::Cpu;
        let x = crate::ops::random::normal_var(8, 0.2f32, 1.0, (2, 16, 6, 7));
        let w = crate::ops::random::normal_var(9, 1f32, 0.3, 16);
        let b = crate::ops::random::normal_var(10, 0f32, 0.1, 16);
        let r = crate::ops::seeded_normal(11, 0f32, 1., (2, 16, 6, 7)).unwrap();
        let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
        let run = |fused: bool| {
            let (y, m, v) = if fused {
                relu_batch_norm_train(xt, wt, bt, 1e-5).unwrap()
            } else {
                batch_norm_train_composed(&relu(xt).unwrap(), wt, bt, 1e-5).unwrap()
            };
            let g = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let mut out = vec![y, m, v];
            out.extend([xt, wt, bt].map(|t| g.get(t).unwrap().clone()));
            out
        };
        for (p, q) in run(true).iter().zip(run(false).iter()) {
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
        // Values away from the ReLU's kink, so that the differences are smooth.
        let vals: Vec<f32> = (0..2 * 3 * 4 * 5)
            .map(|i| ((i * 37) % 120) as f32 / 40.0 - 1.0 + 0.0125)
            .collect();
        let x2 = Tensor::from_vec(vals, (2, 3, 4, 5), &dev).unwrap();
        let (w2, b2) = (wt.narrow(0, 0, 3).unwrap(), bt.narrow(0, 0, 3).unwrap());
        check_gradient(
            |t| Ok(relu_batch_norm_train(t, &w2, &b2, 1e-5)?.0),
            &x2,
            1e-3,
            5e-3,
        )
        .unwrap();
        let xc = x2.clone();
        check_gradient(
            |t| Ok(relu_batch_norm_train(&xc, t, &b2, 1e-5)?.0),
            &w2,
            1e-2,
            5e-3,
        )
        .unwrap();
    }

    #[test]
    fn eval_and_l2() {
        let dev = Device::Cpu;
        let x = crate::ops::seeded_normal(12, 0f32, 1., (2, 3, 4)).unwrap();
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
