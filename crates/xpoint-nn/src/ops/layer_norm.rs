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

#[cfg(test)]
mod tests;

use candle_core::{CpuStorage, CustomOp3, DType, Layout, Shape, Tensor};

use super::util::{f32_slice, with_f32};
use crate::{Error, Result};
use xpoint_kernels::layer_norm::{channels_first, last_backward, last_forward};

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
