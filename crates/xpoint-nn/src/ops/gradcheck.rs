//! Finite-difference gradient checks, used by the tests of every op here and of the networks.

use candle_core::{DType, Tensor, Var};

use crate::{Error, Result};

/// Checks the backward of `f` at `x` against central differences.
///
/// The scalar checked is `Σ f(x) ⊙ w` with fixed pseudo-random weights `w`, so that every
/// output element contributes with a different weight. At most 256 input elements (evenly
/// spread) are perturbed by `±eps`. Fails when
/// `max |analytic − numeric| > tol · max(1, max |numeric|)`, naming the worst element.
pub fn check_gradient<F>(f: F, x: &Tensor, eps: f64, tol: f64) -> Result<()>
where
    F: Fn(&Tensor) -> Result<Tensor>,
{
    let var = Var::from_tensor(&x.copy()?)?;
    let y = f(var.as_tensor())?;
    let n_out = y.elem_count();
    let weights: Vec<f32> = (0..n_out)
        .map(|i| (((i * 7919 + 17) % 101) as f32 / 50.0) - 1.0)
        .collect();
    let w = Tensor::from_vec(weights, y.shape(), y.device())?.to_dtype(y.dtype())?;
    let loss = (y * &w)?.sum_all()?;
    let grads = loss.backward()?;
    let analytic = match grads.get(var.as_tensor()) {
        Some(g) => g.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?,
        None => vec![0.0; x.elem_count()],
    };

    let base = x.to_dtype(DType::F64)?.flatten_all()?.to_vec1::<f64>()?;
    let eval = |values: &[f64]| -> Result<f64> {
        let t = Tensor::from_slice(values, x.shape(), x.device())?.to_dtype(x.dtype())?;
        let y = f(&t)?;
        Ok((y * &w)?
            .sum_all()?
            .to_dtype(DType::F64)?
            .to_scalar::<f64>()?)
    };
    let n = base.len();
    let step = n.div_ceil(256).max(1);
    let mut worst = (0.0f64, 0usize, 0.0f64, 0.0f64);
    let mut max_numeric = 0.0f64;
    let mut values = base.clone();
    for i in (0..n).step_by(step) {
        values[i] = base[i] + eps;
        let plus = eval(&values)?;
        values[i] = base[i] - eps;
        let minus = eval(&values)?;
        values[i] = base[i];
        let numeric = (plus - minus) / (2.0 * eps);
        max_numeric = max_numeric.max(numeric.abs());
        let diff = (numeric - analytic[i]).abs();
        if diff > worst.0 {
            worst = (diff, i, analytic[i], numeric);
        }
    }
    let bound = tol * max_numeric.max(1.0);
    if worst.0 > bound {
        return Err(Error::msg(format!(
            "gradient check failed at element {}: analytic {} vs numeric {} (|Δ| {} > {bound})",
            worst.1, worst.2, worst.3, worst.0
        )));
    }
    Ok(())
}
