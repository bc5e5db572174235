//! The (shifted-)window transformer block of Swin (arXiv 2103.14030) and Swin V2 (arXiv
//! 2111.09883), spec §4.3.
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
use rand::rngs::StdRng;
use xpoint_core::tensor_ops::{
    add_rows, drop_path, drop_path_scales, gelu, gelu_in_place, layer_norm, layer_norm_rows,
    linear, linear_rows, F32View, ParamInit, Scope,
};
use xpoint_core::Result;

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
        // v2's res-post-norm init zeroes the block norms (spec §4.3).
        let nw = if s.v2 { 0.0 } else { 1.0 };
        let attn = WindowAttention::new(&scope.pp("attn"), s.dim, s.heads, s.window, s.v2)?;
        let mlp = scope.pp("mlp");
        Ok(SwinBlock {
            norm1: norm_params(&scope.pp("norm1"), s.dim, nw)?,
            attn,
            norm2: norm_params(&scope.pp("norm2"), s.dim, nw)?,
            fc1: linear_params(&mlp.pp("fc1"), s.dim, s.mlp_hidden, true)?,
            fc2: linear_params(&mlp.pp("fc2"), s.mlp_hidden, s.dim, true)?,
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
    fn forward_op(&self, x: &Tensor, rng: &mut StdRng) -> Result<Tensor> {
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
        let ([qw, qb, pw, pb], extras, cosine_eps) = self.attn.op_inputs(ws)?;
        let bias = |l: &(Tensor, Option<Tensor>)| match &l.1 {
            Some(b) => Ok(b.clone()),
            None => Tensor::zeros(l.0.dim(0)?, l.0.dtype(), l.0.device()),
        };
        let parts = [
            qw,
            qb,
            pw,
            pb,
            self.norm1.0.clone(),
            self.norm1.1.clone(),
            self.fc1.0.clone(),
            bias(&self.fc1)?,
            self.fc2.0.clone(),
            bias(&self.fc2)?,
            self.norm2.0.clone(),
            self.norm2.1.clone(),
        ];
        let flat = parts
            .iter()
            .map(Tensor::flatten_all)
            .collect::<candle_core::Result<Vec<_>>>()?;
        let packed = Tensor::cat(&flat, 0)?;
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
        Ok(x.contiguous()?.apply_op3(&packed, &extras, op)?)
    }

    /// Runs the block on `x` (`B×H×W×C`): grids that need no padding take the inference path
    /// or, in training on f32 CPU tensors, the one-op path; others the composed ops.
    pub(crate) fn forward(&self, x: &Tensor, train: bool, rng: &mut StdRng) -> Result<Tensor> {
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
    fn forward_composed(&self, x: &Tensor, train: bool, rng: &mut StdRng) -> Result<Tensor> {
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
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use xpoint_core::tensor_ops::seeded_uniform;

    #[test]
    fn mask_separates_regions_of_the_last_window() {
        // 8×8 grid, window 4, shift 2: window 0 is one region, window 3 has four.
        let m = window_mask(8, 8, 4, 2).unwrap();
        assert_eq!(m.dims(), &[4, 16, 16]);
        let v: Vec<Vec<Vec<f32>>> = m.to_vec3().unwrap();
        assert!(v[0].iter().flatten().all(|&x| x == 0.0));
        // Token 0 (region 0,0) and token 3 (row 0, col 3: region 0,1) of window 3.
        assert_eq!(v[3][0][3], -100.0);
        assert_eq!(v[3][0][1], 0.0);
    }

    /// A block of width 12 (3 heads, window 4) with parameters uniform in `±amplitude`; v2's
    /// heads are sharp (logit scales e¹, e³, e⁵), where the mask's magnitude matters.
    fn random_block(
        seed: u64,
        v2: bool,
        shifted: bool,
        amplitude: f32,
    ) -> (xpoint_core::tensor_ops::ParamStore, SwinBlock) {
        random_block_with(seed, v2, shifted, amplitude, 0.0)
    }

    /// [`random_block`] with stochastic depth `drop_path`.
    fn random_block_with(
        seed: u64,
        v2: bool,
        shifted: bool,
        amplitude: f32,
        drop_path: f64,
    ) -> (xpoint_core::tensor_ops::ParamStore, SwinBlock) {
        let store = xpoint_core::tensor_ops::ParamStore::new(seed);
        let spec = BlockSpec {
            dim: 12,
            heads: 3,
            window: 4,
            mlp_hidden: 24,
            shifted,
            drop_path,
            v2,
        };
        let block = SwinBlock::new(&store.scope("b"), spec).unwrap();
        for (i, (name, v)) in store.trainable().unwrap().into_iter().enumerate() {
            let r =
                seeded_uniform(seed * 1000 + i as u64, -amplitude, amplitude, v.dims()).unwrap();
            store.set(&name, &r).unwrap();
        }
        if v2 {
            let ls = Tensor::new(&[[[1.0f32]], [[3.0]], [[5.0]]], &Device::Cpu).unwrap();
            store.set("b.attn.logit_scale", &ls).unwrap();
        }
        (store, block)
    }

    /// The output `y` and the gradients of `x` and of the `vars` for the loss `Σ y·r`, named.
    fn output_and_gradients(
        y: Tensor,
        r: &Tensor,
        x: &candle_core::Var,
        vars: Vec<(String, candle_core::Var)>,
    ) -> Vec<(String, Vec<f32>)> {
        let g = (&y * r).unwrap().sum_all().unwrap().backward().unwrap();
        let mut out = vec![(
            "output".to_string(),
            y.flatten_all().unwrap().to_vec1().unwrap(),
        )];
        for (name, v) in std::iter::once(("x".to_string(), x.clone())).chain(vars) {
            let gv = g.get(v.as_tensor()).unwrap_or_else(|| panic!("{name}"));
            out.push((name, gv.flatten_all().unwrap().to_vec1().unwrap()));
        }
        out
    }

    /// Every named vector of `a` within `2e-5` of its largest magnitude in `b`, the logit
    /// scales within `3e-4`. A logit scale's gradient is one sum over every window's `N²`
    /// logits, with heavy cancellation, which the composed path adds up in f32: over 900 seeded
    /// cases its difference from the op's (partial sums in f64) reached 7.6e-5 of the
    /// largest, where every other gradient stayed under 6e-6.
    fn assert_all_close(a: &[(String, Vec<f32>)], b: &[(String, Vec<f32>)], case: &str) {
        assert_eq!(a.len(), b.len());
        for ((name, a), (_, b)) in a.iter().zip(b) {
            let scale = b.iter().fold(1e-3f32, |m, v| m.max(v.abs()));
            let tol = if name.ends_with("logit_scale") {
                3e-4
            } else {
                2e-5
            };
            for (i, (p, q)) in a.iter().zip(b).enumerate() {
                assert!(
                    (p - q).abs() <= tol * scale + 1e-6,
                    "{case} {name}[{i}]: {p} vs {q}"
                );
            }
        }
    }

    /// The fused inference path gives the op-by-op path's output (v1 and v2, plain and shifted
    /// windows, batch 2, a non-square grid, random parameters).
    #[test]
    fn fused_inference_matches_the_op_path() {
        use rand::SeedableRng;
        for v2 in [false, true] {
            for shifted in [false, true] {
                let (_, block) = random_block(3, v2, shifted, 0.8);
                let x = seeded_uniform(2, -1f32, 1., (2, 8, 12, 12)).unwrap();
                let mut rng = StdRng::seed_from_u64(0);
                let op = block.forward_composed(&x, true, &mut rng).unwrap();
                let fused = block.forward(&x, false, &mut rng).unwrap();
                let d = (op - fused).unwrap().abs().unwrap().max_all().unwrap();
                let d = d.to_scalar::<f32>().unwrap();
                assert!(d < 1e-5, "v2 {v2}, shifted {shifted}: max |Δ| {d}");
            }
        }
    }

    /// The fused training op against the composed candle ops: the output and every gradient
    /// (input, qkv and projection weights and biases, logit scale, position bias), for v1 and
    /// v2, plain and shifted windows, and a grid that needs padding.
    #[test]
    fn fused_window_attention_matches_the_composed_path_and_its_gradients() {
        for v2 in [false, true] {
            for (shifted, (h, w)) in [(false, (8, 12)), (true, (8, 12)), (true, (7, 10))] {
                let (store, block) = random_block(5, v2, shifted, 0.6);
                let x = candle_core::Var::from_tensor(
                    &seeded_uniform(3, -1f32, 1., (2, h, w, 12)).unwrap(),
                )
                .unwrap();
                let r = seeded_uniform(4, -1f32, 1., (2, h, w, 12)).unwrap();
                let run = |fused: bool| {
                    let y = if fused {
                        block.window_attention_fused(x.as_tensor())
                    } else {
                        block.window_attention_composed(x.as_tensor())
                    }
                    .unwrap();
                    let vars = store
                        .trainable()
                        .unwrap()
                        .into_iter()
                        .filter(|(n, _)| n.contains("attn"))
                        .collect();
                    output_and_gradients(y, &r, &x, vars)
                };
                let case = format!("v2 {v2} shifted {shifted} {h}×{w}");
                assert_all_close(&run(true), &run(false), &case);
            }
        }
    }

    /// The one-op training path against the composed ops: the output and the gradients of the
    /// input and of every parameter, for v1 and v2, plain and shifted windows, with stochastic
    /// depth (both paths draw the same factors from the same seed; batch 4 at rate 0.4 drops
    /// some samples and keeps others).
    #[test]
    fn block_op_matches_the_composed_block_and_its_gradients() {
        use rand::SeedableRng;
        for v2 in [false, true] {
            for shifted in [false, true] {
                let (store, block) = random_block_with(9, v2, shifted, 0.5, 0.4);
                let x = candle_core::Var::from_tensor(
                    &seeded_uniform(5, -1f32, 1., (4, 8, 12, 12)).unwrap(),
                )
                .unwrap();
                let r = seeded_uniform(6, -1f32, 1., (4, 8, 12, 12)).unwrap();
                let run = |op: bool| {
                    let mut rng = StdRng::seed_from_u64(11);
                    let y = if op {
                        block.forward_op(x.as_tensor(), &mut rng)
                    } else {
                        block.forward_composed(x.as_tensor(), true, &mut rng)
                    }
                    .unwrap();
                    output_and_gradients(y, &r, &x, store.trainable().unwrap())
                };
                let case = format!("v2 {v2} shifted {shifted}");
                assert_all_close(&run(true), &run(false), &case);
            }
        }
    }

    #[test]
    fn partition_round_trips() {
        let x = Tensor::arange(0f32, 2. * 8. * 12. * 3., &Device::Cpu)
            .unwrap()
            .reshape((2, 8, 12, 3))
            .unwrap();
        let p = partition(&x, 4).unwrap();
        assert_eq!(p.dims(), &[12, 16, 3]);
        let back = reverse(&p, 4, 2, 8, 12).unwrap();
        let d = (back - x).unwrap().abs().unwrap().sum_all().unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
    }
}
