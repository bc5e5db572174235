//! The fully connected layer `y = x·wᵀ + b` as one custom op: the forward is one GEMM whose
//! output starts as the bias, the backward two GEMMs and a column sum
//! ([`super::linear_rows_backward`]). Through candle's ops the same layer is a transpose, a
//! matmul and a broadcast add, and its backward adds a zeroed buffer and a strided reduction
//! per node.
//!
//! Shapes: `x` `…×in` (the leading dimensions are rows), `w` `out×in`, `b` `out` → `…×out`.

use candle_core::{CpuStorage, CustomOp2, CustomOp3, DType, Layout, Shape, Tensor};

use super::row_grads::{linear_rows_backward, linear_rows_input_grad, InputGrad};
use super::util::{f32_slice, with_f32};
use super::{add_bias, linear_rows};
use crate::{Error, Result};

struct LinearOp;

/// The output shape: `x`'s dimensions with the last replaced by `out`.
fn out_shape(x: &[usize], out: usize) -> Shape {
    let mut dims = x.to_vec();
    if let Some(last) = dims.last_mut() {
        *last = out;
    }
    Shape::from(dims)
}

fn forward(
    name: &'static str,
    (sx, lx): (&CpuStorage, &Layout),
    (sw, lw): (&CpuStorage, &Layout),
    b: Option<(&CpuStorage, &Layout)>,
) -> candle_core::Result<(CpuStorage, Shape)> {
    let (x, w) = (f32_slice(sx, lx, name)?, f32_slice(sw, lw, name)?);
    let b = b.map(|(s, l)| f32_slice(s, l, name)).transpose()?;
    let cin = lw.dims().get(1).copied().unwrap_or(0);
    let y = linear_rows(x, cin, w, b).map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    Ok((CpuStorage::F32(y), out_shape(lx.dims(), lw.dims()[0])))
}

/// `(dx, dw, db)` for the output gradient `grad`.
fn backward(
    name: &'static str,
    x: &Tensor,
    w: &Tensor,
    grad: &Tensor,
) -> candle_core::Result<(Tensor, Tensor, Vec<f32>)> {
    let (x, w, grad) = (x.contiguous()?, w.contiguous()?, grad.contiguous()?);
    let cin = w.dim(1)?;
    // The backward checks every size against the input's; the input gradient follows them.
    let ((dw, db), dx) = with_f32(&x, name, |xs| {
        with_f32(&w, name, |ws| {
            with_f32(&grad, name, |gs| {
                let wb = linear_rows_backward(xs, cin, ws, gs, InputGrad::Skip)?;
                Ok::<_, crate::Error>((wb, linear_rows_input_grad(gs, ws, cin)?))
            })
        })
    })???
    .map_err(|e| candle_core::Error::Msg(e.to_string()))?;
    let dev = x.device();
    Ok((
        Tensor::from_vec(dx, x.shape(), dev)?,
        Tensor::from_vec(dw, w.shape(), dev)?,
        db,
    ))
}

impl CustomOp3 for LinearOp {
    fn name(&self) -> &'static str {
        "linear"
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
        forward(self.name(), (s1, l1), (s2, l2), Some((s3, l3)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, db) = backward(self.name(), x, w, grad)?;
        let db = Tensor::from_vec(db, b.shape(), b.device())?;
        Ok((Some(dx), Some(dw), Some(db)))
    }
}

struct LinearNoBias;

impl CustomOp2 for LinearNoBias {
    fn name(&self) -> &'static str {
        "linear-no-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        forward(self.name(), (s1, l1), (s2, l2), None)
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (dx, dw, _) = backward(self.name(), x, w, grad)?;
        Ok((Some(dx), Some(dw)))
    }
}

/// `x·wᵀ + b` over the last dimension of `x` (`w` `out×in`, PyTorch's layout), differentiable
/// in all three. f32 CPU tensors take the op; others candle's matmul and broadcast add.
pub fn linear(x: &Tensor, w: &Tensor, b: Option<&Tensor>) -> Result<Tensor> {
    let (cout, cin) = w.dims2()?;
    if x.dims().last() != Some(&cin) || b.is_some_and(|b| b.dims() != [cout]) {
        return Err(Error::SizeMismatch {
            what: format!(
                "linear: input {:?}, weight {:?}, bias {:?}",
                x.dims(),
                w.dims(),
                b.map(Tensor::dims)
            ),
        });
    }
    let all_cpu_f32 = [Some(x), Some(w), b]
        .into_iter()
        .flatten()
        .all(|t| t.dtype() == DType::F32 && t.device().is_cpu());
    if all_cpu_f32 {
        let (x, w) = (x.contiguous()?, w.contiguous()?);
        return Ok(match b {
            Some(b) => x.apply_op3(&w, &b.contiguous()?, LinearOp)?,
            None => x.apply_op2(&w, LinearNoBias)?,
        });
    }
    let rows = x.elem_count() / cin.max(1);
    let y = x.reshape((rows, cin))?.matmul(&w.t()?)?;
    let y = match b {
        Some(b) => add_bias(&y, b)?,
        None => y,
    };
    Ok(y.reshape(out_shape(x.dims(), cout))?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::Device;

    fn vec_of(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// The op's output and gradients against candle's matmul and broadcast add, with and
    /// without a bias, on a 3-D input.
    #[test]
    fn matches_candle_ops_and_their_gradients() {
        let x = crate::ops::random::normal_var(1, 0f32, 1., (3, 5, 6));
        let w = crate::ops::random::normal_var(2, 0f32, 1., (4, 6));
        let b = crate::ops::random::normal_var(3, 0f32, 1., 4);
        let r = crate::ops::seeded_normal(4, 0f32, 1., (3, 5, 4)).unwrap();
        for with_bias in [true, false] {
            let bias = with_bias.then(|| b.as_tensor());
            let y = linear(x.as_tensor(), w.as_tensor(), bias).unwrap();
            let mut want = x
                .as_tensor()
                .broadcast_matmul(&w.as_tensor().t().unwrap())
                .unwrap();
            if with_bias {
                want = want.broadcast_add(b.as_tensor()).unwrap();
            }
            let close = |a: &[f32], b: &[f32], what: &str| {
                assert_eq!(a.len(), b.len());
                for (i, (p, q)) in a.iter().zip(b).enumerate() {
                    assert!(
                        (p - q).abs() < 1e-5 * (1.0 + q.abs()),
                        "{what}[{i}]: {p} vs {q}"
                    );
                }
            };
            close(&vec_of(&y), &vec_of(&want), "y");
            let g1 = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let g2 = (&want * &r).unwrap().sum_all().unwrap().backward().unwrap();
            let mut vars = vec![("x", &x), ("w", &w)];
            if with_bias {
                vars.push(("b", &b));
            }
            for (name, v) in vars {
                let (a, e) = (
                    g1.get(v.as_tensor()).unwrap(),
                    g2.get(v.as_tensor()).unwrap(),
                );
                close(&vec_of(a), &vec_of(e), name);
            }
        }
    }

    #[test]
    fn mismatched_shapes_are_errors() {
        let dev = Device::Cpu;
        let x = Tensor::zeros((2, 3), DType::F32, &dev).unwrap();
        let w = Tensor::zeros((4, 5), DType::F32, &dev).unwrap();
        assert!(linear(&x, &w, None).is_err());
    }
}
