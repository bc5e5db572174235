//! The selective scan (S6) of Mamba (arXiv 2312.00752) in the four-direction form of VMamba's
//! SS2D (arXiv 2401.10166), with forward and backward CPU kernels, and the cross scan / merge
//! that turn a feature map into the four token sequences and back.
//!
//! Shapes (channel index `k·D + d` for direction `k`, channel `d`):
//! * `u`, `delta`: `B×(K·D)×L` (`delta` raw, before the bias and the softplus);
//! * `a`: `(K·D)×N` (already `−exp(A_log)`); `b`, `c`: `B×K×N×L`, shared by the `D` channels
//!   of a direction; `d`, `delta_bias`: `K·D`;
//! * output `y`: `B×(K·D)×L`, with `Δ = softplus(delta + delta_bias)`,
//!   `h_l = exp(Δ_l·A)⊙h_{l−1} + Δ_l·B_l·u_l` (`h_0 = 0`, `h ∈ ℝᴺ`), `y_l = C_l·h_l + D·u_l`.
//!
//! candle's custom ops take at most three tensors: `u` and `delta` (the large ones) go in as
//! they are, and the five small ones are packed with a differentiable `cat` into
//! `(B, C, A, D, delta_bias)`, whose packed gradient candle's autograd unpacks.

mod cpu;
mod cross;
mod cross_op;
mod reference;
#[cfg(test)]
mod tests;

use candle_core::Tensor;

pub use cross::{cross_merge, cross_merge_channel_last, cross_scan, cross_scan_channel_last};
pub use reference::selective_scan_reference;

use xpoint_core::{Error, Result};
use xpoint_nn::util::is_cpu_f32;

/// Sizes of one scan: batch, directions `K`, channels per direction `D`, state `N`, length `L`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) struct ScanDims {
    pub batch: usize,
    pub k: usize,
    pub d: usize,
    pub n: usize,
    pub l: usize,
}

impl ScanDims {
    fn channels(&self) -> usize {
        self.k * self.d
    }
}

fn mismatch(what: &str, t: &Tensor, want: &[usize]) -> Error {
    Error::SizeMismatch {
        what: format!(
            "selective_scan: {what} is {:?}, expected {want:?}",
            t.dims()
        ),
    }
}

/// Validates the seven shapes against each other and returns the sizes.
pub(crate) fn check_shapes(ts: [&Tensor; 7]) -> Result<ScanDims> {
    let [u, delta, a, b, c, d, bias] = ts;
    let &[batch, kd, l] = u.dims() else {
        return Err(mismatch("u", u, &[0, 0, 0]));
    };
    let &[_, k, n, _] = b.dims() else {
        return Err(mismatch("B", b, &[batch, 0, 0, l]));
    };
    if k == 0 || kd % k != 0 {
        return Err(Error::SizeMismatch {
            what: format!("selective_scan: {kd} channels do not split into {k} directions"),
        });
    }
    let dims = ScanDims {
        batch,
        k,
        d: kd / k,
        n,
        l,
    };
    for (t, what, want) in [
        (delta, "delta", vec![batch, kd, l]),
        (a, "A", vec![kd, n]),
        (b, "B", vec![batch, k, n, l]),
        (c, "C", vec![batch, k, n, l]),
        (d, "D", vec![kd]),
        (bias, "delta_bias", vec![kd]),
    ] {
        if t.dims() != want.as_slice() {
            return Err(mismatch(what, t, &want));
        }
    }
    Ok(dims)
}

/// The selective scan `y` (`B×(K·D)×L`) of the module docs, differentiable with respect to
/// all seven inputs through candle's autograd. With `delta_softplus` false, `Δ` is
/// `delta + delta_bias` itself. f32 CPU tensors run the custom kernels (parallel over batch ×
/// channel); other dtypes or devices fall back to [`selective_scan_reference`] (slow: a loop
/// over `L`).
#[allow(clippy::too_many_arguments)]
pub fn selective_scan(
    u: &Tensor,
    delta: &Tensor,
    a: &Tensor,
    b: &Tensor,
    c: &Tensor,
    d: &Tensor,
    delta_bias: &Tensor,
    delta_softplus: bool,
) -> Result<Tensor> {
    let all = [u, delta, a, b, c, d, delta_bias];
    let dims = check_shapes(all)?;
    if !all.iter().all(|t| is_cpu_f32(t)) {
        return selective_scan_reference(u, delta, a, b, c, d, delta_bias, delta_softplus);
    }
    let rest = Tensor::cat(
        &[
            &b.flatten_all()?,
            &c.flatten_all()?,
            &a.flatten_all()?,
            d,
            delta_bias,
        ],
        0,
    )?;
    let op = cpu::SelectiveScanOp {
        dims,
        softplus: delta_softplus,
    };
    Ok(u.contiguous()?.apply_op3(&delta.contiguous()?, &rest, op)?)
}
