//! CPU kernels of the selective scan (Mamba, arXiv 2312.00752; VMamba, arXiv 2401.10166), on
//! the inputs `u`, `delta` (`B×(K·D)×L` each) and the packed small ones, `rest` =
//! `2·B·K·N·L + (K·D)·N + 2·K·D` values (B, C, A, D, delta_bias).
//!
//! Forward: one sequential recurrence per (batch, channel) row, rows in parallel. Its
//! transcendental part (`Δ = softplus(·)`, the decays `exp(Δ·A)`) does not depend on the state,
//! so it runs first as vectorised passes over the row (`vmath`), leaving the recurrence
//! multiply-adds. Nothing is kept for the backward.
//!
//! Backward, per row, in reverse time with `dh_l = g_l·C_l + a_{l+1}·dh_{l+1}`
//! (`a_l = exp(Δ_l·A)`): `du_l = g_l·D + Σ dh_l·Δ_l·B_l`,
//! `dΔ_l = Σ dh_l·(A·a_l·h_{l−1} + B_l·u_l)`, `dA = Σ_l dh_l·Δ_l·a_l·h_{l−1}`,
//! `dB_l = Σ_d dh_l·Δ_l·u_l`, `dC_l = Σ_d g_l·h_l`, `dD = Σ g·u`, `dbias = Σ dΔ·softplus′`.
//! Memory trade-off: the states `h` and decays `a` are recomputed per row into per-task
//! scratch (`2·N·L + 2·L` floats) instead of saving `B·K·D·N·L` states in the forward; that
//! costs one more exp-bound pass (about a forward) and keeps no activations between the calls.
//! Rows of one direction are grouped in a task so that `dB`, `dC` accumulate locally.
//! Arithmetic is f32 (as PyTorch's); the long sums over `L` and batch (`dA`, `dD`, `dbias`)
//! accumulate in f64.

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::ScanDims;
use xpoint_kernels::{exp_in_place, sigmoid_in_place, softplus_in_place};
use xpoint_nn::util::{f32_slice, with_f32};

pub(super) struct SelectiveScanOp {
    pub dims: ScanDims,
    pub softplus: bool,
}

/// The unpacked inputs.
struct Views<'a> {
    u: &'a [f32],
    delta: &'a [f32],
    a: &'a [f32],
    b: &'a [f32],
    c: &'a [f32],
    skip: &'a [f32],
    bias: &'a [f32],
}

/// One row's slices: the row's own sequences and its direction's `B`, `C` (`N×L`).
struct Row<'a> {
    u: &'a [f32],
    delta: &'a [f32],
    b: &'a [f32],
    c: &'a [f32],
    a: &'a [f32],
    skip: f32,
    bias: f32,
}

impl<'a> Views<'a> {
    fn new(
        u: &'a [f32],
        delta: &'a [f32],
        rest: &'a [f32],
        s: ScanDims,
    ) -> candle_core::Result<Self> {
        let (m, bn, kd) = (
            s.batch * s.channels() * s.l,
            s.batch * s.k * s.n * s.l,
            s.channels(),
        );
        if u.len() != m || delta.len() != m || rest.len() != 2 * bn + kd * (s.n + 2) {
            return Err(candle_core::Error::Msg(format!(
                "selective_scan: inputs of {}, {}, {} values do not match {s:?}",
                u.len(),
                delta.len(),
                rest.len()
            )));
        }
        let (b, rest) = rest.split_at(bn);
        let (c, rest) = rest.split_at(bn);
        let (a, rest) = rest.split_at(kd * s.n);
        let (skip, bias) = rest.split_at(kd);
        Ok(Views {
            u,
            delta,
            a,
            b,
            c,
            skip,
            bias,
        })
    }

    /// Row `r` = `batch·K·D + k·D + d`; its direction group is `r / D` = `batch·K + k`.
    fn row(&self, r: usize, s: ScanDims) -> Row<'a> {
        let ch = r % s.channels();
        let (nl, g) = (s.n * s.l, r / s.d);
        Row {
            u: &self.u[r * s.l..][..s.l],
            delta: &self.delta[r * s.l..][..s.l],
            b: &self.b[g * nl..][..nl],
            c: &self.c[g * nl..][..nl],
            a: &self.a[ch * s.n..][..s.n],
            skip: self.skip[ch],
            bias: self.bias[ch],
        }
    }
}

impl SelectiveScanOp {
    /// `Δ` of a row into `dt`, and `exp(Δ_t·A_j)` into `decay[t·N + j]`: the transcendental
    /// part of the recurrence, in vectorised passes ahead of the sequential one.
    fn decays(&self, row: &Row, dt: &mut [f32], decay: &mut [f32]) {
        let n = self.dims.n;
        for (o, &v) in dt.iter_mut().zip(row.delta) {
            *o = v + row.bias;
        }
        if self.softplus {
            softplus_in_place(dt);
        }
        for (d, &v) in decay.chunks_exact_mut(n.max(1)).zip(dt.iter()) {
            for (o, &a) in d.iter_mut().zip(row.a) {
                *o = v * a;
            }
        }
        exp_in_place(decay);
    }

    // Index loops: `t` and `j` address several arrays with different strides.
    #[allow(clippy::needless_range_loop)]
    fn forward_row(&self, row: &Row, y: &mut [f32], sc: &mut Scratch) {
        let (n, l) = (self.dims.n, self.dims.l);
        self.decays(row, &mut sc.dt, &mut sc.a);
        let h = &mut sc.h[..n];
        h.iter_mut().for_each(|v| *v = 0.0);
        for t in 0..l {
            let dtu = sc.dt[t] * row.u[t];
            let mut acc = 0f32;
            for j in 0..n {
                h[j] = sc.a[t * n + j] * h[j] + dtu * row.b[j * l + t];
                acc += row.c[j * l + t] * h[j];
            }
            y[t] = acc + row.skip * row.u[t];
        }
    }

    /// Recomputes the row's states into `sc`, then runs the reverse recurrence: writes `du`,
    /// `ddelta`, adds into `db`, `dc` (`N×L`) and `da` (`N`), returns `(dD, dbias)`.
    #[allow(clippy::too_many_arguments, clippy::needless_range_loop)]
    fn backward_row(
        &self,
        row: &Row,
        g: &[f32],
        sc: &mut Scratch,
        du: &mut [f32],
        ddelta: &mut [f32],
        db: &mut [f32],
        dc: &mut [f32],
        da: &mut [f64],
    ) -> (f64, f64) {
        let (n, l) = (self.dims.n, self.dims.l);
        self.decays(row, &mut sc.dt, &mut sc.a);
        // softplus′ = sigmoid of the raw value.
        for (o, &v) in sc.sg.iter_mut().zip(row.delta) {
            *o = v + row.bias;
        }
        if self.softplus {
            sigmoid_in_place(&mut sc.sg);
        } else {
            sc.sg.iter_mut().for_each(|v| *v = 1.0);
        }
        let mut prev = vec![0f32; n];
        for t in 0..l {
            let dtu = sc.dt[t] * row.u[t];
            for j in 0..n {
                let h = sc.a[t * n + j] * prev[j] + dtu * row.b[j * l + t];
                sc.h[t * n + j] = h;
                prev[j] = h;
            }
        }
        let dh = &mut prev;
        dh.iter_mut().for_each(|v| *v = 0.0);
        let (mut dskip, mut dbias) = (0f64, 0f64);
        for t in (0..l).rev() {
            let (gt, ut, dt) = (g[t], row.u[t], sc.dt[t]);
            dskip += (gt * ut) as f64;
            let mut dut = gt * row.skip;
            let mut ddt = 0f32;
            for j in 0..n {
                let (bj, cj) = (row.b[j * l + t], row.c[j * l + t]);
                let (a, h) = (sc.a[t * n + j], sc.h[t * n + j]);
                let hp = if t > 0 { sc.h[(t - 1) * n + j] } else { 0.0 };
                let dhj = dh[j] + gt * cj;
                dc[j * l + t] += gt * h;
                db[j * l + t] += dhj * dt * ut;
                dut += dhj * dt * bj;
                // Through a = exp(Δ·A): ∂h/∂(Δ·A) = a·h_{l−1}.
                let dexp = dhj * a * hp;
                ddt += dexp * row.a[j] + dhj * bj * ut;
                da[j] += (dexp * dt) as f64;
                dh[j] = dhj * a;
            }
            du[t] = dut;
            let dz = ddt * sc.sg[t];
            ddelta[t] = dz;
            dbias += dz as f64;
        }
        (dskip, dbias)
    }
}

/// Per-task buffers of a row's `Δ`, decays `a` (`L×N`), states `h` (`L×N`; the forward keeps
/// only the current `N`) and, in the backward, softplus′ (`L`).
struct Scratch {
    h: Vec<f32>,
    a: Vec<f32>,
    dt: Vec<f32>,
    sg: Vec<f32>,
}

impl Scratch {
    fn new(s: ScanDims) -> Self {
        let nl = s.n * s.l;
        Scratch {
            h: vec![0.0; nl.max(s.n)],
            a: vec![0.0; nl],
            dt: vec![0.0; s.l],
            sg: vec![0.0; s.l],
        }
    }
}

/// Gradients accumulated by one task over a run of rows of one direction group.
struct Partial {
    db: Vec<f32>,
    dc: Vec<f32>,
    /// Per row: `N` values of dA, then dD, then dbias.
    per_row: Vec<f64>,
}

impl CustomOp3 for SelectiveScanOp {
    fn name(&self) -> &'static str {
        "selective-scan"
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
        let s = self.dims;
        let v = Views::new(
            f32_slice(s1, l1, self.name())?,
            f32_slice(s2, l2, self.name())?,
            f32_slice(s3, l3, self.name())?,
            s,
        )?;
        let mut y = vec![0f32; s.batch * s.channels() * s.l];
        let rows = (4096 / s.l.max(1)).max(1);
        y.par_chunks_mut(rows * s.l.max(1))
            .enumerate()
            .for_each(|(i, yc)| {
                let mut sc = Scratch::new(s);
                for (j, yr) in yc.chunks_mut(s.l.max(1)).enumerate() {
                    self.forward_row(&v.row(i * rows + j, s), yr, &mut sc);
                }
            });
        let shape = Shape::from((s.batch, s.channels(), s.l));
        Ok((CpuStorage::F32(y), shape))
    }

    fn bwd(
        &self,
        u: &Tensor,
        delta: &Tensor,
        rest: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let grad = grad.contiguous()?;
        let (du, ddelta, drest) = with_f32(u, self.name(), |u| {
            with_f32(delta, self.name(), |delta| {
                with_f32(rest, self.name(), |rest| {
                    with_f32(&grad, self.name(), |g| {
                        let v = Views::new(u, delta, rest, self.dims)?;
                        Ok::<_, candle_core::Error>(self.backward(&v, g))
                    })
                })
            })
        })?????;
        let dev = u.device();
        Ok((
            Some(Tensor::from_vec(du, u.shape(), dev)?),
            Some(Tensor::from_vec(ddelta, delta.shape(), dev)?),
            Some(Tensor::from_vec(drest, rest.shape(), dev)?),
        ))
    }
}

impl SelectiveScanOp {
    /// The gradients `(du, d delta, d(B, C, A, D, delta_bias))`.
    fn backward(&self, v: &Views, g: &[f32]) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
        let s = self.dims;
        let (l, n, kd, nl) = (s.l.max(1), s.n, s.channels(), s.n * s.l);
        let groups = s.batch * s.k;
        // Enough tasks for every thread, each still a run of rows sharing dB and dC.
        let split = (4 * rayon::current_num_threads()).div_ceil(groups.max(1));
        let rows = s.d.div_ceil(split.max(1)).max(1);
        let m = s.batch * kd * s.l;
        let (mut du, mut ddelta) = (vec![0f32; m], vec![0f32; m]);
        let partials: Vec<Vec<Partial>> = du
            .par_chunks_mut((s.d * l).max(1))
            .zip(ddelta.par_chunks_mut((s.d * l).max(1)))
            .enumerate()
            .map(|(gi, (dug, ddg))| {
                dug.par_chunks_mut(rows * l)
                    .zip(ddg.par_chunks_mut(rows * l))
                    .enumerate()
                    .map(|(ci, (duc, ddc))| {
                        let mut sc = Scratch::new(s);
                        let mut part = Partial {
                            db: vec![0.0; nl],
                            dc: vec![0.0; nl],
                            per_row: Vec::with_capacity(rows * (n + 2)),
                        };
                        for (j, (dur, ddr)) in duc.chunks_mut(l).zip(ddc.chunks_mut(l)).enumerate()
                        {
                            let r = gi * s.d + ci * rows + j;
                            let mut da = vec![0f64; n];
                            let (dskip, dbias) = self.backward_row(
                                &v.row(r, s),
                                &g[r * s.l..][..s.l],
                                &mut sc,
                                dur,
                                ddr,
                                &mut part.db,
                                &mut part.dc,
                                &mut da,
                            );
                            part.per_row.extend(da);
                            part.per_row.extend([dskip, dbias]);
                        }
                        part
                    })
                    .collect()
            })
            .collect();

        let mut drest = vec![0f32; 2 * groups * nl + kd * (n + 2)];
        let (db, rest) = drest.split_at_mut(groups * nl);
        let (dc, dp_out) = rest.split_at_mut(groups * nl);
        let mut dp = vec![0f64; kd * (n + 2)];
        for (gi, parts) in partials.iter().enumerate() {
            let (dbg, dcg) = (&mut db[gi * nl..][..nl], &mut dc[gi * nl..][..nl]);
            let mut ch = (gi % s.k) * s.d;
            for part in parts {
                dbg.iter_mut().zip(&part.db).for_each(|(o, v)| *o += v);
                dcg.iter_mut().zip(&part.dc).for_each(|(o, v)| *o += v);
                for vals in part.per_row.chunks(n + 2) {
                    for j in 0..n {
                        dp[ch * n + j] += vals[j];
                    }
                    dp[kd * n + ch] += vals[n];
                    dp[kd * (n + 1) + ch] += vals[n + 1];
                    ch += 1;
                }
            }
        }
        for (o, v) in dp_out.iter_mut().zip(dp) {
            *o = v as f32;
        }
        (du, ddelta, drest)
    }
}
