//! The backward of the window attention core (see the parent module for the formulas): per
//! window and head, the q, k, v gradients, and the bias and scale gradients summed in a fixed
//! order.

use rayon::prelude::*;
use xpoint_nn::{matmul_small, matmul_small_tn};

use super::{msg, transpose, Scratch, WindowAttnCore};

/// Window-head tasks whose bias and scale gradients one partial sum collects: enough groups
/// to spread over the workers even for the last stage (a few windows), few enough that the
/// partials stay small.
const TASKS_PER_PARTIAL: usize = 16;

impl WindowAttnCore {
    /// The backward pass on plain data: the gradients of qkv (on the grid), bias and scale for
    /// the output gradient `gout`, with the probabilities the forward kept or, without them,
    /// recomputed per window and head.
    pub(crate) fn backward_slices(
        &self,
        inputs: (&[f32], &[f32], &[f32]),
        gout: &[f32],
        probs: Option<&[f32]>,
    ) -> candle_core::Result<(Vec<f32>, Vec<f32>, Vec<f32>)> {
        let (n, d, heads) = self.check_slices(inputs)?;
        let g = &self.geometry;
        if gout.len() != g.b * g.h * g.w * g.c
            || probs.is_some_and(|p| p.len() != self.windows() * heads * n * n)
        {
            return Err(msg("gradient or probability sizes"));
        }
        let mut dbuf = vec![0f32; self.windows() * heads * n * 3 * d];
        let task_len = (n * 3 * d).max(1);
        // The bias and scale gradients summed per fixed group of tasks, then over the groups
        // in order, so that the sums do not depend on the thread schedule.
        let partials: Vec<(Vec<f32>, Vec<f64>)> = dbuf
            .par_chunks_mut(task_len * TASKS_PER_PARTIAL)
            .enumerate()
            .map(|(group, dsts)| -> candle_core::Result<_> {
                let mut db = vec![0f32; heads * n * n];
                let mut ds = vec![0f64; heads];
                let mut sc = Scratch::new(n, d);
                for (i, dst) in dsts.chunks_mut(task_len).enumerate() {
                    let task = group * TASKS_PER_PARTIAL + i;
                    let (wi, head) = (task / heads, task % heads);
                    let kept = probs.map(|p| &p[task * n * n..(task + 1) * n * n]);
                    self.head_backward(
                        &mut sc,
                        (inputs, gout, kept),
                        (wi, head),
                        (
                            dst,
                            &mut db[head * n * n..(head + 1) * n * n],
                            &mut ds[head],
                        ),
                    )?;
                }
                Ok((db, ds))
            })
            .collect::<candle_core::Result<_>>()?;
        let mut dbias = vec![0f32; heads * n * n];
        let mut dscale = vec![0f64; heads];
        for (db, ds) in &partials {
            dbias.iter_mut().zip(db).for_each(|(a, b)| *a += b);
            dscale.iter_mut().zip(ds).for_each(|(a, b)| *a += b);
        }
        let dscale = dscale.iter().map(|&v| v as f32).collect();
        Ok((self.scatter(&dbuf, 3), dbias, dscale))
    }
}

/// The inputs of the backward: qkv, bias and scale, the output gradient, and the head's kept
/// probabilities.
type BwdInputs<'a> = (
    (&'a [f32], &'a [f32], &'a [f32]),
    &'a [f32],
    Option<&'a [f32]>,
);

impl WindowAttnCore {
    /// One head of one window: writes its q, k, v gradients into `dst` (`N×3d`, each token
    /// `dq | dk | dv`) and adds its bias and scale gradients to `db` and `ds`.
    fn head_backward(
        &self,
        sc: &mut Scratch,
        (inputs, gout, kept): BwdInputs<'_>,
        (win, head): (usize, usize),
        (dst, db, ds): (&mut [f32], &mut [f32], &mut f64),
    ) -> candle_core::Result<()> {
        let (n, d, c) = (self.n(), self.d(), self.geometry.c);
        self.load(sc, inputs.0, win, head);
        let mut own = std::mem::take(&mut sc.p);
        let p = match kept {
            Some(p) => p,
            None => {
                self.softmax(sc, &mut own, (inputs.1, inputs.2), head)?;
                &own
            }
        };
        for t in 0..n {
            let at = sc.src[t] * c + head * d;
            sc.g[t * d..(t + 1) * d].copy_from_slice(&gout[at..at + d]);
        }
        // dv = Pᵀ·G, into the v columns.
        matmul_small_tn(&mut sc.o, p, &sc.g, (n, d, n)).map_err(msg)?;
        for t in 0..n {
            dst[(3 * t + 2) * d..(3 * t + 3) * d].copy_from_slice(&sc.o[t * d..(t + 1) * d]);
        }
        // dP = G·vᵀ, then the softmax backward in place: dL = P ⊙ (dP − rowsum(P ⊙ dP)).
        transpose(&mut sc.t, &sc.v, n, d);
        matmul_small(&mut sc.w, &sc.g, &sc.t, (n, n, d)).map_err(msg)?;
        for ((w, p), b) in
            sc.w.chunks_exact_mut(n)
                .zip(p.chunks_exact(n))
                .zip(db.chunks_exact_mut(n))
        {
            let r: f32 = w.iter().zip(p).map(|(w, p)| w * p).sum();
            for ((w, &p), b) in w.iter_mut().zip(p).zip(b.iter_mut()) {
                *w = p * (*w - r);
                *b += *w;
            }
        }
        sc.p = own;
        let hs = inputs.2[head];
        // dq̂ = scale·dL·k̂ and dk̂ = scale·dLᵀ·q̂, then through the unit rows; the scale's
        // gradient Σ dL ⊙ (q̂·k̂ᵀ) is Σ_t q̂_t·(dL·k̂)_t.
        matmul_small(&mut sc.o, &sc.w, &sc.k, (n, d, n)).map_err(msg)?;
        matmul_small_tn(&mut sc.o2, &sc.w, &sc.q, (n, d, n)).map_err(msg)?;
        *ds +=
            sc.o.chunks_exact(d)
                .zip(sc.q.chunks_exact(d))
                .map(|(o, q)| f64::from(o.iter().zip(q).map(|(o, q)| o * q).sum::<f32>()))
                .sum::<f64>();
        for t in 0..n {
            let rows = [
                (
                    &sc.o[t * d..(t + 1) * d],
                    &sc.q[t * d..(t + 1) * d],
                    sc.qn[t],
                    0,
                ),
                (
                    &sc.o2[t * d..(t + 1) * d],
                    &sc.k[t * d..(t + 1) * d],
                    sc.kn[t],
                    1,
                ),
            ];
            for (g, u, norm, part) in rows {
                let out = &mut dst[(3 * t + part) * d..(3 * t + part + 1) * d];
                match self.cosine_eps {
                    Some(eps) if norm > eps => {
                        let dot: f32 = g.iter().zip(u).map(|(g, u)| g * u).sum::<f32>() * hs;
                        for ((o, &g), &u) in out.iter_mut().zip(g).zip(u) {
                            *o = (g * hs - u * dot) / norm;
                        }
                    }
                    Some(eps) => out.iter_mut().zip(g).for_each(|(o, &g)| *o = g * hs / eps),
                    None => out.iter_mut().zip(g).for_each(|(o, &g)| *o = g * hs),
                }
            }
        }
        Ok(())
    }
}
