//! The inference path of Swin's (shifted-)window attention (Liu et al., arXiv 2103.14030; v2:
//! arXiv 2111.09883), spec §4.3: cyclic shift, window partition, (cosine) logits with the
//! position bias and the shift mask, softmax, `P·V` and the window reverse in one pass over
//! the qkv projection, parallel over batch × window × head. It computes what the op-by-op path
//! of [`super::attention`] computes (up to summation order) without materialising the
//! `B'×h×N×N` intermediates that dominate that path's time at inference.
//!
//! Shapes: qkv `B×H×W×3C` channel-last, each token `(q | k | v) × heads × d`; bias `h×N×N`
//! (`N = w²`); output `B×H×W×C`, each token `heads × d`.

use rayon::prelude::*;
use xpoint_core::tensor_ops::matmul_small;
use xpoint_core::Result;

/// Logit added across the regions of a shifted window (the reference's mask value).
pub(crate) const MASK: f32 = -100.0;

/// Sizes of one attention call; `H`, `W` are multiples of `window`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geometry {
    pub b: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub heads: usize,
    pub window: usize,
    pub shift: usize,
}

/// How a head's logits are formed before the bias.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Logits<'a> {
    /// v2: `(q̂·k̂ᵀ)·scale[head]` with unit rows (`x / max(‖x‖, eps)`).
    Cosine { scale: &'a [f32], eps: f32 },
    /// v1: `(q·scale)·kᵀ`.
    Dot { scale: f32 },
}

/// The shift mask's region (0, 1 or 2) of shifted-frame coordinate `i` along a side of `len`,
/// window `w`, shift `s`.
pub(crate) fn region(i: usize, len: usize, w: usize, s: usize) -> usize {
    if i < len - w {
        0
    } else if i < len - s {
        1
    } else {
        2
    }
}

/// Per-worker buffers of one window and head.
struct Scratch {
    /// Original token index of each window token.
    src: Vec<usize>,
    /// Mask region of each window token.
    ids: Vec<usize>,
    /// `N×d` each.
    q: Vec<f32>,
    v: Vec<f32>,
    /// One token's `k`.
    k: Vec<f32>,
    /// `k` transposed, `d×N`.
    kt: Vec<f32>,
    /// `N×N` logits, then probabilities.
    p: Vec<f32>,
}

impl Scratch {
    fn new(n: usize, d: usize) -> Self {
        Scratch {
            src: vec![0; n],
            ids: vec![0; n],
            q: vec![0.0; n * d],
            k: vec![0.0; d],
            v: vec![0.0; n * d],
            kt: vec![0.0; d * n],
            p: vec![0.0; n * n],
        }
    }
}

/// Scales `x` to unit length as `x / max(‖x‖, eps)`.
fn unit(x: &mut [f32], eps: f32) {
    let norm = x.iter().map(|a| a * a).sum::<f32>().max(eps * eps).sqrt();
    x.iter_mut().for_each(|a| *a /= norm);
}

/// Window attention over `qkv` (see the module docs); `bias` is `h×N×N`.
pub(crate) fn attend(
    qkv: &[f32],
    g: Geometry,
    logits: Logits<'_>,
    bias: &[f32],
) -> Result<Vec<f32>> {
    let Geometry {
        b,
        h,
        w,
        c,
        heads,
        window: ws,
        shift: s,
    } = g;
    let (n, d) = (ws * ws, c / heads);
    let (nwy, nwx) = (h / ws, w / ws);
    debug_assert_eq!(qkv.len(), b * h * w * 3 * c);
    debug_assert_eq!(bias.len(), heads * n * n);
    // Window-major result: (batch, window, head) × N × d.
    let mut win = vec![0f32; b * nwy * nwx * heads * n * d];
    win.par_chunks_mut(n * d).enumerate().try_for_each_init(
        || Scratch::new(n, d),
        |sc, (task, dst)| {
            let head = task % heads;
            let wi = task / heads;
            let (bi, wy, wx) = (wi / (nwy * nwx), wi / nwx % nwy, wi % nwx);
            for t in 0..n {
                let (iy, ix) = (wy * ws + t / ws, wx * ws + t % ws);
                // The shifted frame's position i holds the original position (i + s) mod len.
                sc.src[t] = (bi * h + (iy + s) % h) * w + (ix + s) % w;
                sc.ids[t] = if s > 0 {
                    3 * region(iy, h, ws, s) + region(ix, w, ws, s)
                } else {
                    0
                };
            }
            let (qo, ko, vo) = (head * d, c + head * d, 2 * c + head * d);
            for t in 0..n {
                let tok = &qkv[sc.src[t] * 3 * c..(sc.src[t] + 1) * 3 * c];
                let (q, k) = (&mut sc.q[t * d..(t + 1) * d], &mut sc.k);
                q.copy_from_slice(&tok[qo..qo + d]);
                k.copy_from_slice(&tok[ko..ko + d]);
                match logits {
                    Logits::Cosine { eps, .. } => {
                        unit(q, eps);
                        unit(k, eps);
                    }
                    Logits::Dot { scale } => q.iter_mut().for_each(|a| *a *= scale),
                }
                for (kk, &kv) in k.iter().enumerate() {
                    sc.kt[kk * n + t] = kv;
                }
                sc.v[t * d..(t + 1) * d].copy_from_slice(&tok[vo..vo + d]);
            }
            matmul_small(&mut sc.p, &sc.q, &sc.kt, (n, n, d))?;
            let head_scale = match logits {
                Logits::Cosine { scale, .. } => Some(scale[head]),
                Logits::Dot { .. } => None,
            };
            let head_bias = &bias[head * n * n..(head + 1) * n * n];
            for (i, (row, brow)) in
                sc.p.chunks_exact_mut(n)
                    .zip(head_bias.chunks_exact(n))
                    .enumerate()
            {
                if let Some(sc_h) = head_scale {
                    row.iter_mut().for_each(|r| *r *= sc_h);
                }
                row.iter_mut().zip(brow).for_each(|(r, &bv)| *r += bv);
                if s > 0 {
                    let id = sc.ids[i];
                    for (r, &jd) in row.iter_mut().zip(&sc.ids) {
                        if jd != id {
                            *r += MASK;
                        }
                    }
                }
                let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
                row.iter_mut().for_each(|r| *r = (*r - m).exp());
                let sum: f32 = row.iter().sum();
                // Masked logits (−100) give subnormal probabilities, which would slow the
                // product below by an order of magnitude; they are flushed to zero.
                row.iter_mut().for_each(|r| {
                    let p = *r / sum;
                    *r = if p < f32::MIN_POSITIVE { 0.0 } else { p };
                });
            }
            matmul_small(dst, &sc.p, &sc.v, (n, d, n))
        },
    )?;
    // Window reverse and the inverse shift: original position p sits at shifted position
    // (p + len − s) mod len.
    let mut out = vec![0f32; b * h * w * c];
    out.par_chunks_mut(w * c).enumerate().for_each(|(r, line)| {
        let (bi, y) = (r / h, r % h);
        let iy = (y + h - s) % h;
        let (wy, ty) = (iy / ws, iy % ws);
        for x in 0..w {
            let ix = (x + w - s) % w;
            let (wx, tx) = (ix / ws, ix % ws);
            let t = ty * ws + tx;
            let wi = (bi * nwy + wy) * nwx + wx;
            for head in 0..heads {
                let from = ((wi * heads + head) * n + t) * d;
                let to = x * c + head * d;
                line[to..to + d].copy_from_slice(&win[from..from + d]);
            }
        }
    });
    Ok(out)
}
