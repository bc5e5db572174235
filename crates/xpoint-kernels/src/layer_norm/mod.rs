//! Layer-norm kernels on f32 buffers (statistics biased, as PyTorch's): over the last
//! dimension of `rows × C` token rows, and over dimension 1 of `outer × C × inner` maps
//! (VMamba's `LayerNorm2d`), each with its analytic backward. The network layer wraps them
//! in a differentiable op.

pub mod channels_first;
mod rows;

use rayon::prelude::*;

pub use rows::{backward_rows, forward_rows};

/// Rows handled by one rayon task: enough work to amortise the scheduling.
pub fn rows_per_task(c: usize) -> usize {
    (8192 / c.max(1)).max(1)
}

/// Normalises every `c`-long row of `x` with weight `w` and bias `b`.
pub fn last_forward(x: &[f32], w: &[f32], b: &[f32], c: usize, eps: f64) -> Vec<f32> {
    let mut y = x.to_vec();
    y.par_chunks_mut(c * rows_per_task(c))
        .for_each(|yc| rows::forward_rows(yc, None, (w, b), eps));
    y
}

/// The gradients of a layer norm: input, weight, bias.
pub type Grads = (Vec<f32>, Vec<f32>, Vec<f32>);

/// The gradients of [`last_forward`] for output gradient `g`.
pub fn last_backward(x: &[f32], w: &[f32], g: &[f32], c: usize, eps: f64) -> Grads {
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
