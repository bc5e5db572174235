//! The (shifted-)window transformer block of Swin (arXiv 2103.14030) and Swin V2 (arXiv
//! 2111.09883), fidelity §4.3.
//!
//! Shapes: `B×H×W×C → B×H×W×C` (channel-last tokens).
//! * v2 (res-post-norm): `x ← x + DropPath(LN1(WA(x)))`, `x ← x + DropPath(LN2(MLP(x)))`.
//! * v1 (pre-norm): `x ← x + DropPath(WA(LN1(x)))`, `x ← x + DropPath(MLP(LN2(x)))`.
//!
//! `WA`: zero-pad bottom/right to a multiple of the window (the original Swin's padding; the
//! reference SwinV2 needs no padding at its sizes), cyclic shift by `−s` on odd blocks,
//! partition into `w×w` windows, attention with the 9-region mask (−100 across regions), and
//! back. When `min(H, W) ≤ window` the window shrinks to `min(H, W)` and nothing shifts.

use std::sync::Mutex;

use candle_core::{DType, Device, Tensor};
use rand_chacha::ChaCha8Rng;
use xpoint_core::Result;
use xpoint_nn::{
    add_rows, drop_path, drop_path_scales, gelu, gelu_in_place, layer_norm, layer_norm_rows,
    linear, linear_rows, F32View, PackPart, ParamInit, Scope,
};

use super::attention::{linear_params, WindowAttention};
use super::attn_op::WindowAttnCore;
use super::block_op::SwinBlockOp;
use super::fused::{region, Geometry, MASK};

/// LayerNorm epsilon of the reference.
pub(crate) const LN_EPS: f64 = 1e-5;

/// LayerNorm weight and bias (`C`) under `scope`, initialised to `(init_w, 0)`.
pub(crate) fn norm_params(scope: &Scope, c: usize, init_w: f64) -> Result<(Tensor, Tensor)> {
    Ok((
        scope.get("weight", &[c], ParamInit::Const(init_w))?,
        scope.get("bias", &[c], ParamInit::Const(0.0))?,
    ))
}

/// Packs the block's parameters under `scope` in the training op's order
/// ([`SwinBlockOp`]'s): qkv weight and bias (v2: `q_bias`, the key part, which has no
/// parameter and stays zero, and `v_bias`), projection, norm1, fc1, fc2 and norm2, weight then
/// bias each.
fn pack(scope: &Scope, s: &BlockSpec) -> Result<Tensor> {
    let (c, m) = (s.dim, s.mlp_hidden);
    let (qkv_w, sq, fc1_w, fc2_w) = ([3 * c, c], [c, c], [m, c], [c, m]);
    let (vc, v3c, vm) = ([c], [3 * c], [m]);
    let mut parts = vec![PackPart::Param("attn.qkv.weight", &qkv_w)];
    if s.v2 {
        parts.extend([
            PackPart::Param("attn.q_bias", &vc),
            PackPart::Zeros(c),
            PackPart::Param("attn.v_bias", &vc),
        ]);
    } else {
        parts.push(PackPart::Param("attn.qkv.bias", &v3c));
    }
    parts.extend([
        PackPart::Param("attn.proj.weight", &sq),
        PackPart::Param("attn.proj.bias", &vc),
        PackPart::Param("norm1.weight", &vc),
        PackPart::Param("norm1.bias", &vc),
        PackPart::Param("mlp.fc1.weight", &fc1_w),
        PackPart::Param("mlp.fc1.bias", &vm),
        PackPart::Param("mlp.fc2.weight", &fc2_w),
        PackPart::Param("mlp.fc2.bias", &vc),
        PackPart::Param("norm2.weight", &vc),
        PackPart::Param("norm2.bias", &vc),
    ]);
    scope.pack("packed", &parts)
}

/// The shifted-window mask `nW×N×N` for a padded `hp×wp` grid, window `w`, shift `s`.
fn window_mask(hp: usize, wp: usize, w: usize, s: usize) -> Result<Tensor> {
    let (nh, nw) = (hp / w, wp / w);
    let n = w * w;
    let mut out = Vec::with_capacity(nh * nw * n * n);
    let mut ids = vec![0usize; n];
    for wy in 0..nh {
        for wx in 0..nw {
            for (t, id) in ids.iter_mut().enumerate() {
                let (y, x) = (wy * w + t / w, wx * w + t % w);
                *id = 3 * region(y, hp, w, s) + region(x, wp, w, s);
            }
            for a in &ids {
                out.extend(ids.iter().map(|b| if a == b { 0.0 } else { MASK }));
            }
        }
    }
    Ok(Tensor::from_vec(out, (nh * nw, n, n), &Device::Cpu)?)
}

/// `B×Hp×Wp×C → (B·nW)×w²×C`.
fn partition(x: &Tensor, w: usize) -> Result<Tensor> {
    let (b, hp, wp, c) = x.dims4()?;
    Ok(x.reshape(vec![b, hp / w, w, wp / w, w, c])?
        .permute(vec![0, 1, 3, 2, 4, 5])?
        .contiguous()?
        .reshape((b * (hp / w) * (wp / w), w * w, c))?)
}

/// Inverse of [`partition`].
fn reverse(x: &Tensor, w: usize, b: usize, hp: usize, wp: usize) -> Result<Tensor> {
    let c = x.dim(2)?;
    Ok(x.reshape(vec![b, hp / w, wp / w, w, w, c])?
        .permute(vec![0, 1, 3, 2, 4, 5])?
        .contiguous()?
        .reshape((b, hp, wp, c))?)
}

/// Borrows a block tensor's data.
fn view(t: &Tensor) -> Result<F32View<'_>> {
    F32View::new(t, "swin block")
}

/// A shifted-window mask keyed by `(Hp, Wp, w, s)`.
type MaskCache = Mutex<Option<((usize, usize, usize, usize), Tensor)>>;

/// One Swin block (see the module docs).
#[derive(Debug)]
pub(crate) struct SwinBlock {
    norm1: (Tensor, Tensor),
    attn: WindowAttention,
    norm2: (Tensor, Tensor),
    fc1: (Tensor, Option<Tensor>),
    fc2: (Tensor, Option<Tensor>),
    /// Every parameter above but the attention's position bias and logit scale, in the
    /// training op's order; the fields are views of it.
    packed: Tensor,
    post_norm: bool,
    window: usize,
    shifted: bool,
    drop_path: f64,
    /// The last mask built, keyed by `(Hp, Wp, w, s)`.
    mask_cache: MaskCache,
}

/// Sizes of one block.
#[derive(Clone, Copy, Debug)]
pub(crate) struct BlockSpec {
    pub dim: usize,
    pub heads: usize,
    pub window: usize,
    pub mlp_hidden: usize,
    /// Odd blocks use shifted windows.
    pub shifted: bool,
    pub drop_path: f64,
    pub v2: bool,
}

impl SwinBlock {
    /// Creates the parameters under `scope` (`layers.i.blocks.j`).
    pub(crate) fn new(scope: &Scope, s: BlockSpec) -> Result<Self> {
        // Declared first, initialised by the calls below in their usual order.
        let packed = pack(scope, &s)?;
        // v2's res-post-norm init zeroes the block norms (fidelity §4.3).
        let nw = if s.v2 { 0.0 } else { 1.0 };
        let attn = WindowAttention::new(&scope.pp("attn"), s.dim, s.heads, s.window, s.v2)?;
        let mlp = scope.pp("mlp");
        Ok(SwinBlock {
            norm1: norm_params(&scope.pp("norm1"), s.dim, nw)?,
            attn,
            norm2: norm_params(&scope.pp("norm2"), s.dim, nw)?,
            fc1: linear_params(&mlp.pp("fc1"), s.dim, s.mlp_hidden, true)?,
            fc2: linear_params(&mlp.pp("fc2"), s.mlp_hidden, s.dim, true)?,
            packed,
            post_norm: s.v2,
            window: s.window,
            shifted: s.shifted,
            drop_path: s.drop_path,
            mask_cache: Mutex::new(None),
        })
    }

    fn mask(&self, key: (usize, usize, usize, usize)) -> Result<Tensor> {
        let mut cache = self
            .mask_cache
            .lock()
            .map_err(|_| xpoint_core::Error::msg("swin mask cache poisoned"))?;
        if let Some((k, m)) = cache.as_ref() {
            if *k == key {
                return Ok(m.clone());
            }
        }
        let m = window_mask(key.0, key.1, key.2, key.3)?;
        *cache = Some((key, m.clone()));
        Ok(m)
    }

    /// Window size and shift for a `h×w` grid.
    fn window_shift(&self, h: usize, w: usize) -> (usize, usize) {
        if h.min(w) <= self.window {
            (h.min(w), 0)
        } else {
            (self.window, if self.shifted { self.window / 2 } else { 0 })
        }
    }

    /// Window attention over `x` (`B×H×W×C`), padding, shifting and masking as needed:
    /// f32 CPU tensors through the fused op, others through candle ops.
    fn window_attention(&self, x: &Tensor) -> Result<Tensor> {
        if x.dtype() == DType::F32 && x.device().is_cpu() {
            self.window_attention_fused(x)
        } else {
            self.window_attention_composed(x)
        }
    }

    /// [`Self::window_attention`] through [`WindowAttention::forward_grid`].
    fn window_attention_fused(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let (ws, shift) = self.window_shift(h, w);
        let (hp, wp) = (h.div_ceil(ws) * ws, w.div_ceil(ws) * ws);
        let t = x
            .pad_with_zeros(1, 0, hp - h)?
            .pad_with_zeros(2, 0, wp - w)?;
        let g = Geometry {
            b,
            h: hp,
            w: wp,
            c,
            heads: self.attn.heads(),
            window: ws,
            shift,
        };
        let t = self.attn.forward_grid(&t, g)?;
        Ok(if hp != h || wp != w {
            t.narrow(1, 0, h)?.narrow(2, 0, w)?
        } else {
            t
        })
    }

    /// [`Self::window_attention`] composed of candle ops: pad, roll, partition, attend,
    /// reverse, roll back.
    fn window_attention_composed(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, _) = x.dims4()?;
        let (ws, shift) = self.window_shift(h, w);
        let (hp, wp) = (h.div_ceil(ws) * ws, w.div_ceil(ws) * ws);
        let mut t = x
            .pad_with_zeros(1, 0, hp - h)?
            .pad_with_zeros(2, 0, wp - w)?;
        if shift > 0 {
            t = t.roll(-(shift as i32), 1)?.roll(-(shift as i32), 2)?;
        }
        let mask = if shift > 0 {
            Some(self.mask((hp, wp, ws, shift))?)
        } else {
            None
        };
        let win = self.attn.forward(&partition(&t, ws)?, ws, mask.as_ref())?;
        let mut t = reverse(&win, ws, b, hp, wp)?;
        if shift > 0 {
            t = t.roll(shift as i32, 1)?.roll(shift as i32, 2)?;
        }
        if hp != h || wp != w {
            t = t.narrow(1, 0, h)?.narrow(2, 0, w)?;
        }
        Ok(t)
    }

    fn mlp(&self, x: &Tensor) -> Result<Tensor> {
        let dims = x.dims().to_vec();
        let c = dims[dims.len() - 1];
        let x2 = x.reshape((x.elem_count() / c, c))?;
        let hdn = gelu(&linear(&x2, &self.fc1.0, self.fc1.1.as_ref())?)?;
        Ok(linear(&hdn, &self.fc2.0, self.fc2.1.as_ref())?.reshape(dims)?)
    }

    /// The inference path of [`Self::forward`] on token rows, for grids that need no padding:
    /// each linear layer is one GEMM, the window attention one fused pass, and the norms carry
    /// the residual adds.
    fn forward_eval(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let (ws, shift) = self.window_shift(h, w);
        let g = Geometry {
            b,
            h,
            w,
            c,
            heads: self.attn.heads(),
            window: ws,
            shift,
        };
        let x = x.contiguous()?;
        let xv = view(&x)?;
        let xs = xv.as_slice();
        let (n1w, n1b) = (view(&self.norm1.0)?, view(&self.norm1.1)?);
        let (n2w, n2b) = (view(&self.norm2.0)?, view(&self.norm2.1)?);
        let (f1w, f2w) = (view(&self.fc1.0)?, view(&self.fc2.0)?);
        let f1b = self.fc1.1.as_ref().map(view).transpose()?;
        let f2b = self.fc2.1.as_ref().map(view).transpose()?;
        let ln = |y: Vec<f32>, res: Option<&[f32]>, n: (&F32View, &F32View)| {
            layer_norm_rows(y, res, n.0.as_slice(), n.1.as_slice(), LN_EPS)
        };
        let mlp = |t: &[f32]| -> Result<Vec<f32>> {
            let mut hdn = linear_rows(t, c, f1w.as_slice(), f1b.as_ref().map(F32View::as_slice))?;
            gelu_in_place(&mut hdn);
            linear_rows(
                &hdn,
                self.fc1.0.dim(0)?,
                f2w.as_slice(),
                f2b.as_ref().map(F32View::as_slice),
            )
        };
        let out = if self.post_norm {
            let a = self.attn.forward_rows(xs, g)?;
            let x1 = ln(a, Some(xs), (&n1w, &n1b))?;
            ln(mlp(&x1)?, Some(&x1), (&n2w, &n2b))?
        } else {
            let a = self
                .attn
                .forward_rows(&ln(xs.to_vec(), None, (&n1w, &n1b))?, g)?;
            // a + x equals x + a exactly; the sum lands in a's buffer.
            let x1 = add_rows(a, xs)?;
            let y = mlp(&ln(x1.clone(), None, (&n2w, &n2b))?)?;
            add_rows(y, &x1)?
        };
        Ok(Tensor::from_vec(out, (b, h, w, c), x.device())?)
    }

    /// The training path as one op ([`super::block_op`]), for f32 CPU grids that need no
    /// padding; stochastic depth draws its factors as [`drop_path`] does.
    fn forward_op(&self, x: &Tensor, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let (ws, shift) = self.window_shift(h, w);
        let geometry = Geometry {
            b,
            h,
            w,
            c,
            heads: self.attn.heads(),
            window: ws,
            shift,
        };
        let (extras, cosine_eps) = self.attn.op_inputs(ws)?;
        let p = self.drop_path;
        if !(0.0..1.0).contains(&p) {
            return Err(xpoint_core::Error::invalid(
                "drop_path",
                p,
                "must lie in [0, 1)",
            ));
        }
        let mut draw = || (p > 0.0).then(|| drop_path_scales(b, p, rng));
        let drop = [draw(), draw()];
        let op = SwinBlockOp::new(
            WindowAttnCore {
                geometry,
                cosine_eps,
            },
            self.fc1.0.dim(0)?,
            self.post_norm,
            drop,
        );
        Ok(x.contiguous()?.apply_op3(&self.packed, &extras, op)?)
    }

    /// Runs the block on `x` (`B×H×W×C`): grids that need no padding take the inference path
    /// or, in training on f32 CPU tensors, the one-op path; others the composed ops.
    pub(crate) fn forward(&self, x: &Tensor, train: bool, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let (_, h, w, _) = x.dims4()?;
        let (ws, _) = self.window_shift(h, w);
        let plain = h % ws == 0 && w % ws == 0;
        if plain && !train {
            return self.forward_eval(x);
        }
        if plain && x.dtype() == DType::F32 && x.device().is_cpu() {
            return self.forward_op(x, rng);
        }
        self.forward_composed(x, train, rng)
    }

    /// The block composed of differentiable ops (any grid, dtype and device).
    fn forward_composed(&self, x: &Tensor, train: bool, rng: &mut ChaCha8Rng) -> Result<Tensor> {
        let ln = |t: &Tensor, n: &(Tensor, Tensor)| layer_norm(t, &n.0, &n.1, LN_EPS);
        let x = if self.post_norm {
            let y = ln(&self.window_attention(x)?, &self.norm1)?;
            let x = (x + drop_path(&y, self.drop_path, train, rng)?)?;
            let y = ln(&self.mlp(&x)?, &self.norm2)?;
            (&x + drop_path(&y, self.drop_path, train, rng)?)?
        } else {
            let y = self.window_attention(&ln(x, &self.norm1)?)?;
            let x = (x + drop_path(&y, self.drop_path, train, rng)?)?;
            let y = self.mlp(&ln(&x, &self.norm2)?)?;
            (&x + drop_path(&y, self.drop_path, train, rng)?)?
        };
        Ok(x)
    }
}

#[cfg(test)]
mod tests;
