//! Backward kernels on plain row-major data (`rows × c`, one token per row), for training ops
//! that run a whole sequence of layers in one custom op and keep candle's autograd out of
//! its inside (the Swin block): the linear layer, layer norm over rows and the bias column
//! sums. Each is one parallel pass or one GEMM; the forward counterparts are in
//! the row kernels of `xpoint-kernels`.

use rayon::prelude::*;

use crate::{Error, Result};
use xpoint_kernels::blas::{sgemm, sgemm_new, Operand};
use xpoint_kernels::layer_norm::last_backward;

/// Rows handled by one rayon task: enough work to amortise the scheduling.
fn rows_per_task(c: usize) -> usize {
    (16384 / c.max(1)).max(1)
}

/// The column sums of `g` (`rows × c`): a bias's gradient. Per task over its rows, then over
/// the tasks in task order, so that the result does not depend on the thread schedule.
pub fn column_sums(g: &[f32], c: usize) -> Vec<f32> {
    let c = c.max(1);
    let partials: Vec<Vec<f32>> = g
        .par_chunks(c * rows_per_task(c))
        .map(|rows| {
            let mut acc = vec![0f32; c];
            for row in rows.chunks_exact(c) {
                acc.iter_mut().zip(row).for_each(|(a, &g)| *a += g);
            }
            acc
        })
        .collect();
    let mut sum = vec![0f32; c];
    for p in &partials {
        sum.iter_mut().zip(p).for_each(|(a, b)| *a += b);
    }
    sum
}

/// What the input gradient of [`linear_rows_backward`] does with its buffer.
#[derive(Debug)]
pub enum InputGrad<'a> {
    /// Not wanted.
    Skip,
    /// Overwritten with `g·w`.
    Write(&'a mut [f32]),
    /// `g·w` added to what it holds (a residual branch joining).
    Add(&'a mut [f32]),
}

/// The gradients of `y = x·wᵀ + b` (`x` `rows × cin`, `w` `cout × cin`) for the output
/// gradient `g` (`rows × cout`): returns `(dw, db)` (`cout × cin`, `cout`) and writes or adds
/// `dx = g·w` as `dx` asks.
pub fn linear_rows_backward(
    x: &[f32],
    cin: usize,
    w: &[f32],
    g: &[f32],
    dx: InputGrad<'_>,
) -> Result<(Vec<f32>, Vec<f32>)> {
    let cout = w.len() / cin.max(1);
    let rows = x.len() / cin.max(1);
    let dx_len = match &dx {
        InputGrad::Skip => None,
        InputGrad::Write(d) | InputGrad::Add(d) => Some(d.len()),
    };
    if cin == 0
        || cout == 0
        || x.len() != rows * cin
        || w.len() != cout * cin
        || g.len() != rows * cout
        || dx_len.is_some_and(|n| n != rows * cin)
    {
        return Err(Error::SizeMismatch {
            what: format!(
                "linear backward: input of {} values with {cin} features, weight of {}, output \
                 gradient of {}, input gradient of {dx_len:?}",
                x.len(),
                w.len(),
                g.len()
            ),
        });
    }
    let op = |data, ld, trans| Operand { data, ld, trans };
    // dw = gᵀ·x (cout × rows times rows × cin).
    let dw = sgemm_new((cout, cin, rows), op(g, cout, true), op(x, cin, false))?;
    // dx = g·w (rows × cout times cout × cin).
    match dx {
        InputGrad::Skip => {}
        InputGrad::Write(d) => sgemm(
            (rows, cin, cout),
            op(g, cout, false),
            op(w, cin, false),
            d,
            false,
        )?,
        InputGrad::Add(d) => sgemm(
            (rows, cin, cout),
            op(g, cout, false),
            op(w, cin, false),
            d,
            true,
        )?,
    }
    Ok((dw, column_sums(g, cout)))
}

/// The input gradient `g·w` of `y = x·wᵀ + b` (`g` `rows × cout`, `w` `cout × cin`) as a new
/// vector, for a backward that has no buffer to write it into.
pub fn linear_rows_input_grad(g: &[f32], w: &[f32], cin: usize) -> Result<Vec<f32>> {
    let cout = w.len() / cin.max(1);
    let rows = g.len() / cout.max(1);
    if cin == 0 || cout == 0 || w.len() != cout * cin || g.len() != rows * cout {
        return Err(Error::SizeMismatch {
            what: format!(
                "linear input gradient: weight of {} with {cin} features, output gradient of {}",
                w.len(),
                g.len()
            ),
        });
    }
    let op = |data, ld| Operand {
        data,
        ld,
        trans: false,
    };
    sgemm_new((rows, cin, cout), op(g, cout), op(w, cin))
}

/// The gradients of `LayerNorm(x)·w + b` over rows of `c = w.len()` for the output gradient
/// `g`: `(dx, dw, db)`, statistics recomputed as the forward computes them.
pub fn layer_norm_rows_backward(
    x: &[f32],
    w: &[f32],
    g: &[f32],
    eps: f64,
) -> Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
    let c = w.len();
    if c == 0 || x.len() != g.len() || !x.len().is_multiple_of(c) {
        return Err(Error::SizeMismatch {
            what: format!(
                "layer norm backward: {} values, weight {c}, gradient {}",
                x.len(),
                g.len()
            ),
        });
    }
    Ok(last_backward(x, w, g, c, eps))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ops::{layer_norm, Linear};
    use candle_core::Tensor;

    fn vec_of(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
        assert_eq!(a.len(), b.len(), "{what}");
        for (i, (p, q)) in a.iter().zip(b).enumerate() {
            assert!(
                (p - q).abs() <= tol * (1.0 + q.abs()),
                "{what}[{i}]: {p} vs {q}"
            );
        }
    }

    /// The linear and layer-norm kernels give autograd's gradients through the layers'
    /// differentiable ops, for an output gradient that differs at every position.
    #[test]
    fn linear_and_layer_norm_gradients_match_autograd() {
        let (rows, cin, cout) = (37, 11, 7);
        let x = crate::ops::random::normal_var(1, 0f32, 1., (rows, cin));
        let w = crate::ops::random::normal_var(2, 0f32, 1., (cout, cin));
        let b = crate::ops::random::normal_var(3, 0f32, 1., cout);
        let r = crate::ops::seeded_normal(4, 0f32, 1., (rows, cout)).unwrap();
        let lin = Linear::new(w.as_tensor().clone(), Some(b.as_tensor().clone())).unwrap();
        let y = lin.forward(x.as_tensor()).unwrap();
        let grads = (&y * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let (xs, ws, gs) = (vec_of(x.as_tensor()), vec_of(w.as_tensor()), vec_of(&r));
        let want_dx = vec_of(grads.get(x.as_tensor()).unwrap());
        let mut dx = vec![0f32; rows * cin];
        let (dw, db) = linear_rows_backward(&xs, cin, &ws, &gs, InputGrad::Write(&mut dx)).unwrap();
        assert_close(&dx, &want_dx, 1e-5, "dx");
        assert_eq!(linear_rows_input_grad(&gs, &ws, cin).unwrap(), dx);
        assert!(linear_rows_input_grad(&gs[1..], &ws, cin).is_err());
        assert!(linear_rows_input_grad(&gs, &ws, 0).is_err());
        assert_close(&dw, &vec_of(grads.get(w.as_tensor()).unwrap()), 1e-5, "dw");
        assert_close(&db, &vec_of(grads.get(b.as_tensor()).unwrap()), 1e-5, "db");
        // Adding onto a residual gradient.
        let mut acc = vec![1f32; rows * cin];
        linear_rows_backward(&xs, cin, &ws, &gs, InputGrad::Add(&mut acc)).unwrap();
        let shifted: Vec<f32> = want_dx.iter().map(|v| v + 1.0).collect();
        assert_close(&acc, &shifted, 1e-5, "dx + 1");

        let lw = crate::ops::random::normal_var(5, 1f32, 0.3, cout);
        let lb = crate::ops::random::normal_var(6, 0f32, 0.3, cout);
        let z = crate::ops::random::normal_var(7, 0f32, 2., (rows, cout));
        let n = layer_norm(z.as_tensor(), lw.as_tensor(), lb.as_tensor(), 1e-5).unwrap();
        let grads = (&n * &r).unwrap().sum_all().unwrap().backward().unwrap();
        let (dz, dlw, dlb) =
            layer_norm_rows_backward(&vec_of(z.as_tensor()), &vec_of(lw.as_tensor()), &gs, 1e-5)
                .unwrap();
        assert_close(&dz, &vec_of(grads.get(z.as_tensor()).unwrap()), 1e-5, "dz");
        assert_close(
            &dlw,
            &vec_of(grads.get(lw.as_tensor()).unwrap()),
            1e-5,
            "dlw",
        );
        assert_close(
            &dlb,
            &vec_of(grads.get(lb.as_tensor()).unwrap()),
            1e-5,
            "dlb",
        );
    }

    #[test]
    fn mismatched_sizes_are_errors() {
        let mut dx = vec![0f32; 5];
        let r = linear_rows_backward(
            &[0.0; 6],
            3,
            &[0.0; 6],
            &[0.0; 4],
            InputGrad::Write(&mut dx),
        );
        assert!(r.is_err());
        assert!(layer_norm_rows_backward(&[0.0; 6], &[1.0; 4], &[0.0; 6], 1e-5).is_err());
    }
}
