//! Inference kernels on plain f32 token rows (`rows × C`, row-major), for the transformer
//! encoders' eval paths and the matchers' distance products: a linear layer as one GEMM with
//! its bias as the initial output, and layer norm fused with the residual add.

use rayon::prelude::*;

use crate::blas::{sgemm, sgemm_new, Operand};
use crate::layer_norm::forward_rows;
use xpoint_core::{Error, Result};

/// `x (rows × cin) · wᵀ + b` with `w` `cout × cin` (PyTorch's `Linear` layout), parallel.
pub fn linear_rows(x: &[f32], cin: usize, w: &[f32], b: Option<&[f32]>) -> Result<Vec<f32>> {
    let rows = x.len() / cin.max(1);
    let cout = w.len() / cin.max(1);
    check_linear(x, cin, w, b, rows * cout)?;
    let Some(b) = b.filter(|_| rows > 0 && cout > 0) else {
        // The product writes every output value itself.
        let (x, w) = operands(x, w, cin);
        return sgemm_new((rows, cout, cin), x, w);
    };
    // The bias rows are the initial output, written once rather than zeroed and overwritten.
    let mut out = Vec::with_capacity(rows * cout);
    out.spare_capacity_mut()
        .par_chunks_mut(cout * 64)
        .for_each(|c| {
            c.chunks_mut(cout).for_each(|r| {
                r.iter_mut().zip(b).for_each(|(o, &v)| {
                    o.write(v);
                })
            })
        });
    // SAFETY: the loop above wrote all rows × cout values of the spare capacity.
    unsafe { out.set_len(rows * cout) };
    let (x, w) = operands(x, w, cin);
    sgemm((rows, cout, cin), x, w, &mut out, true)?;
    Ok(out)
}

/// `x` (`rows × cin`) and `wᵀ` (`w` stored `cout × cin`) as GEMM operands.
fn operands<'a>(x: &'a [f32], w: &'a [f32], cin: usize) -> (Operand<'a>, Operand<'a>) {
    (
        Operand {
            data: x,
            ld: cin,
            trans: false,
        },
        Operand {
            data: w,
            ld: cin,
            trans: true,
        },
    )
}

/// The sizes of a linear layer's input, weight, bias and output agree.
fn check_linear(x: &[f32], cin: usize, w: &[f32], b: Option<&[f32]>, out: usize) -> Result<()> {
    let cout = w.len() / cin.max(1);
    let rows = x.len() / cin.max(1);
    if cin == 0
        || x.len() != rows * cin
        || w.len() != cout * cin
        || b.is_some_and(|b| b.len() != cout)
        || out != rows * cout
    {
        return Err(Error::SizeMismatch {
            what: format!(
                "linear: input of {} values with {cin} features, weight of {}, bias of {:?}, \
                 output of {out}",
                x.len(),
                w.len(),
                b.map(<[f32]>::len),
            ),
        });
    }
    Ok(())
}

/// [`linear_rows`] into a caller's buffer of `rows × cout` values (every one is overwritten),
/// for callers that reuse one buffer across many products.
pub fn linear_rows_into(
    x: &[f32],
    cin: usize,
    w: &[f32],
    b: Option<&[f32]>,
    out: &mut [f32],
) -> Result<()> {
    let cout = w.len() / cin.max(1);
    let rows = x.len() / cin.max(1);
    check_linear(x, cin, w, b, out.len())?;
    if let Some(b) = b {
        out.par_chunks_mut(cout * 64)
            .for_each(|c| c.chunks_mut(cout).for_each(|r| r.copy_from_slice(b)));
    }
    if rows == 0 || cout == 0 {
        return Ok(());
    }
    let (x, w) = operands(x, w, cin);
    sgemm((rows, cout, cin), x, w, out, b.is_some())
}

/// `res + LayerNorm(y)·w + b` per row of `c` (Swin V2's res-post-norm), or `LayerNorm(y)·w + b`
/// without `res`, in `y`'s buffer; statistics as [`crate::layer_norm`].
pub fn layer_norm_rows(
    mut y: Vec<f32>,
    res: Option<&[f32]>,
    w: &[f32],
    b: &[f32],
    eps: f64,
) -> Result<Vec<f32>> {
    let chunk = layer_norm_chunk(y.len(), res, w, b)?;
    y.par_chunks_mut(chunk).enumerate().for_each(|(i, yc)| {
        let res = res.map(|r| &r[i * chunk..i * chunk + yc.len()]);
        forward_rows(yc, res, (w, b), eps);
    });
    Ok(y)
}

/// [`layer_norm_rows`] of `x` into a new vector, which it leaves as it is: one pass over
/// memory, where a copy and then the in-place norm would make two.
pub fn layer_norm_rows_of(
    x: &[f32],
    res: Option<&[f32]>,
    w: &[f32],
    b: &[f32],
    eps: f64,
) -> Result<Vec<f32>> {
    let chunk = layer_norm_chunk(x.len(), res, w, b)?;
    Ok(crate::par_copy_map(x, chunk, |i, yc| {
        let res = res.map(|r| &r[i * chunk..i * chunk + yc.len()]);
        forward_rows(yc, res, (w, b), eps);
    }))
}

/// Checks the sizes of a row layer norm over `len` values; returns the values per task (whole
/// rows).
fn layer_norm_chunk(len: usize, res: Option<&[f32]>, w: &[f32], b: &[f32]) -> Result<usize> {
    let c = w.len();
    if c == 0 || b.len() != c || !len.is_multiple_of(c) || res.is_some_and(|r| r.len() != len) {
        return Err(Error::SizeMismatch {
            what: format!(
                "layer norm: {len} values, weight {c}, bias {}, residual {:?}",
                b.len(),
                res.map(<[f32]>::len)
            ),
        });
    }
    Ok(c * (8192 / c).max(1))
}

pub fn add_rows(mut a: Vec<f32>, b: &[f32]) -> Result<Vec<f32>> {
    if a.len() != b.len() {
        return Err(Error::SizeMismatch {
            what: format!("add: {} and {} values", a.len(), b.len()),
        });
    }
    a.par_chunks_mut(1 << 14)
        .zip(b.par_chunks(1 << 14))
        .for_each(|(o, b)| o.iter_mut().zip(b).for_each(|(o, &v)| *o += v));
    Ok(a)
}
