//! One Swin block (Liu et al., arXiv 2103.14030; v2 res-post-norm: arXiv 2111.09883, spec
//! §4.3) as a single training op with an analytic backward, so that candle's autograd
//! bookkeeping (a zeroed gradient and an add pass per op input, transposes, strided
//! reductions) stays out of the block: every layer is one GEMM or one parallel pass each way.
//!
//! Shapes: input and output `B×H×W×C` (`H`, `W` multiples of the window; padded grids take
//! the composed path); parameters packed into one vector in [`part_sizes`] order; extras the
//! per-head bias `h×N×N` followed by the logit scale `h`.
//! * v2: `x₁ = x + s₁·LN₁(Proj(WA(Qkv(x))))`, `y = x₁ + s₂·LN₂(Fc₂(GELU(Fc₁(x₁))))`.
//! * v1: `x₁ = x + s₁·Proj(WA(Qkv(LN₁(x))))`, `y = x₁ + s₂·Fc₂(GELU(Fc₁(LN₂(x₁))))`.
//!
//! `s` are stochastic depth's per-sample factors (1 without). The forward keeps the
//! intermediates the backward needs, the attention probabilities included.

use std::borrow::Cow;
use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;
use xpoint_nn::{
    add_rows, f32_slice, gelu_backward_in_place, gelu_of, layer_norm_rows_backward,
    layer_norm_rows_of, linear_rows, linear_rows_backward, linear_rows_input_grad, par_concat,
    par_copy, par_copy_map, F32View, InputGrad,
};

use super::attn_op::WindowAttnCore;
use super::block::LN_EPS;

/// The lengths of the packed parameters for width `c` and MLP width `m`, in their order: qkv
/// weight and bias, projection weight and bias, norm1 weight and bias, fc1 weight and bias, fc2
/// weight and bias, norm2 weight and bias.
fn part_sizes(c: usize, m: usize) -> [usize; 12] {
    [3 * c * c, 3 * c, c * c, c, c, c, m * c, m, c * m, c, c, c]
}

/// What the forward keeps for the backward (`rows × width` each).
struct Saved {
    qkv: Vec<f32>,
    attn: Vec<f32>,
    /// The attention probabilities, `windows × heads × N×N`.
    probs: Vec<f32>,
    /// v2: the projection output (LN₁'s input); v1: LN₁'s output (the qkv layer's input).
    pre1: Vec<f32>,
    x1: Vec<f32>,
    /// v2: the MLP output (LN₂'s input); v1: LN₂'s output (fc₁'s input).
    pre2: Vec<f32>,
    /// fc₁'s output and its GELU.
    hidden: Vec<f32>,
    act: Vec<f32>,
}

/// The block op (see the module docs).
pub(crate) struct SwinBlockOp {
    pub attn: WindowAttnCore,
    pub mlp_hidden: usize,
    pub post_norm: bool,
    /// Stochastic depth's per-sample factors of the attention and MLP branches.
    pub drop: [Option<Vec<f32>>; 2],
    saved: Mutex<Option<Saved>>,
}

fn msg(m: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(format!("swin block: {m}"))
}

fn wrap<T>(r: xpoint_core::Result<T>) -> candle_core::Result<T> {
    r.map_err(msg)
}

/// `out ← res + s_b·out` per sample of `per_sample` values (`s_b = 1` without factors).
fn add_branch(out: &mut [f32], res: &[f32], scales: Option<&[f32]>, per_sample: usize) {
    out.par_chunks_mut(per_sample.max(1))
        .zip(res.par_chunks(per_sample.max(1)))
        .enumerate()
        .for_each(|(b, (o, r))| {
            let s = scales.map_or(1.0, |s| s[b]);
            if s == 1.0 {
                o.iter_mut().zip(r).for_each(|(o, &r)| *o += r);
            } else {
                o.iter_mut().zip(r).for_each(|(o, &r)| *o = r + *o * s);
            }
        });
}

/// `g·s_b` per sample: `g` itself without factors, else a scaled copy made in one pass.
fn scale_branch<'a>(g: &'a [f32], scales: Option<&[f32]>, per_sample: usize) -> Cow<'a, [f32]> {
    const CHUNK: usize = 1 << 14;
    let Some(s) = scales else {
        return Cow::Borrowed(g);
    };
    let ps = per_sample.max(1);
    Cow::Owned(par_copy_map(g, CHUNK, |i, c| {
        // A chunk may straddle samples: scale it run by run.
        let mut start = 0;
        while start < c.len() {
            let b = (i * CHUNK + start) / ps;
            let end = ((b + 1) * ps - i * CHUNK).min(c.len());
            c[start..end].iter_mut().for_each(|v| *v *= s[b]);
            start = end;
        }
    }))
}

/// Moves `parts` into `grads` from index `at`.
fn put<const N: usize>(grads: &mut [Vec<f32>], at: usize, parts: [Vec<f32>; N]) {
    for (slot, g) in grads[at..].iter_mut().zip(parts) {
        *slot = g;
    }
}

/// The packed parameters split into their parts.
fn split<'a>(p: &'a [f32], sizes: &[usize; 12]) -> candle_core::Result<[&'a [f32]; 12]> {
    if p.len() != sizes.iter().sum::<usize>() {
        return Err(msg(format!(
            "{} packed parameters, expected {}",
            p.len(),
            sizes.iter().sum::<usize>()
        )));
    }
    let mut parts = [&p[..0]; 12];
    let mut at = 0;
    for (part, &n) in parts.iter_mut().zip(sizes) {
        *part = &p[at..at + n];
        at += n;
    }
    Ok(parts)
}

impl SwinBlockOp {
    pub(crate) fn new(
        attn: WindowAttnCore,
        mlp_hidden: usize,
        post_norm: bool,
        drop: [Option<Vec<f32>>; 2],
    ) -> Self {
        SwinBlockOp {
            attn,
            mlp_hidden,
            post_norm,
            drop,
            saved: Mutex::new(None),
        }
    }

    /// The qkv bias to use: v2 (post-norm) has no key bias, so its key part is zero whatever
    /// the packed values hold there (a pack set as a whole may have written it).
    fn qkv_bias<'a>(&self, qb: &'a [f32]) -> Cow<'a, [f32]> {
        let c = self.attn.geometry.c;
        if !self.post_norm || qb[c..2 * c].iter().all(|&v| v == 0.0) {
            return Cow::Borrowed(qb);
        }
        let mut b = qb.to_vec();
        b[c..2 * c].fill(0.0);
        Cow::Owned(b)
    }

    fn sizes(&self) -> [usize; 12] {
        part_sizes(self.attn.geometry.c, self.mlp_hidden)
    }

    /// Values per sample.
    fn per_sample(&self) -> usize {
        let g = &self.attn.geometry;
        g.h * g.w * g.c
    }

    /// The attention's bias and scale out of the extras.
    fn extras<'a>(&self, e: &'a [f32]) -> candle_core::Result<(&'a [f32], &'a [f32])> {
        let heads = self.attn.geometry.heads;
        if e.len() < heads {
            return Err(msg("extras shorter than the heads"));
        }
        Ok(e.split_at(e.len() - heads))
    }

    fn check(&self, x: &[usize]) -> candle_core::Result<()> {
        let g = &self.attn.geometry;
        if x != [g.b, g.h, g.w, g.c] {
            return Err(msg(format!(
                "input {x:?} for a {}×{}×{}×{} block",
                g.b, g.h, g.w, g.c
            )));
        }
        for d in self.drop.iter().flatten() {
            if d.len() != g.b {
                return Err(msg("drop-path factors per sample"));
            }
        }
        Ok(())
    }

    fn forward_slices(&self, x: &[f32], p: &[f32], e: &[f32]) -> candle_core::Result<Vec<f32>> {
        let [qw, qb, pw, pb, n1w, n1b, f1w, f1b, f2w, f2b, n2w, n2b] = split(p, &self.sizes())?;
        let (bias, scale) = self.extras(e)?;
        let (c, m, ps) = (self.attn.geometry.c, self.mlp_hidden, self.per_sample());
        let qb = self.qkv_bias(qb);
        let (d1, d2) = (self.drop[0].as_deref(), self.drop[1].as_deref());
        let lin =
            |v: &[f32], cin: usize, w: &[f32], b: &[f32]| wrap(linear_rows(v, cin, w, Some(b)));
        let ln = |v: &[f32], w: &[f32], b: &[f32]| wrap(layer_norm_rows_of(v, None, w, b, LN_EPS));
        let fc1_gelu = |v: &[f32]| -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
            let hidden = lin(v, c, f1w, f1b)?;
            let act = gelu_of(&hidden);
            Ok((hidden, act))
        };
        let (y, saved) = if self.post_norm {
            let qkv = lin(x, c, qw, &qb)?;
            let (attn, probs) = self.attn.forward_slices((&qkv, bias, scale), true)?;
            let pre1 = lin(&attn, c, pw, pb)?;
            let mut x1 = ln(&pre1, n1w, n1b)?;
            add_branch(&mut x1, x, d1, ps);
            let (hidden, act) = fc1_gelu(&x1)?;
            let pre2 = lin(&act, m, f2w, f2b)?;
            let mut y = ln(&pre2, n2w, n2b)?;
            add_branch(&mut y, &x1, d2, ps);
            (y, [qkv, attn, probs, pre1, x1, pre2, hidden, act])
        } else {
            let pre1 = ln(x, n1w, n1b)?;
            let qkv = lin(&pre1, c, qw, &qb)?;
            let (attn, probs) = self.attn.forward_slices((&qkv, bias, scale), true)?;
            let mut x1 = lin(&attn, c, pw, pb)?;
            add_branch(&mut x1, x, d1, ps);
            let pre2 = ln(&x1, n2w, n2b)?;
            let (hidden, act) = fc1_gelu(&pre2)?;
            let mut y = lin(&act, m, f2w, f2b)?;
            add_branch(&mut y, &x1, d2, ps);
            (y, [qkv, attn, probs, pre1, x1, pre2, hidden, act])
        };
        let [qkv, attn, probs, pre1, x1, pre2, hidden, act] = saved;
        let saved = Saved {
            qkv,
            attn,
            probs,
            pre1,
            x1,
            pre2,
            hidden,
            act,
        };
        *self.saved.lock().map_err(|_| msg("saved state poisoned"))? = Some(saved);
        Ok(y)
    }

    /// The gradients of the input, the packed parameters and the extras.
    fn backward_slices(
        &self,
        x: &[f32],
        p: &[f32],
        e: &[f32],
        gout: &[f32],
    ) -> candle_core::Result<[Vec<f32>; 3]> {
        let guard = self.saved.lock().map_err(|_| msg("saved state poisoned"))?;
        let s = guard
            .as_ref()
            .ok_or_else(|| msg("backward before forward"))?;
        let [qw, _, pw, _, n1w, _, f1w, _, f2w, _, n2w, _] = split(p, &self.sizes())?;
        let (bias, scale) = self.extras(e)?;
        let (c, m, ps) = (self.attn.geometry.c, self.mlp_hidden, self.per_sample());
        let (d1, d2) = (self.drop[0].as_deref(), self.drop[1].as_deref());
        let lin = |v: &[f32], cin: usize, w: &[f32], g: &[f32], dv: InputGrad<'_>| {
            wrap(linear_rows_backward(v, cin, w, g, dv))
        };
        let mut dx = par_copy(gout);
        let mut grads: [Vec<f32>; 12] = Default::default();
        let da = if self.post_norm {
            let dn2 = scale_branch(gout, d2, ps);
            let (dpre2, dn2w, dn2b) = wrap(layer_norm_rows_backward(&s.pre2, n2w, &dn2, LN_EPS))?;
            let (df2w, df2b) = lin(&s.act, m, f2w, &dpre2, InputGrad::Skip)?;
            let mut dact = wrap(linear_rows_input_grad(&dpre2, f2w, m))?;
            gelu_backward_in_place(&s.hidden, &s.act, &mut dact);
            let (df1w, df1b) = lin(&s.x1, c, f1w, &dact, InputGrad::Add(&mut dx))?;
            let dn1 = scale_branch(&dx, d1, ps);
            let (dpre1, dn1w, dn1b) = wrap(layer_norm_rows_backward(&s.pre1, n1w, &dn1, LN_EPS))?;
            let (dpw, dpb) = lin(&s.attn, c, pw, &dpre1, InputGrad::Skip)?;
            let da = wrap(linear_rows_input_grad(&dpre1, pw, c))?;
            put(
                &mut grads,
                2,
                [dpw, dpb, dn1w, dn1b, df1w, df1b, df2w, df2b, dn2w, dn2b],
            );
            da
        } else {
            let dy2 = scale_branch(gout, d2, ps);
            let (df2w, df2b) = lin(&s.act, m, f2w, &dy2, InputGrad::Skip)?;
            let mut dact = wrap(linear_rows_input_grad(&dy2, f2w, m))?;
            gelu_backward_in_place(&s.hidden, &s.act, &mut dact);
            let (df1w, df1b) = lin(&s.pre2, c, f1w, &dact, InputGrad::Skip)?;
            let dpre2 = wrap(linear_rows_input_grad(&dact, f1w, c))?;
            let (dx1, dn2w, dn2b) = wrap(layer_norm_rows_backward(&s.x1, n2w, &dpre2, LN_EPS))?;
            dx = wrap(add_rows(std::mem::take(&mut dx), &dx1))?;
            let dy1 = scale_branch(&dx, d1, ps);
            let (dpw, dpb) = lin(&s.attn, c, pw, &dy1, InputGrad::Skip)?;
            let da = wrap(linear_rows_input_grad(&dy1, pw, c))?;
            put(&mut grads, 2, [dpw, dpb]);
            put(&mut grads, 6, [df1w, df1b, df2w, df2b, dn2w, dn2b]);
            da
        };
        let (dqkv, dbias, dscale) =
            self.attn
                .backward_slices((&s.qkv, bias, scale), &da, Some(&s.probs))?;
        if self.post_norm {
            let (dqw, mut dqb) = lin(x, c, qw, &dqkv, InputGrad::Add(&mut dx))?;
            // v2's key bias is no parameter (see `qkv_bias`).
            dqb[c..2 * c].fill(0.0);
            put(&mut grads, 0, [dqw, dqb]);
        } else {
            let (dqw, dqb) = lin(&s.pre1, c, qw, &dqkv, InputGrad::Skip)?;
            let dpre1 = wrap(linear_rows_input_grad(&dqkv, qw, c))?;
            let (dx0, dn1w, dn1b) = wrap(layer_norm_rows_backward(x, n1w, &dpre1, LN_EPS))?;
            dx = wrap(add_rows(std::mem::take(&mut dx), &dx0))?;
            put(&mut grads, 0, [dqw, dqb]);
            put(&mut grads, 4, [dn1w, dn1b]);
        }
        let mut dextras = dbias;
        dextras.extend(dscale);
        Ok([dx, par_concat(&grads), dextras])
    }
}

fn view<'a>(t: &'a Tensor, what: &str) -> candle_core::Result<F32View<'a>> {
    F32View::new(t, what).map_err(msg)
}

impl CustomOp3 for SwinBlockOp {
    fn name(&self) -> &'static str {
        "swin-block"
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
        self.check(l1.dims())?;
        let name = self.name();
        let y = self.forward_slices(
            f32_slice(s1, l1, name)?,
            f32_slice(s2, l2, name)?,
            f32_slice(s3, l3, name)?,
        )?;
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        params: &Tensor,
        extras: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        self.check(x.dims())?;
        let (x, params, extras, grad) = (
            x.contiguous()?,
            params.contiguous()?,
            extras.contiguous()?,
            grad.contiguous()?,
        );
        let [dx, dp, de] = self.backward_slices(
            view(&x, "input")?.as_slice(),
            view(&params, "parameters")?.as_slice(),
            view(&extras, "extras")?.as_slice(),
            view(&grad, "output gradient")?.as_slice(),
        )?;
        let dev = x.device();
        Ok((
            Some(Tensor::from_vec(dx, x.shape(), dev)?),
            Some(Tensor::from_vec(dp, params.shape(), dev)?),
            Some(Tensor::from_vec(de, extras.shape(), dev)?),
        ))
    }
}
