//! `y + b` for a bias `b` (`C`) broadcast over the rows of `y` (`…×C`), with the bias gradient
//! as one parallel column sum. candle's broadcast add takes its bias gradient through a
//! general strided reduction over the row dimension, which linear layers pay at every call
//! in training.

use candle_core::{CpuStorage, CustomOp2, DType, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::row_grads::column_sums;
use super::util::{f32_slice, with_f32};
use crate::{Error, Result};

/// Rows handled by one rayon task: enough work to amortise the scheduling.
fn rows_per_task(c: usize) -> usize {
    (16384 / c.max(1)).max(1)
}

struct AddBias;

impl CustomOp2 for AddBias {
    fn name(&self) -> &'static str {
        "add-bias"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let (y, b) = (
            f32_slice(s1, l1, self.name())?,
            f32_slice(s2, l2, self.name())?,
        );
        let c = b.len().max(1);
        let mut out = y.to_vec();
        out.par_chunks_mut(c * rows_per_task(c)).for_each(|rows| {
            for row in rows.chunks_exact_mut(c) {
                row.iter_mut().zip(b).for_each(|(o, &b)| *o += b);
            }
        });
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        _y: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let c = b.elem_count().max(1);
        let grad = grad.contiguous()?;
        let db = with_f32(&grad, self.name(), |g| column_sums(g, c))?;
        Ok((
            Some(grad.clone()),
            Some(Tensor::from_vec(db, b.shape(), b.device())?),
        ))
    }
}

/// `y + b` over the last dimension of `y` (`b` has that dimension's length), with gradients
/// for both. f32 CPU tensors take the kernel; others candle's broadcast add.
pub fn add_bias(y: &Tensor, b: &Tensor) -> Result<Tensor> {
    let c = y.dims().last().copied().unwrap_or(0);
    if b.rank() != 1 || b.elem_count() != c {
        return Err(Error::SizeMismatch {
            what: format!("add bias: {:?} to {:?}", b.dims(), y.dims()),
        });
    }
    if y.dtype() == DType::F32 && b.dtype() == DType::F32 && y.device().is_cpu() {
        return Ok(y.contiguous()?.apply_op2(&b.contiguous()?, AddBias)?);
    }
    Ok(y.broadcast_add(b)?)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    fn max_abs(a: &Tensor, b: &Tensor) -> f32 {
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
    fn adds_over_rows_and_sums_the_bias_gradient() {
        let dev = Device::Cpu;
        let y = crate::ops::random::normal_var(1, 0f32, 1., (3, 5, 7));
        let b = crate::ops::random::normal_var(2, 0f32, 1., 7);
        let out = add_bias(y.as_tensor(), b.as_tensor()).unwrap();
        let want = y.as_tensor().broadcast_add(b.as_tensor()).unwrap();
        assert_eq!(max_abs(&out, &want), 0.0);
        // Weighted so that every position's gradient differs.
        let wgt = crate::ops::seeded_normal(3, 0f32, 1., (3, 5, 7)).unwrap();
        let g = out
            .mul(&wgt)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g2 = want
            .mul(&wgt)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        for v in [&y, &b] {
            let (a, e) = (
                g.get(v.as_tensor()).unwrap(),
                g2.get(v.as_tensor()).unwrap(),
            );
            assert!(max_abs(a, e) < 1e-5);
        }
        check_gradient(|t| add_bias(t, b.as_tensor()), y.as_tensor(), 1e-2, 1e-3).unwrap();
        check_gradient(|t| add_bias(y.as_tensor(), t), b.as_tensor(), 1e-2, 1e-3).unwrap();
        assert!(add_bias(y.as_tensor(), &Tensor::zeros(6, DType::F32, &dev).unwrap()).is_err());
    }
}
