//! The training path's (shifted-)window attention core of Swin (Liu et al., arXiv 2103.14030;
//! v2: arXiv 2111.09883), fidelity §4.3, as one custom op with an analytic backward: per window
//! and head, `softmax(scale·(q̂·k̂ᵀ) + bias + mask)·v`, where v2 takes unit rows
//! (`x / max(‖x‖, eps)`) and v1 the raw ones. The cyclic shift and the window partition are
//! index arithmetic on the token grid and the region mask is evaluated from the token
//! positions, so that the rolls, partition and reverse copies of the composed form (and their
//! backward passes) disappear with its half a dozen `B'×h×N×N` intermediates. The whole-block
//! training op keeps the probabilities `P` for the backward; this op, which the padded grids
//! take, recomputes them per window, so that nothing of size `N×N` outlives one window.
//!
//! Shapes: qkv `B×H×W×3C` channel-last on the (padded) grid, each token `(q | k | v) × heads ×
//! d`; bias `h×N×N` (`N = w²`); scale `h`; output `B×H×W×C`, each token `heads × d`.
//!
//! Backward, with `P` the probabilities and `G` the output gradient of a head: `dv = Pᵀ·G`,
//! `dL = P ⊙ (G·vᵀ − rowsum(P ⊙ G·vᵀ))`, `dbias = Σ_windows dL`, `dscale = Σ dL ⊙ (q̂·k̂ᵀ) =
//! Σ_t q̂_t·(dL·k̂)_t`, `dq̂ = scale·dL·k̂`, `dk̂ = scale·dLᵀ·q̂`, and through the unit rows
//! `dq = (dq̂ − q̂·(q̂·dq̂)) / ‖q‖` (`dq̂ / eps` where the norm is clamped).

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;
use xpoint_nn::{exp_shifted_sum, f32_slice, matmul_small, F32View};

use super::fused::{region, Geometry, MASK};

mod backward;

/// The op: the grid geometry (shift included) and the logit form.
pub(crate) struct WindowAttnCore {
    pub geometry: Geometry,
    /// Unit q and k rows with this `eps` (v2); raw rows when `None` (v1).
    pub cosine_eps: Option<f32>,
}

fn msg(m: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(format!("swin window attention: {m}"))
}

/// Per-worker buffers of one window and head.
struct Scratch {
    /// Grid index of each window token, and its mask region.
    src: Vec<usize>,
    ids: Vec<usize>,
    /// `N×d`: unit (v2) or raw (v1) q and k, v, and the output gradient.
    q: Vec<f32>,
    k: Vec<f32>,
    v: Vec<f32>,
    g: Vec<f32>,
    /// Norms of the q and k rows before clamping (v2).
    qn: Vec<f32>,
    kn: Vec<f32>,
    /// `d×N` transposes.
    t: Vec<f32>,
    /// `N×N`: `P` (where it is not kept), and the gradients.
    p: Vec<f32>,
    w: Vec<f32>,
    /// `N×d` products.
    o: Vec<f32>,
    o2: Vec<f32>,
}

impl Scratch {
    fn new(n: usize, d: usize) -> Self {
        let z = |len| vec![0f32; len];
        Scratch {
            src: vec![0; n],
            ids: vec![0; n],
            q: z(n * d),
            k: z(n * d),
            v: z(n * d),
            g: z(n * d),
            qn: z(n),
            kn: z(n),
            t: z(n * d),
            p: z(n * n),
            w: z(n * n),
            o: z(n * d),
            o2: z(n * d),
        }
    }
}

/// Transposes `src` (`rows×cols`) into `dst` (`cols×rows`).
fn transpose(dst: &mut [f32], src: &[f32], rows: usize, cols: usize) {
    for (r, row) in src.chunks_exact(cols).enumerate() {
        for (c, &v) in row.iter().enumerate() {
            dst[c * rows + r] = v;
        }
    }
}

/// Scales `x` to unit length as `x / max(‖x‖, eps)`; returns `‖x‖`.
fn unit(x: &mut [f32], eps: f32) -> f32 {
    let norm = x.iter().map(|a| a * a).sum::<f32>().sqrt();
    let r = norm.max(eps);
    x.iter_mut().for_each(|a| *a /= r);
    norm
}

impl WindowAttnCore {
    fn n(&self) -> usize {
        self.geometry.window * self.geometry.window
    }

    fn d(&self) -> usize {
        self.geometry.c / self.geometry.heads
    }

    fn windows(&self) -> usize {
        let g = &self.geometry;
        g.b * (g.h / g.window) * (g.w / g.window)
    }

    fn check_geometry(&self) -> candle_core::Result<()> {
        let g = &self.geometry;
        let grid_ok = g.window > 0 && g.h.is_multiple_of(g.window) && g.w.is_multiple_of(g.window);
        if !grid_ok || g.heads == 0 || !g.c.is_multiple_of(g.heads) || g.shift >= g.window.max(1) {
            return Err(msg(format!("bad geometry {g:?}")));
        }
        Ok(())
    }

    fn check(&self, qkv: &[usize], bias: &[usize], scale: &[usize]) -> candle_core::Result<()> {
        self.check_geometry()?;
        let (g, n) = (&self.geometry, self.n());
        if qkv != [g.b, g.h, g.w, 3 * g.c] {
            return Err(msg(format!("qkv {qkv:?} for geometry {g:?}")));
        }
        if bias != [g.heads, n, n] || scale.iter().product::<usize>() != g.heads {
            return Err(msg(format!(
                "bias {bias:?} and scale {scale:?} for {} heads of {n} tokens",
                g.heads
            )));
        }
        Ok(())
    }

    /// Grid index of token `t` of window `win`, and its mask region: the shifted frame's
    /// position `i` holds the grid position `(i + s) mod len`.
    fn locate(&self, win: usize, t: usize) -> (usize, usize) {
        let Geometry {
            h,
            w,
            window: ws,
            shift: s,
            ..
        } = self.geometry;
        let (nwy, nwx) = (h / ws, w / ws);
        let (bi, wy, wx) = (win / (nwy * nwx), win / nwx % nwy, win % nwx);
        let (iy, ix) = (wy * ws + t / ws, wx * ws + t % ws);
        let src = (bi * h + (iy + s) % h) * w + (ix + s) % w;
        let id = if s > 0 {
            3 * region(iy, h, ws, s) + region(ix, w, ws, s)
        } else {
            0
        };
        (src, id)
    }

    /// Loads head `head` of window `win` into the scratch: its tokens' grid positions and mask
    /// regions, q and k (unit rows with their norms for v2) and v.
    fn load(&self, sc: &mut Scratch, qkv: &[f32], win: usize, head: usize) {
        let (n, d, c) = (self.n(), self.d(), self.geometry.c);
        for t in 0..n {
            (sc.src[t], sc.ids[t]) = self.locate(win, t);
            let tok = &qkv[sc.src[t] * 3 * c..(sc.src[t] + 1) * 3 * c];
            let (q, k) = (&mut sc.q[t * d..(t + 1) * d], &mut sc.k[t * d..(t + 1) * d]);
            q.copy_from_slice(&tok[head * d..(head + 1) * d]);
            k.copy_from_slice(&tok[c + head * d..c + (head + 1) * d]);
            if let Some(eps) = self.cosine_eps {
                sc.qn[t] = unit(q, eps);
                sc.kn[t] = unit(k, eps);
            }
            sc.v[t * d..(t + 1) * d]
                .copy_from_slice(&tok[2 * c + head * d..2 * c + (head + 1) * d]);
        }
    }

    /// The probabilities `P` (`N×N`) of the loaded head into `p`.
    fn softmax(
        &self,
        sc: &mut Scratch,
        p: &mut [f32],
        (bias, scale): (&[f32], &[f32]),
        head: usize,
    ) -> candle_core::Result<()> {
        let (n, d) = (self.n(), self.d());
        transpose(&mut sc.t, &sc.k, n, d);
        matmul_small(p, &sc.q, &sc.t, (n, n, d)).map_err(msg)?;
        let hs = scale[head];
        let hb = &bias[head * n * n..(head + 1) * n * n];
        for (i, (row, b)) in p.chunks_exact_mut(n).zip(hb.chunks_exact(n)).enumerate() {
            for (p, &b) in row.iter_mut().zip(b) {
                *p = *p * hs + b;
            }
            if self.geometry.shift > 0 {
                let id = sc.ids[i];
                for (p, &jd) in row.iter_mut().zip(&sc.ids) {
                    if jd != id {
                        *p += MASK;
                    }
                }
            }
            let max = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let inv = 1.0 / exp_shifted_sum(row, max);
            // Masked logits give subnormal probabilities, which would slow the products by an
            // order of magnitude; they are flushed to zero (as the inference path does).
            row.iter_mut().for_each(|p| {
                let v = *p * inv;
                *p = if v < f32::MIN_POSITIVE { 0.0 } else { v };
            });
        }
        Ok(())
    }

    /// Moves per-(window, head) rows (`windows × heads × N × parts·d`, each token's `parts`
    /// blocks of `d`) to their grid positions (`parts·C` channels: part-major, then head).
    fn scatter(&self, buf: &[f32], parts: usize) -> Vec<f32> {
        let Geometry {
            h,
            w,
            c,
            heads,
            window: ws,
            shift: s,
            ..
        } = self.geometry;
        let (n, d) = (self.n(), self.d());
        let mut out = vec![0f32; buf.len()];
        out.par_chunks_mut((w * parts * c).max(1))
            .enumerate()
            .for_each(|(r, line)| {
                let (bi, y) = (r / h, r % h);
                let iy = (y + h - s) % h;
                for x in 0..w {
                    let ix = (x + w - s) % w;
                    let win = (bi * (h / ws) + iy / ws) * (w / ws) + ix / ws;
                    let t = (iy % ws) * ws + ix % ws;
                    for head in 0..heads {
                        let from = ((win * heads + head) * n + t) * parts * d;
                        for part in 0..parts {
                            let to = (x * parts + part) * c + head * d;
                            line[to..to + d]
                                .copy_from_slice(&buf[from + part * d..from + (part + 1) * d]);
                        }
                    }
                }
            });
        out
    }

    /// Checks the geometry and the lengths of qkv, bias and scale; returns `(N, d, heads)`.
    fn check_slices(
        &self,
        (qkv, bias, scale): (&[f32], &[f32], &[f32]),
    ) -> candle_core::Result<(usize, usize, usize)> {
        self.check_geometry()?;
        let (n, d, heads) = (self.n(), self.d(), self.geometry.heads);
        let g = &self.geometry;
        if qkv.len() != g.b * g.h * g.w * 3 * g.c
            || bias.len() != heads * n * n
            || scale.len() != heads
        {
            return Err(msg("input sizes"));
        }
        Ok((n, d, heads))
    }

    /// The forward pass on plain data: qkv on the grid, bias `h×N×N`, scale `h`; the output on
    /// the grid, and with `keep` the probabilities (`windows × heads × N×N`) for
    /// [`Self::backward_slices`]. Shared by the inference path, which builds no autograd graph.
    pub(crate) fn forward_slices(
        &self,
        inputs: (&[f32], &[f32], &[f32]),
        keep: bool,
    ) -> candle_core::Result<(Vec<f32>, Vec<f32>)> {
        let (n, d, heads) = self.check_slices(inputs)?;
        let tasks = self.windows() * heads;
        let mut buf = vec![0f32; tasks * n * d];
        let mut probs = vec![0f32; if keep { tasks * n * n } else { 0 }];
        let mut kept: Vec<Option<&mut [f32]>> = if keep {
            probs.chunks_mut((n * n).max(1)).map(Some).collect()
        } else {
            (0..tasks).map(|_| None).collect()
        };
        buf.par_chunks_mut((n * d).max(1))
            .zip(kept.par_iter_mut())
            .enumerate()
            .try_for_each_init(
                || Scratch::new(n, d),
                |sc, (task, (dst, kept))| -> candle_core::Result<()> {
                    self.load(sc, inputs.0, task / heads, task % heads);
                    let mut own = std::mem::take(&mut sc.p);
                    let p = kept.as_deref_mut().unwrap_or(&mut own[..]);
                    self.softmax(sc, p, (inputs.1, inputs.2), task % heads)?;
                    matmul_small(dst, p, &sc.v, (n, d, n)).map_err(msg)?;
                    sc.p = own;
                    Ok(())
                },
            )?;
        drop(kept);
        Ok((self.scatter(&buf, 1), probs))
    }
}

/// The contiguous f32 data of a tensor, with the op's error type.
fn view<'a>(t: &'a Tensor, what: &str) -> candle_core::Result<F32View<'a>> {
    F32View::new(t, what).map_err(msg)
}

impl CustomOp3 for WindowAttnCore {
    fn name(&self) -> &'static str {
        "swin-window-attention"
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
        self.check(l1.dims(), l2.dims(), l3.dims())?;
        let name = self.name();
        let inputs = (
            f32_slice(s1, l1, name)?,
            f32_slice(s2, l2, name)?,
            f32_slice(s3, l3, name)?,
        );
        let Geometry { b, h, w, c, .. } = self.geometry;
        Ok((
            CpuStorage::F32(self.forward_slices(inputs, false)?.0),
            Shape::from((b, h, w, c)),
        ))
    }

    fn bwd(
        &self,
        qkv_t: &Tensor,
        bias_t: &Tensor,
        scale_t: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        self.check(qkv_t.dims(), bias_t.dims(), scale_t.dims())?;
        let (n, heads) = (self.n(), self.geometry.heads);
        let (qkv_t, bias_t, scale_t) = (
            qkv_t.contiguous()?,
            bias_t.contiguous()?,
            scale_t.contiguous()?,
        );
        let grad = grad.contiguous()?;
        let (qkv_v, bias_v, scale_v) = (
            view(&qkv_t, "qkv")?,
            view(&bias_t, "bias")?,
            view(&scale_t, "scale")?,
        );
        let grad_v = view(&grad, "output gradient")?;
        let inputs = (qkv_v.as_slice(), bias_v.as_slice(), scale_v.as_slice());
        let (dqkv, dbias, dscale) = self.backward_slices(inputs, grad_v.as_slice(), None)?;
        let dev = qkv_t.device();
        Ok((
            Some(Tensor::from_vec(dqkv, qkv_t.shape(), dev)?),
            Some(Tensor::from_vec(dbias, (heads, n, n), dev)?),
            Some(Tensor::from_vec(dscale, scale_t.shape(), dev)?),
        ))
    }
}
