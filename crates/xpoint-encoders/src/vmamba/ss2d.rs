//! SS2D, the 2-D selective-scan mixer of VMamba (VMamba, arXiv 2401.10166), forward type
//! `v05_noz` (fidelity §4.4 steps 1–7): no z-gate, no output activation, dropout 0.
//!
//! Shapes (`D` = d_inner, `N` = d_state, `R` = dt_rank, `K` = 4 directions, `L = h·w`):
//! * input / output: channel-last `B×h×w×C`;
//! * `in_proj.weight` `D×C`, `conv2d.weight` `D×1×3×3`, `x_proj_weight` `K×(R+2N)×D`,
//!   `dt_projs_weight` `K×D×R`, `dt_projs_bias` `K×D`, `A_logs` `(K·D)×N`, `Ds` `K·D`,
//!   `out_norm` LayerNorm(D), `out_proj.weight` `C×D`.
//! * inside: `u` `B×D×h×w` → cross scan `B×K×D×L` → projections `B×K×(R+2N)×L` → scan over
//!   `B×(K·D)×L` → cross merge `B×D×L`.

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{layer_norm2d, silu, Linear, ParamInit};

use super::dwconv::depthwise_conv2d;
use super::init::{dt_bias_from_uniform, Names};
use super::scan::{cross_merge, cross_scan, selective_scan};

const K: usize = 4;
const EPS: f64 = 1e-5;

/// Sizes of one SS2D.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Ss2dDims {
    /// Model width `C`.
    pub model: usize,
    /// Inner width `D`.
    pub inner: usize,
    /// State size `N`.
    pub state: usize,
    /// Rank `R` of the Δ projection.
    pub dt_rank: usize,
}

/// One SS2D layer (see the module docs).
#[derive(Debug)]
pub(crate) struct Ss2d {
    dims: Ss2dDims,
    in_proj: Linear,
    conv: Tensor,
    x_proj: Tensor,
    dt_proj: Tensor,
    dt_bias: Tensor,
    a_logs: Tensor,
    ds: Tensor,
    out_norm: (Tensor, Tensor),
    out_proj: Linear,
}

/// Applies a linear layer to the last dimension of any-rank `x`.
pub(crate) fn linear_last(lin: &Linear, x: &Tensor) -> Result<Tensor> {
    let dims = x.dims().to_vec();
    let c = dims.last().copied().unwrap_or(0);
    let y = lin.forward(&x.reshape(((), c))?)?;
    let mut out = dims;
    if let Some(last) = out.last_mut() {
        *last = y.dim(1)?;
    }
    Ok(y.reshape(out)?)
}

impl Ss2d {
    pub(crate) fn new(names: &Names, dims: Ss2dDims) -> Result<Self> {
        let Ss2dDims {
            model: c,
            inner: d,
            state: n,
            dt_rank: r,
        } = dims;
        let xb = 1.0 / (d as f64).sqrt();
        let dtb = 1.0 / (r as f64).sqrt();
        // A_logs = ln(1..N) for every channel of every direction (so A = −1, −2, …, −N).
        let a_logs = names.get_mapped("A_logs", &[K * d, n], |u| {
            (0..u.len()).map(|i| ((i % n + 1) as f32).ln()).collect()
        })?;
        Ok(Ss2d {
            dims,
            in_proj: names.pp("in_proj").linear(c, d, false)?,
            conv: {
                let b = 1.0 / 3.0; // PyTorch default for fan_in = 1·3·3
                names
                    .pp("conv2d")
                    .get("weight", &[d, 1, 3, 3], ParamInit::Uniform(-b, b))?
            },
            x_proj: names.get(
                "x_proj_weight",
                &[K, r + 2 * n, d],
                ParamInit::Uniform(-xb, xb),
            )?,
            dt_proj: names.get("dt_projs_weight", &[K, d, r], ParamInit::Uniform(-dtb, dtb))?,
            dt_bias: names.get_mapped("dt_projs_bias", &[K, d], dt_bias_from_uniform)?,
            a_logs,
            ds: names.get("Ds", &[K * d], ParamInit::Const(1.0))?,
            out_norm: names.pp("out_norm").layer_norm(d)?,
            out_proj: names.pp("out_proj").linear(d, c, false)?,
        })
    }

    /// Channel-last `B×h×w×C → B×h×w×C`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, _) = x.dims4()?;
        let Ss2dDims {
            inner: d,
            state: n,
            dt_rank: r,
            ..
        } = self.dims;
        let l = h * w;
        // Steps 1–2: projection, depthwise conv and SiLU, channel-first.
        let u = linear_last(&self.in_proj, x)?;
        let u = u.permute((0, 3, 1, 2))?.contiguous()?;
        let u = silu(&depthwise_conv2d(&u, &self.conv)?)?;
        // Step 3: the four token sequences, `B×K×D×L`.
        let xs = cross_scan(&u)?;
        // Step 4: per-direction projections (grouped 1×1 convolutions = batched matmuls).
        let z = self.x_proj.unsqueeze(0)?.broadcast_matmul(&xs)?; // B×K×(R+2N)×L
        let dts = z.narrow(2, 0, r)?.contiguous()?;
        let bs = z.narrow(2, r, n)?.contiguous()?;
        let cs = z.narrow(2, r + n, n)?.contiguous()?;
        let delta = self.dt_proj.unsqueeze(0)?.broadcast_matmul(&dts)?; // B×K×D×L
                                                                        // Step 5: the scan with A = −exp(A_logs), Δ = softplus(delta + bias).
        let a = self.a_logs.exp()?.neg()?;
        let y = selective_scan(
            &xs.reshape((b, K * d, l))?,
            &delta.reshape((b, K * d, l))?,
            &a,
            &bs,
            &cs,
            &self.ds,
            &self.dt_bias.flatten_all()?,
            true,
        )?;
        // Step 6: back to spatial order, the four directions summed: `B×D×L`.
        let y = cross_merge(&y.reshape((b, K, d, h, w))?)?;
        // Step 7: out_norm over D, then out_proj, channel-last.
        let y = layer_norm2d(&y, &self.out_norm.0, &self.out_norm.1, EPS)?;
        let y = y.transpose(1, 2)?.contiguous()?.reshape((b, h, w, d))?;
        linear_last(&self.out_proj, &y)
    }
}
