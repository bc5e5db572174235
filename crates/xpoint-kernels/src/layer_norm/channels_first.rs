//! Kernels of the channel-first layer norm (`outer × C × inner`, normalised over `C`).
//!
//! Each (outer, channel) plane is contiguous, so the per-position reductions over `C` run on
//! blocks of positions (a plane at a time, vectorisable) and the element-wise passes on planes.

use rayon::prelude::*;

/// Positions per reduction task.
const BLOCK: usize = 1024;

/// Fills two per-position arrays (`outer × inner`) in parallel blocks: `f(o, j0, a, b)` writes
/// the positions `j0..j0 + a.len()` of outer index `o`.
fn per_position<F>(outer: usize, inner: usize, f: F) -> (Vec<f32>, Vec<f32>)
where
    F: Fn(usize, usize, &mut [f32], &mut [f32]) + Sync,
{
    let mut a = vec![0f32; outer * inner];
    let mut b = vec![0f32; outer * inner];
    let inner = inner.max(1);
    a.par_chunks_mut(inner)
        .zip(b.par_chunks_mut(inner))
        .enumerate()
        .for_each(|(o, (ar, br))| {
            ar.par_chunks_mut(BLOCK)
                .zip(br.par_chunks_mut(BLOCK))
                .enumerate()
                .for_each(|(k, (ab, bb))| f(o, k * BLOCK, ab, bb));
        });
    (a, b)
}

/// Per-position mean and `1/√(var + eps)` (f64 accumulation, two passes).
fn stats(x: &[f32], (outer, c, inner): (usize, usize, usize), eps: f64) -> (Vec<f32>, Vec<f32>) {
    per_position(outer, inner, |o, j0, mean, inv| {
        let n = mean.len();
        let plane = |ch: usize| &x[(o * c + ch) * inner + j0..][..n];
        let mut acc = vec![0f64; n];
        for ch in 0..c {
            acc.iter_mut()
                .zip(plane(ch))
                .for_each(|(a, &v)| *a += v as f64);
        }
        let m: Vec<f64> = acc.iter().map(|a| a / c as f64).collect();
        acc.iter_mut().for_each(|a| *a = 0.0);
        for ch in 0..c {
            for ((a, &v), &mj) in acc.iter_mut().zip(plane(ch)).zip(&m) {
                let d = v as f64 - mj;
                *a += d * d;
            }
        }
        for j in 0..n {
            mean[j] = m[j] as f32;
            inv[j] = (1.0 / (acc[j] / c as f64 + eps).sqrt()) as f32;
        }
    })
}

pub fn forward(x: &[f32], w: &[f32], b: &[f32], dims: (usize, usize, usize), eps: f64) -> Vec<f32> {
    let (_, c, inner) = dims;
    let (mean, inv) = stats(x, dims, eps);
    let mut y = vec![0f32; x.len()];
    y.par_chunks_mut(inner.max(1))
        .zip(x.par_chunks(inner.max(1)))
        .enumerate()
        .for_each(|(p, (yp, xp))| {
            let (o, ch) = (p / c, p % c);
            let (m, s) = (&mean[o * inner..][..inner], &inv[o * inner..][..inner]);
            for (((out, &v), &mj), &sj) in yp.iter_mut().zip(xp).zip(m).zip(s) {
                *out = (v - mj) * sj * w[ch] + b[ch];
            }
        });
    y
}

// Index loops: one index addresses several parallel arrays at different offsets.
#[allow(clippy::needless_range_loop)]
pub fn backward(
    x: &[f32],
    w: &[f32],
    g: &[f32],
    dims: (usize, usize, usize),
    eps: f64,
) -> super::Grads {
    let (outer, c, inner) = dims;
    let (mean, inv) = stats(x, dims, eps);
    // a1 = mean_c(g·w), a2 = mean_c(g·w·x̂) at every position.
    let (a1, a2) = per_position(outer, inner, |o, j0, a1, a2| {
        let n = a1.len();
        let (m, s) = (&mean[o * inner + j0..][..n], &inv[o * inner + j0..][..n]);
        let mut s1 = vec![0f64; n];
        let mut s2 = vec![0f64; n];
        for ch in 0..c {
            let off = (o * c + ch) * inner + j0;
            let (xp, gp) = (&x[off..][..n], &g[off..][..n]);
            for j in 0..n {
                let gw = gp[j] * w[ch];
                s1[j] += gw as f64;
                s2[j] += (gw * (xp[j] - m[j]) * s[j]) as f64;
            }
        }
        for j in 0..n {
            a1[j] = (s1[j] / c as f64) as f32;
            a2[j] = (s2[j] / c as f64) as f32;
        }
    });
    let mut dx = vec![0f32; x.len()];
    let plane_sums: Vec<(f64, f64)> = dx
        .par_chunks_mut(inner.max(1))
        .enumerate()
        .map(|(p, dxp)| {
            let (o, ch) = (p / c, p % c);
            let q = o * inner;
            let (m, s) = (&mean[q..q + inner], &inv[q..q + inner]);
            let (b1, b2) = (&a1[q..q + inner], &a2[q..q + inner]);
            let (xp, gp) = (&x[p * inner..][..inner], &g[p * inner..][..inner]);
            let (mut dw, mut db) = (0f64, 0f64);
            for j in 0..inner {
                let xhat = (xp[j] - m[j]) * s[j];
                dxp[j] = s[j] * (gp[j] * w[ch] - b1[j] - xhat * b2[j]);
                dw += (gp[j] * xhat) as f64;
                db += gp[j] as f64;
            }
            (dw, db)
        })
        .collect();
    let mut dw = vec![0f64; c];
    let mut db = vec![0f64; c];
    for (p, (pw, pb)) in plane_sums.into_iter().enumerate() {
        dw[p % c] += pw;
        db[p % c] += pb;
    }
    let narrow = |v: Vec<f64>| v.into_iter().map(|a| a as f32).collect();
    (dx, narrow(dw), narrow(db))
}
