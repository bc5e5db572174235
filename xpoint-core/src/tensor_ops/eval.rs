//! Inference kernels on plain f32 token rows (`rows × C`, row-major), for the transformer
//! encoders' eval paths: a linear layer as one GEMM with its bias as the initial output, layer
//! norm fused with the residual add, and GELU in place. They compute what the differentiable
//! ops compute, without an autograd graph and without one thread-pool round trip per op.

use candle_core::{Layout, Storage, StorageRef, Tensor};
use rayon::prelude::*;

use super::blas::{sgemm, sgemm_new, Operand};
use super::layer_norm::forward_rows;
use crate::{Error, Result};

/// A borrowed view of a contiguous f32 CPU tensor; several can be held at once.
pub struct F32View<'a> {
    storage: StorageRef<'a>,
    start: usize,
    end: usize,
}

impl<'a> F32View<'a> {
    /// Borrows `t`'s data; errors on other devices, dtypes or non-contiguous layouts.
    pub fn new(t: &'a Tensor, what: &str) -> Result<Self> {
        let (storage, layout): (_, &Layout) = t.storage_and_layout();
        let range = layout.contiguous_offsets();
        let ok = matches!(&*storage, Storage::Cpu(c) if c.as_slice::<f32>().is_ok());
        match range {
            Some((start, end)) if ok => Ok(F32View {
                storage,
                start,
                end,
            }),
            _ => Err(Error::msg(format!(
                "{what}: needs a contiguous f32 CPU tensor, got {:?} {:?}",
                t.dtype(),
                t.dims()
            ))),
        }
    }

    /// The data.
    pub fn as_slice(&self) -> &[f32] {
        match &*self.storage {
            Storage::Cpu(c) => c
                .as_slice::<f32>()
                .map_or(&[], |s| &s[self.start..self.end]),
            _ => &[],
        }
    }
}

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
/// without `res`, in `y`'s buffer; statistics as [`super::layer_norm`].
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
    Ok(super::par_copy_map(x, chunk, |i, yc| {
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

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::tensor_ops::{gelu, gelu_in_place, layer_norm};
    use candle_core::Device;

    fn vec_of(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn kernels_match_the_tensor_ops() {
        let dev = Device::Cpu;
        let (rows, cin, cout) = (300, 24, 40);
        let x = crate::tensor_ops::seeded_normal(1, 0f32, 1., (rows, cin)).unwrap();
        let w = crate::tensor_ops::seeded_normal(2, 0f32, 0.3, (cout, cin)).unwrap();
        let b = crate::tensor_ops::seeded_normal(3, 0f32, 1., cout).unwrap();
        let want = x
            .matmul(&w.t().unwrap())
            .unwrap()
            .broadcast_add(&b)
            .unwrap();
        let (xv, wv, bv) = (vec_of(&x), vec_of(&w), vec_of(&b));
        let got = linear_rows(&xv, cin, &wv, Some(&bv)).unwrap();
        assert!(max_diff(&got, &vec_of(&want)) < 1e-4);
        let nobias = linear_rows(&xv, cin, &wv, None).unwrap();
        let want = vec_of(&x.matmul(&w.t().unwrap()).unwrap());
        assert!(max_diff(&nobias, &want) < 1e-4);
        assert!(linear_rows(&xv, cin + 1, &wv, None).is_err());
        // Into a reused buffer: the same values, and a buffer of the wrong size is an error.
        let mut buf = vec![f32::NAN; nobias.len()];
        linear_rows_into(&xv, cin, &wv, None, &mut buf).unwrap();
        assert_eq!(buf, nobias);
        assert!(linear_rows_into(&xv, cin, &wv, None, &mut buf[1..]).is_err());

        let g = crate::tensor_ops::seeded_normal(4, 1f32, 0.2, cout).unwrap();
        let res = crate::tensor_ops::seeded_normal(5, 0f32, 1., (rows, cout)).unwrap();
        let y = Tensor::from_vec(got.clone(), (rows, cout), &dev).unwrap();
        let want = (layer_norm(&y, &g, &b, 1e-5).unwrap() + &res).unwrap();
        let (gv, rv) = (vec_of(&g), vec_of(&res));
        let ln = layer_norm_rows(got.clone(), Some(&rv), &gv, &bv, 1e-5).unwrap();
        assert!(max_diff(&ln, &vec_of(&want)) < 1e-5);
        // Out of place: the same values, the input left as it was.
        assert_eq!(
            layer_norm_rows_of(&got, Some(&rv), &gv, &bv, 1e-5).unwrap(),
            ln
        );
        assert!(layer_norm_rows_of(&got, Some(&rv[1..]), &gv, &bv, 1e-5).is_err());
        assert_eq!(
            add_rows(got.clone(), &rv).unwrap(),
            vec_of(&(&y + &res).unwrap())
        );

        let mut h = got.clone();
        gelu_in_place(&mut h);
        assert_eq!(h, vec_of(&gelu(&y).unwrap()));
        assert_eq!(crate::tensor_ops::gelu_of(&got), h);
        let view = F32View::new(&y, "test").unwrap();
        assert_eq!(view.as_slice(), &got[..]);
        assert!(F32View::new(&y.t().unwrap(), "test").is_err());
    }
}
