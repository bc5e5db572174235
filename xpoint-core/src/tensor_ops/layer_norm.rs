//! Layer normalisation with gradients for the input, the weight and the bias, as the Swin-V2
//! (arXiv 2111.09883) and VMamba (arXiv 2401.10166) encoders use it: over the last dimension
//! (`B×…×C`, channel-last tokens) and over dimension 1 (`B×C×…`, VMamba's `LayerNorm2d`).
//! `weight` and `bias` are `C`; statistics are biased (divide by `C`), as PyTorch's.
//!
//! candle's fused `layer_norm` has no backward (it is applied with `apply_op3_no_bwd`), so a
//! model built on it trains nothing before the norm. This custom op has an analytic backward:
//! `dx = σ⁻¹·(g·w − mean(g·w) − x̂·mean(g·w·x̂))`, `dw = Σ g·x̂`, `db = Σ g`. The statistics are
//! recomputed in the backward (one pass) rather than kept between the two calls. f32 CPU
//! tensors take the kernels; others a composition of differentiable candle ops.

mod channels_first;
mod rows;
#[cfg(test)]
mod tests;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::util::{f32_slice, with_f32};
use crate::{Error, Result};
pub(crate) use rows::forward_rows;

/// How the normalised dimension sits in memory.
#[derive(Clone, Copy, Debug)]
enum Arrangement {
    /// `rows × c`, each row normalised (last dimension).
    Last { c: usize },
    /// `outer × c × inner`, normalised over `c` at every (outer, inner) position.
    ChannelsFirst {
        outer: usize,
        c: usize,
        inner: usize,
    },
}

struct LayerNormOp {
    eps: f64,
    arrangement: Arrangement,
}

/// Rows handled by one rayon task: enough work to amortise the scheduling.
fn rows_per_task(c: usize) -> usize {
    (8192 / c.max(1)).max(1)
}

fn last_forward(x: &[f32], w: &[f32], b: &[f32], c: usize, eps: f64) -> Vec<f32> {
    let mut y = x.to_vec();
    y.par_chunks_mut(c * rows_per_task(c))
        .for_each(|yc| rows::forward_rows(yc, None, (w, b), eps));
    y
}

type Grads = (Vec<f32>, Vec<f32>, Vec<f32>);

pub(super) fn last_backward(x: &[f32], w: &[f32], g: &[f32], c: usize, eps: f64) -> Grads {
    let mut dx = vec![0f32; x.len()];
    let chunk = c * rows_per_task(c);
    // Per task the weight and bias gradients are summed in f32 over its rows, then across
    // tasks in f64 in task order: a fixed order, so that a run repeats bit for bit whatever
    // the thread schedule (rayon's fold and reduce group by it).
    let partials: Vec<(Vec<f32>, Vec<f32>)> = dx
        .par_chunks_mut(chunk)
        .zip(x.par_chunks(chunk).zip(g.par_chunks(chunk)))
        .map(|(dxc, (xc, gc))| {
            let (mut tw, mut tb) = (vec![0f32; c], vec![0f32; c]);
            rows::backward_rows((xc, gc, w), dxc, (&mut tw, &mut tb), eps);
            (tw, tb)
        })
        .collect();
    let (mut dw, mut db) = (vec![0f64; c], vec![0f64; c]);
    for (tw, tb) in &partials {
        dw.iter_mut().zip(tw).for_each(|(a, &t)| *a += t as f64);
        db.iter_mut().zip(tb).for_each(|(a, &t)| *a += t as f64);
    }
    let narrow = |v: Vec<f64>| v.into_iter().map(|a| a as f32).collect();
    (dx, narrow(dw), narrow(db))
}

impl CustomOp3 for LayerNormOp {
    fn name(&self) -> &'static str {
        "layer-norm"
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
        let b = f32_slice(s3, l3, self.name())?;
        let y = match self.arrangement {
            Arrangement::Last { c } => last_forward(x, w, b, c, self.eps),
            Arrangement::ChannelsFirst { outer, c, inner } => {
                channels_first::forward(x, w, b, (outer, c, inner), self.eps)
            }
        };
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
        let grad = grad.contiguous()?;
        let (dx, dw, db) = with_f32(x, self.name(), |xs| {
            with_f32(weight, self.name(), |w| {
                with_f32(&grad, self.name(), |g| match self.arrangement {
                    Arrangement::Last { c } => last_backward(xs, w, g, c, self.eps),
                    Arrangement::ChannelsFirst { outer, c, inner } => {
                        channels_first::backward(xs, w, g, (outer, c, inner), self.eps)
                    }
                })
            })
        })???;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), dev)?),
            Some(Tensor::from_vec(dw, weight.shape(), dev)?),
            Some(Tensor::from_vec(db, weight.shape(), dev)?),
        ))
    }
}

fn check(x: &Tensor, weight: &Tensor, bias: &Tensor, dim: usize, op: &str) -> Result<()> {
    let c = if dim < x.rank() { x.dims()[dim] } else { 0 };
    if c == 0 || weight.dims() != [c] || bias.dims() != [c] {
        return Err(Error::SizeMismatch {
            what: format!(
                "{op}: weight {:?} and bias {:?} must be [C] with C = dimension {dim} of input {:?}",
                weight.dims(),
                bias.dims(),
                x.dims()
            ),
        });
    }
    Ok(())
}

fn fused(ts: [&Tensor; 3]) -> bool {
    ts.iter()
        .all(|t| t.dtype() == DType::F32 && t.device().is_cpu())
}

/// Layer norm over the last dimension of `x` (`…×C`), PyTorch `F.layer_norm(x, [C], w, b, eps)`.
/// Differentiable with respect to all three tensors.
pub fn layer_norm(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    let last = x.rank().saturating_sub(1);
    check(x, weight, bias, last, "layer_norm")?;
    if !fused([x, weight, bias]) {
        return layer_norm_composed(x, weight, bias, eps, last);
    }
    let op = LayerNormOp {
        eps,
        arrangement: Arrangement::Last { c: x.dims()[last] },
    };
    Ok(x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?)
}

/// Layer norm over dimension 1 of `x` (`B×C×…`, e.g. NCHW), VMamba's `LayerNorm2d`: the same
/// as permuting to channel-last, [`layer_norm`] and permuting back, without the copies.
pub fn layer_norm2d(x: &Tensor, weight: &Tensor, bias: &Tensor, eps: f64) -> Result<Tensor> {
    check(x, weight, bias, 1, "layer_norm2d")?;
    if !fused([x, weight, bias]) {
        return layer_norm_composed(x, weight, bias, eps, 1);
    }
    let dims = x.dims();
    let op = LayerNormOp {
        eps,
        arrangement: Arrangement::ChannelsFirst {
            outer: dims[0],
            c: dims[1],
            inner: dims[2..].iter().product(),
        },
    };
    Ok(x.contiguous()?
        .apply_op3(&weight.contiguous()?, &bias.contiguous()?, op)?)
}

/// Layer norm over `dim`, composed of differentiable candle ops (any dtype, any device).
pub(crate) fn layer_norm_composed(
    x: &Tensor,
    weight: &Tensor,
    bias: &Tensor,
    eps: f64,
    dim: usize,
) -> Result<Tensor> {
    let c = x.dims()[dim] as f64;
    let mean = (x.sum_keepdim(dim)? / c)?;
    let centred = x.broadcast_sub(&mean)?;
    let var = (centred.sqr()?.sum_keepdim(dim)? / c)?;
    let normed = centred.broadcast_div(&(var + eps)?.sqrt()?)?;
    let mut shape = vec![1usize; x.rank()];
    shape[dim] = x.dims()[dim];
    Ok(normed
        .broadcast_mul(&weight.reshape(shape.clone())?)?
        .broadcast_add(&bias.reshape(shape)?)?)
}
