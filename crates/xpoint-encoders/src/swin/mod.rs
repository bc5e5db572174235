//! Swin Transformer V2 (Liu et al., "Swin Transformer V2: Scaling Up Capacity and Resolution",
//! arXiv 2111.09883) and Swin v1 (Liu et al., "Swin Transformer: Hierarchical Vision
//! Transformer using Shifted Windows", arXiv 2103.14030) encoders, wrapped as the reference
//! XPoint wraps its Swin V2 (fidelity §4.3).
//!
//! Shapes (SwinV2-T defaults: patch 4, embed 96, depths [2, 2, 6, 2], heads [3, 6, 12, 24],
//! window 8): `B×1|3×H×W` → patch embedding `B×H/4×W/4×96` → stage `i` at `H/(4·2^i)` with
//! width `96·2^i` (patch merging between stages) → final LayerNorm `B×H/32×W/32×768` →
//! DCR depth-to-space by 4 → `B×48×H/8×W/8`. In general the output has `C_last/16` channels at
//! stride `patch·2^(stages−1)/4`; the reference's 2-stage configuration gives `B×12×H/2×W/2`.
//!
//! Parameter names are the PyTorch `state_dict` keys of Microsoft's code (the reference's), or
//! timm's with [`SwinKeyLayout::Timm`], under the component prefix `encoder`.

mod adapter;
mod attention;
mod attn_op;
mod block;
mod block_op;
mod config;
mod fused;
mod merge;

use candle_core::{DType, Tensor};

use xpoint_core::{Error, Result};
use xpoint_nn::traits::Encoder;
use xpoint_nn::{layer_norm, Mode, ParamStore, Scope};

pub use config::{
    import_pretrained, SwinEncoderConfig, SwinKeyLayout, SwinSpec, SwinV2EncoderConfig,
};

use adapter::{pad_input, unembed, PatchEmbed, UNEMBED_BLOCK};
use block::{norm_params, BlockSpec, SwinBlock, LN_EPS};
use merge::PatchMerging;

/// One stage: optional merging before (timm layout) or after (reference layout) its blocks.
#[derive(Debug)]
struct Stage {
    before: Option<PatchMerging>,
    blocks: Vec<SwinBlock>,
    after: Option<PatchMerging>,
}

/// Intermediate activations, channel-last (`B×h×w×C`), named as the reference's modules.
#[derive(Clone, Debug)]
pub struct SwinFeatures {
    /// After the patch embedding (and its norm).
    pub patch_embed: Tensor,
    /// The output of every `layers.i` module (including its merging layer).
    pub layers: Vec<Tensor>,
    /// The last stage after the final LayerNorm (`norm`).
    pub norm: Tensor,
}

/// A Swin / Swin V2 encoder (see the module docs).
#[derive(Debug)]
pub struct SwinEncoder {
    embed: PatchEmbed,
    stages: Vec<Stage>,
    norm: (Tensor, Tensor),
    spec: SwinSpec,
    store: ParamStore,
}

impl SwinEncoder {
    /// Creates the layers under `scope` (normally `store.scope("encoder")`); `store` is kept so
    /// that [`SwinEncoder::params`] can reach the variables.
    pub fn new(spec: &SwinSpec, scope: &Scope, store: ParamStore) -> Result<Self> {
        spec.validate()?;
        let n = spec.depths.len();
        let embed = PatchEmbed::new(
            &scope.pp("patch_embed"),
            spec.in_chans,
            spec.embed_dim,
            spec.patch_size,
        )?;
        let total: usize = spec.depths.iter().sum();
        let rate = |k: usize| {
            if total > 1 {
                spec.drop_path_rate * k as f64 / (total - 1) as f64
            } else {
                0.0
            }
        };
        let mut stages = Vec::with_capacity(n);
        let mut k = 0;
        for (i, &depth) in spec.depths.iter().enumerate() {
            let layer = scope.pp("layers").pp(i);
            let dim = spec.embed_dim << i;
            let timm = spec.key_layout == SwinKeyLayout::Timm;
            let before = if timm && i > 0 {
                Some(PatchMerging::new(
                    &layer.pp("downsample"),
                    dim / 2,
                    spec.v2,
                )?)
            } else {
                None
            };
            let mut blocks = Vec::with_capacity(depth);
            for j in 0..depth {
                let s = BlockSpec {
                    dim,
                    heads: spec.num_heads[i],
                    window: spec.window_size,
                    mlp_hidden: (dim as f64 * spec.mlp_ratio) as usize,
                    shifted: j % 2 == 1,
                    drop_path: rate(k),
                    v2: spec.v2,
                };
                blocks.push(SwinBlock::new(&layer.pp("blocks").pp(j), s)?);
                k += 1;
            }
            let after = if !timm && i + 1 < n {
                Some(PatchMerging::new(&layer.pp("downsample"), dim, spec.v2)?)
            } else {
                None
            };
            stages.push(Stage {
                before,
                blocks,
                after,
            });
        }
        Ok(SwinEncoder {
            embed,
            stages,
            norm: norm_params(&scope.pp("norm"), spec.final_dim(), 1.0)?,
            spec: spec.clone(),
            store,
        })
    }

    /// The parameter store holding this encoder's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// The architecture.
    pub fn spec(&self) -> &SwinSpec {
        &self.spec
    }

    /// Runs the stem and the stages on prepared images `B×in_chans×H×W` (sizes multiples of
    /// the patch), returning every stage's output. Drop path draws from `mode`'s generator.
    pub fn forward_features(&self, images: &Tensor, mode: Mode) -> Result<SwinFeatures> {
        let train = mode.is_train();
        let mut rng = mode.rng(0);
        let mut t = self.embed.forward(images)?;
        let patch_embed = t.clone();
        let mut layers = Vec::with_capacity(self.stages.len());
        for stage in &self.stages {
            if let Some(m) = &stage.before {
                t = m.forward(&t)?;
            }
            for blk in &stage.blocks {
                t = blk.forward(&t, train, &mut rng)?;
            }
            if let Some(m) = &stage.after {
                t = m.forward(&t)?;
            }
            layers.push(t.clone());
        }
        let norm = layer_norm(&t, &self.norm.0, &self.norm.1, LN_EPS)?;
        Ok(SwinFeatures {
            patch_embed,
            layers,
            norm,
        })
    }

    /// The multiple the reference reflection-pads inputs to: `downsample·window/2` for v2
    /// (128 for SwinV2-T/8); v1 only needs the downsampling (windows pad themselves).
    fn pad_multiple(&self) -> usize {
        let d = self.spec.downsample();
        if self.spec.v2 {
            (d * self.spec.window_size / 2).max(d)
        } else {
            d
        }
    }
}

impl Encoder for SwinEncoder {
    fn forward_t(&self, images: &Tensor, mode: Mode) -> Result<Tensor> {
        let bad = || Error::SizeMismatch {
            what: format!(
                "swin encoder: needs B×{{1, {}}}×H×W f32 images with H, W positive multiples of \
                 {}, got {:?}",
                self.spec.in_chans,
                self.input_multiple(),
                images.dims()
            ),
        };
        let (_, c, h, w) = images.dims4().map_err(|_| bad())?;
        let m = self.input_multiple();
        if h == 0 || w == 0 || h % m != 0 || w % m != 0 || images.dtype() != DType::F32 {
            return Err(bad());
        }
        let x = if c == self.spec.in_chans {
            images.clone()
        } else if c == 1 {
            images.repeat((1, self.spec.in_chans, 1, 1))?
        } else {
            return Err(bad());
        };
        let x = pad_input(&x, self.pad_multiple())?;
        let feats = self.forward_features(&x, mode)?;
        let d = self.spec.downsample();
        unembed(&feats.norm, h / d * UNEMBED_BLOCK, w / d * UNEMBED_BLOCK)
    }

    fn out_channels(&self) -> usize {
        self.spec.final_dim() / (UNEMBED_BLOCK * UNEMBED_BLOCK)
    }

    fn stride(&self) -> usize {
        self.spec.downsample() / UNEMBED_BLOCK
    }

    fn in_channels(&self) -> usize {
        self.spec.in_chans
    }

    /// Patch × merges: windows that do not divide a stage are padded inside the blocks.
    fn input_multiple(&self) -> usize {
        self.spec.downsample()
    }
}
