//! Window multi-head self-attention of Swin (Liu et al., "Swin Transformer: Hierarchical Vision
//! Transformer using Shifted Windows", arXiv 2103.14030) and Swin V2 (Liu et al., "Swin
//! Transformer V2: Scaling Up Capacity and Resolution", arXiv 2111.09883), fidelity §4.3.
//!
//! Shapes: windows `B'×N×C` (`B' = B·windows`, `N = w²` tokens of one `w×w` window) →
//! `B'×N×C`; per head `h` the logits are `B'×h×N×N`.
//! * v2: scaled cosine attention `(q̂·k̂ᵀ)·exp(min(τ, ln 100))` with a learnable per-head `τ`
//!   (`logit_scale`, `h×1×1`), plus `16·sigmoid` of a continuous position bias: an MLP
//!   `2 → 512 → h` (`cpb_mlp.0`, `cpb_mlp.2`) on the log-spaced relative offsets table
//!   (`(2w−1)²×2`). The qkv projection has no bias of its own; its bias is `(q_bias, 0, v_bias)`.
//! * v1: dot-product attention `q·kᵀ/√d` plus a learned relative position bias table
//!   (`relative_position_bias_table`, `(2W−1)²×h` for the configured window `W`).
//!
//! The index and offset tables are recomputed from the window size on every call (the
//! reference's `relative_position_index` and `relative_coords_table` buffers are not parameters).

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{l2_normalize, linear, linear_rows, relu, softmax, F32View, ParamInit, Scope};

use super::attn_op::WindowAttnCore;
use super::fused::{attend, Geometry, Logits};

/// The `eps` of v2's unit q and k rows (`F.normalize`'s default).
const COSINE_EPS: f32 = 1e-12;

/// Hidden width of the v2 continuous position bias MLP.
const CPB_HIDDEN: usize = 512;

/// Std of the reference's truncated-normal init for linear weights, matched by a uniform law.
pub(crate) const INIT_STD: f64 = 0.02;

/// A uniform initialiser with the reference's weight std (trunc-normal 0.02).
pub(crate) fn init_weight() -> ParamInit {
    let b = INIT_STD * 3f64.sqrt();
    ParamInit::Uniform(-b, b)
}

/// A linear layer's weight `out×in` (and bias `out`, zero) under `scope`.
pub(crate) fn linear_params(
    scope: &Scope,
    fin: usize,
    fout: usize,
    bias: bool,
) -> Result<(Tensor, Option<Tensor>)> {
    let w = scope.get("weight", &[fout, fin], init_weight())?;
    let b = if bias {
        Some(scope.get("bias", &[fout], ParamInit::Const(0.0))?)
    } else {
        None
    };
    Ok((w, b))
}

/// Relative position index of a `w×w` window into a `(2t−1)²` table (`t ≥ w`): entry
/// `i·N + j` is `(Δy + t − 1)·(2t − 1) + (Δx + t − 1)` with `Δ = pos(i) − pos(j)`.
pub(crate) fn relative_index(w: usize, t: usize) -> Vec<u32> {
    let n = w * w;
    let side = 2 * t - 1;
    let mut idx = Vec::with_capacity(n * n);
    for i in 0..n {
        let (yi, xi) = (i / w, i % w);
        for j in 0..n {
            let (yj, xj) = (j / w, j % w);
            let dy = yi + t - 1 - yj;
            let dx = xi + t - 1 - xj;
            idx.push((dy * side + dx) as u32);
        }
    }
    idx
}

/// The v2 log-spaced offsets table `(2w−1)²×2` (row-major over `(Δy, Δx)`, columns `Δy, Δx`):
/// `t = Δ/(w−1)·8`, then `sign(t)·log2(|t|+1)/log2(8)`.
pub(crate) fn relative_coords_table(w: usize) -> Vec<f32> {
    let r = w as i64 - 1;
    let norm = |d: i64| -> f32 {
        if r == 0 {
            return 0.0;
        }
        let t = d as f64 / r as f64 * 8.0;
        (t.signum() * (t.abs() + 1.0).log2() / 8f64.log2()) as f32
    };
    let mut out = Vec::with_capacity(((2 * r + 1) * (2 * r + 1) * 2) as usize);
    for dy in -r..=r {
        for dx in -r..=r {
            out.push(norm(dy));
            out.push(norm(dx));
        }
    }
    out
}

/// The v1 table's window `t`, checked to cover a `w×w` window.
fn table_window(w: usize, t: usize) -> Result<usize> {
    if w > t {
        return Err(xpoint_core::Error::msg(format!(
            "swin attention: window {w} exceeds the bias table's window {t}"
        )));
    }
    Ok(t)
}

/// How attention logits get their position information.
#[derive(Debug)]
enum PositionBias {
    /// v2: continuous position bias MLP (`2 → 512` with bias, ReLU, `512 → h` without).
    Continuous {
        fc1_w: Tensor,
        fc1_b: Tensor,
        fc2_w: Tensor,
    },
    /// v1: a learned table for windows up to `window`.
    Table { table: Tensor, window: usize },
}

/// Window attention (see the module docs).
#[derive(Debug)]
pub(crate) struct WindowAttention {
    qkv_w: Tensor,
    /// v1: the qkv bias; v2: `None` (built from `q_bias`, `v_bias`).
    qkv_b: Option<Tensor>,
    /// v2: `(q_bias, v_bias)`.
    qv_bias: Option<(Tensor, Tensor)>,
    /// v2: per-head log temperature `h×1×1`.
    logit_scale: Option<Tensor>,
    proj_w: Tensor,
    proj_b: Tensor,
    bias: PositionBias,
    heads: usize,
    dim: usize,
}

impl WindowAttention {
    /// Creates the parameters under `scope` (`…attn`); `v2` selects cosine attention.
    pub(crate) fn new(
        scope: &Scope,
        dim: usize,
        heads: usize,
        window: usize,
        v2: bool,
    ) -> Result<Self> {
        let (qkv_w, qkv_b) = linear_params(&scope.pp("qkv"), dim, 3 * dim, !v2)?;
        let (proj_w, proj_b) = linear_params(&scope.pp("proj"), dim, dim, true)?;
        let proj_b = proj_b.ok_or_else(|| xpoint_core::Error::msg("proj bias"))?;
        let (qv_bias, logit_scale, bias) = if v2 {
            let q = scope.get("q_bias", &[dim], ParamInit::Const(0.0))?;
            let v = scope.get("v_bias", &[dim], ParamInit::Const(0.0))?;
            let ls = scope.get("logit_scale", &[heads, 1, 1], ParamInit::Const(10f64.ln()))?;
            let cpb = scope.pp("cpb_mlp");
            let (fc1_w, fc1_b) = linear_params(&cpb.pp(0), 2, CPB_HIDDEN, true)?;
            let (fc2_w, _) = linear_params(&cpb.pp(2), CPB_HIDDEN, heads, false)?;
            let fc1_b = fc1_b.ok_or_else(|| xpoint_core::Error::msg("cpb bias"))?;
            let bias = PositionBias::Continuous {
                fc1_w,
                fc1_b,
                fc2_w,
            };
            (Some((q, v)), Some(ls), bias)
        } else {
            let side = 2 * window - 1;
            let table = scope.get(
                "relative_position_bias_table",
                &[side * side, heads],
                init_weight(),
            )?;
            (None, None, PositionBias::Table { table, window })
        };
        Ok(WindowAttention {
            qkv_w,
            qkv_b,
            qv_bias,
            logit_scale,
            proj_w,
            proj_b,
            bias,
            heads,
            dim,
        })
    }

    /// Number of heads.
    pub(crate) fn heads(&self) -> usize {
        self.heads
    }

    /// The per-head bias `h×N×N` for a `w×w` window.
    fn position_bias(&self, w: usize) -> Result<Tensor> {
        let n = w * w;
        let dev = self.qkv_w.device();
        let (table, t) = match &self.bias {
            PositionBias::Continuous {
                fc1_w,
                fc1_b,
                fc2_w,
            } => {
                let side = 2 * w - 1;
                let coords = Tensor::from_vec(relative_coords_table(w), (side * side, 2), dev)?;
                let hdn = relu(&linear(&coords, fc1_w, Some(fc1_b))?)?;
                let t = linear(&hdn, fc2_w, None)?;
                // 16·sigmoid, composed of differentiable ops.
                let sig = (t.neg()?.exp()? + 1.0)?.recip()?;
                ((sig * 16.0)?, w)
            }
            PositionBias::Table { table, window } => (table.clone(), table_window(w, *window)?),
        };
        let idx = Tensor::from_vec(relative_index(w, t), n * n, dev)?;
        let b = table.index_select(&idx, 0)?.reshape((n, n, self.heads))?;
        Ok(b.permute((2, 0, 1))?.contiguous()?)
    }

    /// [`Self::position_bias`] on plain data (the inference path; no candle ops, whose thread
    /// pool would compete with the GEMMs').
    fn position_bias_rows(&self, w: usize) -> Result<Vec<f32>> {
        let (n, h) = (w * w, self.heads);
        let (table, t) = match &self.bias {
            PositionBias::Continuous {
                fc1_w,
                fc1_b,
                fc2_w,
            } => {
                let (f1w, f1b) = (F32View::new(fc1_w, "cpb")?, F32View::new(fc1_b, "cpb")?);
                let f2w = F32View::new(fc2_w, "cpb")?;
                let coords = relative_coords_table(w);
                let mut hdn = linear_rows(&coords, 2, f1w.as_slice(), Some(f1b.as_slice()))?;
                hdn.iter_mut().for_each(|v| *v = v.max(0.0));
                let mut t = linear_rows(&hdn, CPB_HIDDEN, f2w.as_slice(), None)?;
                t.iter_mut()
                    .for_each(|v| *v = 1.0 / ((-*v).exp() + 1.0) * 16.0);
                (t, w)
            }
            PositionBias::Table { table, window } => {
                (table.flatten_all()?.to_vec1()?, table_window(w, *window)?)
            }
        };
        let idx = relative_index(w, t);
        let mut out = vec![0f32; h * n * n];
        for (ij, &r) in idx.iter().enumerate() {
            for head in 0..h {
                out[head * n * n + ij] = table[r as usize * h + head];
            }
        }
        Ok(out)
    }

    /// The qkv projection of tokens `x` (`T×C` → `T×3C`).
    fn qkv(&self, x: &Tensor) -> Result<Tensor> {
        linear(x, &self.qkv_w, self.qkv_bias()?.as_ref())
    }

    /// The qkv projection's bias (`3C`): v1's own, v2's `(q_bias, 0, v_bias)`.
    fn qkv_bias(&self) -> Result<Option<Tensor>> {
        Ok(match (&self.qkv_b, &self.qv_bias) {
            (Some(b), _) => Some(b.clone()),
            (None, Some((q, v))) => Some(Tensor::cat(&[q, &q.zeros_like()?, v], 0)?),
            (None, None) => None,
        })
    }

    /// The per-head logit scale `h`: v2's `exp(min(τ, ln 100))`, v1's `d^−½`.
    fn head_scale(&self) -> Result<Tensor> {
        Ok(match &self.logit_scale {
            Some(ls) => ls.minimum(100f64.ln())?.exp()?.flatten_all()?,
            None => Tensor::full(
                ((self.dim / self.heads) as f32).powf(-0.5),
                self.heads,
                self.qkv_w.device(),
            )?,
        })
    }

    /// What the whole-block training op takes of this layer for a `w×w` window besides the
    /// packed parameters: the per-head bias and logit scale as one `h·N·N + h` tensor, and the
    /// cosine `eps` (v2).
    pub(crate) fn op_inputs(&self, w: usize) -> Result<(Tensor, Option<f32>)> {
        let extras = Tensor::cat(
            &[self.position_bias(w)?.flatten_all()?, self.head_scale()?],
            0,
        )?;
        let eps = self.logit_scale.as_ref().map(|_| COSINE_EPS);
        Ok((extras, eps))
    }

    /// The inference path, with no autograd graph: attends within the `w×w` windows of the
    /// token rows `x` (`B×H×W×C` flattened, `H` and `W` multiples of `w`) cyclically shifted by
    /// `g.shift`, with the region mask when the shift is non-zero; see [`super::fused`].
    pub(crate) fn forward_rows(&self, x: &[f32], g: Geometry) -> Result<Vec<f32>> {
        let d = self.dim / self.heads;
        let bias = self.position_bias_rows(g.window)?;
        let scale: Option<Vec<f32>> = match &self.logit_scale {
            Some(ls) => {
                let ls = F32View::new(ls, "logit scale")?;
                let max = 100f32.ln();
                Some(ls.as_slice().iter().map(|v| v.min(max).exp()).collect())
            }
            None => None,
        };
        let logits = match &scale {
            Some(s) => Logits::Cosine {
                scale: s,
                eps: COSINE_EPS,
            },
            None => Logits::Dot {
                scale: (d as f64).powf(-0.5) as f32,
            },
        };
        let qkv_b: Option<Vec<f32>> = match (&self.qkv_b, &self.qv_bias) {
            (Some(b), _) => Some(F32View::new(b, "qkv bias")?.as_slice().to_vec()),
            (None, Some((q, v))) => {
                let mut b = F32View::new(q, "q bias")?.as_slice().to_vec();
                b.resize(2 * self.dim, 0.0);
                b.extend_from_slice(F32View::new(v, "v bias")?.as_slice());
                Some(b)
            }
            (None, None) => None,
        };
        let qkv_w = F32View::new(&self.qkv_w, "swin qkv weight")?;
        let qkv = linear_rows(x, self.dim, qkv_w.as_slice(), qkv_b.as_deref())?;
        let out = attend(&qkv, g, logits, &bias)?;
        let (pw, pb) = (
            F32View::new(&self.proj_w, "swin proj weight")?,
            F32View::new(&self.proj_b, "swin proj bias")?,
        );
        linear_rows(&out, self.dim, pw.as_slice(), Some(pb.as_slice()))
    }

    /// Attends within the `w×w` windows of the token grid `x` (`B×H×W×C`, `H` and `W`
    /// multiples of `g.window`) cyclically shifted by `g.shift`, with the region mask when the
    /// shift is non-zero, through the fused op of [`super::attn_op`] (f32 CPU tensors); the
    /// result is on the grid, unshifted.
    pub(crate) fn forward_grid(&self, x: &Tensor, g: Geometry) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let qkv = self
            .qkv(&x.reshape((b * h * w, c))?)?
            .reshape((b, h, w, 3 * c))?;
        let scale = self.head_scale()?;
        let op = WindowAttnCore {
            geometry: g,
            cosine_eps: self.logit_scale.as_ref().map(|_| COSINE_EPS),
        };
        let out = qkv.contiguous()?.apply_op3(
            &self.position_bias(g.window)?,
            &scale.contiguous()?,
            op,
        )?;
        Ok(linear(
            &out.reshape((b * h * w, c))?,
            &self.proj_w,
            Some(&self.proj_b),
        )?
        .reshape((b, h, w, c))?)
    }

    /// Attends within windows `x` (`B'×N×C`, `N = w²`), composed of differentiable candle ops;
    /// `mask` (`nW×N×N`, 0 or −100) separates the regions of shifted windows, `B'` being a
    /// multiple of `nW`.
    pub(crate) fn forward(&self, x: &Tensor, w: usize, mask: Option<&Tensor>) -> Result<Tensor> {
        let (bw, n, c) = x.dims3()?;
        let (h, d) = (self.heads, self.dim / self.heads);
        let qkv = self.qkv(&x.reshape((bw * n, c))?)?;
        // B'·N × 3C → 3 × B' × h × N × d.
        let qkv = qkv.reshape((bw, n, 3, h, d))?.permute((2, 0, 3, 1, 4))?;
        let q = qkv.get(0)?.contiguous()?;
        let k = qkv.get(1)?.contiguous()?;
        let v = qkv.get(2)?.contiguous()?;
        let mut attn = match &self.logit_scale {
            Some(ls) => {
                let qn = l2_normalize(&q, 3, COSINE_EPS.into())?;
                let kn = l2_normalize(&k, 3, COSINE_EPS.into())?;
                let scale = ls.minimum(100f64.ln())?.exp()?;
                qn.matmul(&kn.t()?.contiguous()?)?
                    .broadcast_mul(&scale.unsqueeze(0)?)?
            }
            None => (q * (d as f64).powf(-0.5))?.matmul(&k.t()?.contiguous()?)?,
        };
        attn = attn.broadcast_add(&self.position_bias(w)?.unsqueeze(0)?)?;
        if let Some(m) = mask {
            let nw = m.dim(0)?;
            attn = attn
                .reshape((bw / nw, nw, h, n, n))?
                .broadcast_add(&m.unsqueeze(1)?.unsqueeze(0)?)?
                .reshape((bw, h, n, n))?;
        }
        let attn = softmax(&attn, 3)?;
        let out = attn.matmul(&v)?.transpose(1, 2)?.reshape((bw * n, c))?;
        Ok(linear(&out, &self.proj_w, Some(&self.proj_b))?.reshape((bw, n, c))?)
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::Device;
    use xpoint_nn::ParamStore;

    #[test]
    fn tables_match_the_reference_buffers() {
        let Some(dir) = xpoint_core::testutil::shared_dir("tables_match_the_reference_buffers")
        else {
            return;
        };
        let path = dir.join("fixtures/encoders/swinv2_xpoint/weights.safetensors");
        let w = candle_core::safetensors::load(path, &Device::Cpu).unwrap();
        let key = "layers.0.blocks.0.attn.";
        let coords: Vec<f32> = w[&format!("{key}relative_coords_table")]
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let ours = relative_coords_table(8);
        assert_eq!(coords.len(), ours.len());
        let d = coords.iter().zip(&ours).map(|(a, b)| (a - b).abs());
        assert!(d.fold(0f32, f32::max) < 1e-6);
        let index: Vec<i64> = w[&format!("{key}relative_position_index")]
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let ours: Vec<i64> = relative_index(8, 8).into_iter().map(i64::from).collect();
        assert_eq!(index, ours);
    }

    /// The v2 attention against a scalar transcription of the paper's formulas (one window of
    /// 2×2 tokens, two heads, random parameters).
    #[test]
    fn v2_attention_matches_scalar_formula() {
        let (c, h, w) = (4usize, 2usize, 2usize);
        let n = w * w;
        let store = ParamStore::new(7);
        let att = WindowAttention::new(&store.scope("a"), c, h, w, true).unwrap();
        for (i, (name, v)) in store.trainable().unwrap().into_iter().enumerate() {
            let r = xpoint_nn::seeded_uniform(100 + i as u64, -0.7f32, 0.7, v.dims()).unwrap();
            store.set(&name, &r).unwrap();
        }
        let ls = Tensor::new(&[[[1.5f32]], [[5.0]]], &Device::Cpu).unwrap();
        store.set("a.logit_scale", &ls).unwrap();
        let get = |k: &str| -> Vec<f32> {
            let t = store.tensor(&format!("a.{k}")).unwrap().unwrap();
            t.flatten_all().unwrap().to_vec1().unwrap()
        };
        let x = xpoint_nn::seeded_uniform(2, -1f32, 1., (1, n, c)).unwrap();
        let y: Vec<f32> = att
            .forward(&x, w, None)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        let xv: Vec<f32> = x.flatten_all().unwrap().to_vec1().unwrap();
        let (qkv_w, qb, vb) = (get("qkv.weight"), get("q_bias"), get("v_bias"));
        let (f1w, f1b, f2w) = (
            get("cpb_mlp.0.weight"),
            get("cpb_mlp.0.bias"),
            get("cpb_mlp.2.weight"),
        );
        let (pw, pb) = (get("proj.weight"), get("proj.bias"));
        let d = c / h;
        // qkv[t][o] for o in 0..3C.
        let qkv: Vec<Vec<f32>> = (0..n)
            .map(|t| {
                (0..3 * c)
                    .map(|o| {
                        let b = if o < c {
                            qb[o]
                        } else if o >= 2 * c {
                            vb[o - 2 * c]
                        } else {
                            0.0
                        };
                        b + (0..c)
                            .map(|i| qkv_w[o * c + i] * xv[t * c + i])
                            .sum::<f32>()
                    })
                    .collect()
            })
            .collect();
        let coords = relative_coords_table(w);
        let side = 2 * w - 1;
        let mut out = vec![0f32; n * c];
        for head in 0..h {
            let unit = |t: usize, off: usize| -> Vec<f32> {
                let v: Vec<f32> = (0..d).map(|j| qkv[t][off + head * d + j]).collect();
                let nrm = v.iter().map(|a| a * a).sum::<f32>().sqrt().max(1e-12);
                v.iter().map(|a| a / nrm).collect()
            };
            let scale = [1.5f32, 5.0][head].min(100f32.ln()).exp();
            for i in 0..n {
                let qi = unit(i, 0);
                let mut logits = vec![0f32; n];
                for (j, l) in logits.iter_mut().enumerate() {
                    let kj = unit(j, c);
                    let cos: f32 = qi.iter().zip(&kj).map(|(a, b)| a * b).sum();
                    let dy = (i / w) as i64 - (j / w) as i64 + w as i64 - 1;
                    let dx = (i % w) as i64 - (j % w) as i64 + w as i64 - 1;
                    let row = (dy as usize) * side + dx as usize;
                    let (cy, cx) = (coords[2 * row], coords[2 * row + 1]);
                    let mut bias = 0f32;
                    for u in 0..CPB_HIDDEN {
                        let hid = (f1w[2 * u] * cy + f1w[2 * u + 1] * cx + f1b[u]).max(0.0);
                        bias += f2w[head * CPB_HIDDEN + u] * hid;
                    }
                    *l = cos * scale + 16.0 / (1.0 + (-bias).exp());
                }
                let m = logits.iter().cloned().fold(f32::MIN, f32::max);
                let e: Vec<f32> = logits.iter().map(|l| (l - m).exp()).collect();
                let s: f32 = e.iter().sum();
                for j in 0..d {
                    let v: f32 = (0..n)
                        .map(|t| e[t] / s * qkv[t][2 * c + head * d + j])
                        .sum();
                    out[i * c + head * d + j] = v;
                }
            }
        }
        for t in 0..n {
            for o in 0..c {
                let r = pb[o] + (0..c).map(|i| pw[o * c + i] * out[t * c + i]).sum::<f32>();
                assert!(
                    (r - y[t * c + o]).abs() < 1e-4,
                    "{t},{o}: {r} vs {}",
                    y[t * c + o]
                );
            }
        }
    }
}
