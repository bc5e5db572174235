//! The selective scan (Mamba, arXiv 2312.00752; VMamba, arXiv 2401.10166) as plain
//! differentiable candle ops, a loop over `L` as VMamba's `selective_scan_torch`: the ground
//! truth of the kernel tests, and the path for tensors the kernels do not take (any dtype,
//! any device). Shapes as in the module docs; slow (several small ops per token) and its
//! autograd graph grows with `L`.

use candle_core::{DType, Tensor};

use xpoint_core::Result;

/// PyTorch's softplus for any dtype and device (the exact f32 CPU op where it applies).
fn softplus_any(x: &Tensor) -> Result<Tensor> {
    if x.dtype() == DType::F32 && x.device().is_cpu() {
        return xpoint_nn::softplus(x);
    }
    let soft = (x.exp()? + 1.0)?.log()?;
    Ok(x.gt(20.0)?.where_cond(x, &soft)?)
}

/// [`super::selective_scan`] composed of candle ops (same arguments, same result).
#[allow(clippy::too_many_arguments)]
pub fn selective_scan_reference(
    u: &Tensor,
    delta: &Tensor,
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
    d: &Tensor,
    delta_bias: &Tensor,
    delta_softplus: bool,
) -> Result<Tensor> {
    let s = super::check_shapes([u, delta, a, b, c, d, delta_bias])?;
    let kd = s.k * s.d;
    let mut dt = delta.broadcast_add(&delta_bias.reshape((1, kd, 1))?)?;
    if delta_softplus {
        dt = softplus_any(&dt)?;
    }
    // B, C repeated over the D channels of their direction: B×(K·D)×N×L.
    let expand = |t: &Tensor| -> Result<Tensor> {
        Ok(t.reshape((s.batch, s.k, 1, s.n, s.l))?
            .broadcast_as((s.batch, s.k, s.d, s.n, s.l))?
            .contiguous()?
            .reshape((s.batch, kd, s.n, s.l))?)
    };
    let (bx, cx) = (expand(b)?, expand(c)?);
    let decay = dt
        .unsqueeze(2)?
        .broadcast_mul(&a.reshape((1, kd, s.n, 1))?)?
        .exp()?;
    let drive = bx.broadcast_mul(&(&dt * u)?.unsqueeze(2)?)?;
    let mut h = Tensor::zeros((s.batch, kd, s.n), u.dtype(), u.device())?;
    let mut ys = Vec::with_capacity(s.l);
    for t in 0..s.l {
        let at = |x: &Tensor| x.narrow(3, t, 1).and_then(|v| v.squeeze(3));
        h = ((at(&decay)? * &h)? + at(&drive)?)?;
        ys.push((&h * at(&cx)?)?.sum_keepdim(2)?);
    }
    let y = if ys.is_empty() {
        u.zeros_like()?
    } else {
        Tensor::cat(&ys, 2)?
    };
    Ok((y + u.broadcast_mul(&d.reshape((1, kd, 1))?)?)?)
}
