//! Configuration of the `swin_v2` (Swin Transformer V2, arXiv 2111.09883) and `swin` (Swin
//! Transformer, arXiv 2103.14030) encoders, fidelity §4.3, and the import of pretrained checkpoints.

use std::borrow::Cow;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};
use xpoint_nn::checkpoint::{import_into, read_checkpoint, ImportReport, KeyRule, KeyTable};
use xpoint_nn::registry::EncoderConfig;
use xpoint_nn::traits::Encoder;
use xpoint_nn::NetContext;
use xpoint_nn::ParamStore;

use super::SwinEncoder;

/// Where the patch-merging layers sit in the parameter names.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SwinKeyLayout {
    /// Microsoft's Swin / Swin V2 code, which the reference and its pretrained checkpoints use:
    /// stage `i` ends with `layers.i.downsample` (every stage but the last).
    #[default]
    Reference,
    /// timm ≥ 0.9: stage `i` starts with `layers.i.downsample` (every stage but the first).
    Timm,
}

/// The architecture, shared by both registered encoders.
#[derive(Clone, Debug, PartialEq)]
pub struct SwinSpec {
    /// Swin V2 (cosine attention, continuous position bias, res-post-norm) or v1.
    pub v2: bool,
    /// Patch size of the stem (also its stride).
    pub patch_size: usize,
    /// Image channels the stem takes (grey images are repeated to this).
    pub in_chans: usize,
    /// Width of stage 0; stage `i` has `embed_dim·2^i`.
    pub embed_dim: usize,
    /// Blocks per stage.
    pub depths: Vec<usize>,
    /// Heads per stage (extra entries are ignored, as in the reference).
    pub num_heads: Vec<usize>,
    /// Attention window side.
    pub window_size: usize,
    /// MLP hidden width over block width.
    pub mlp_ratio: f64,
    /// Stochastic depth, rising linearly from 0 over all blocks to this.
    pub drop_path_rate: f64,
    /// Parameter naming of the merging layers.
    pub key_layout: SwinKeyLayout,
}

impl SwinSpec {
    /// Total downsampling of the last stage: `patch·2^(stages−1)`.
    pub fn downsample(&self) -> usize {
        self.patch_size << self.depths.len().saturating_sub(1)
    }

    /// Width of the last stage.
    pub fn final_dim(&self) -> usize {
        self.embed_dim << self.depths.len().saturating_sub(1)
    }

    /// Checks sizes that the layers need.
    pub fn validate(&self) -> Result<()> {
        let n = self.depths.len();
        if n == 0 || n > 6 || self.depths.contains(&0) {
            return Err(Error::invalid(
                "depths",
                format!("{:?}", self.depths),
                "need 1 to 6 stages, each with at least one block",
            ));
        }
        if self.num_heads.len() < n {
            return Err(Error::invalid(
                "num_heads",
                format!("{:?}", self.num_heads),
                format!("need one entry per stage ({n})"),
            ));
        }
        for (i, &h) in self.num_heads.iter().take(n).enumerate() {
            let dim = self.embed_dim << i;
            if h == 0 || !dim.is_multiple_of(h) {
                return Err(Error::invalid(
                    "num_heads",
                    format!("{:?}", self.num_heads),
                    format!("stage {i}: width {dim} must be a positive multiple of the heads"),
                ));
            }
        }
        if self.patch_size == 0 || self.in_chans == 0 || self.window_size < 2 {
            return Err(Error::invalid(
                "patch_size / in_chans / window_size",
                format!(
                    "{} / {} / {}",
                    self.patch_size, self.in_chans, self.window_size
                ),
                "patch and channels must be positive, the window at least 2",
            ));
        }
        if !self.downsample().is_multiple_of(4) || !self.final_dim().is_multiple_of(16) {
            return Err(Error::invalid(
                "embed_dim / patch_size",
                format!("{} / {}", self.embed_dim, self.patch_size),
                "the output adapter (depth-to-space by 4) needs the last width to be a multiple \
                 of 16 and the total downsampling a multiple of 4",
            ));
        }
        if self.mlp_ratio.is_nan()
            || self.mlp_ratio <= 0.0
            || !(0.0..1.0).contains(&self.drop_path_rate)
        {
            return Err(Error::invalid(
                "mlp_ratio / drop_path_rate",
                format!("{} / {}", self.mlp_ratio, self.drop_path_rate),
                "mlp_ratio must be positive and drop_path_rate in [0, 1)",
            ));
        }
        Ok(())
    }
}

/// Loads a Swin / Swin V2 checkpoint (`.pth` or safetensors, the `model` dict of Microsoft's
/// releases) into the variables under `prefix` through the `swinv2` key table. The
/// `relative_coords_table` buffers are reported as skipped, since the encoder recomputes them
/// (as it does `relative_position_index` and `attn_mask`, which the table drops). An import
/// that sets nothing is an error.
pub fn import_pretrained(store: &ParamStore, prefix: &str, path: &Path) -> Result<ImportReport> {
    let mut ckpt = read_checkpoint(path)?;
    let (buffers, tensors): (Vec<_>, Vec<_>) = ckpt
        .tensors
        .into_iter()
        .partition(|(n, _)| n.ends_with("relative_coords_table"));
    ckpt.tensors = tensors;
    ckpt.skipped.extend(buffers.into_iter().map(|(n, _)| n));
    let mut rules = KeyTable::preset("swinv2")?.rules().to_vec();
    if !prefix.is_empty() {
        rules.push(KeyRule::RenamePrefix {
            from: Cow::Borrowed(""),
            to: Cow::Owned(format!("{prefix}.")),
        });
    }
    let report = import_into(store, &ckpt, &KeyTable::new("swinv2", rules))?;
    if report.loaded.is_empty() {
        return Err(Error::checkpoint(
            path,
            "",
            "no tensor of this checkpoint matches the Swin encoder's parameters",
        ));
    }
    Ok(report)
}

// Spec 4.3 / 6.3: the ImageNet classifier is dropped; the index and mask buffers depend on the
// input size and are rebuilt by the encoder.
xpoint_nn::register_key_table!(
    "swinv2",
    "a Swin-V2 checkpoint (`model` dict), classifier head and size-dependent buffers dropped",
    [
        KeyRule::strip("module."),
        KeyRule::drop_keys("head.*"),
        KeyRule::drop_keys("*.relative_position_index"),
        KeyRule::drop_keys("*.attn_mask"),
        KeyRule::drop_keys("*.num_batches_tracked"),
    ]
);

macro_rules! swin_config {
    ($(#[$doc:meta])* $name:ident, $reg:literal, $v2:expr, $window:expr, $summary:literal) => {
        $(#[$doc])*
        #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
        #[serde(deny_unknown_fields, default)]
        pub struct $name {
            /// Patch size of the stem convolution (kernel = stride).
            pub patch_size: usize,
            /// Image channels of the stem (grey images are repeated).
            pub in_chans: usize,
            /// Width of stage 0 (stage `i`: `embed_dim·2^i`).
            pub embed_dim: usize,
            /// Blocks per stage.
            pub depths: Vec<usize>,
            /// Heads per stage.
            pub num_heads: Vec<usize>,
            /// Attention window side.
            pub window_size: usize,
            /// MLP hidden width over block width.
            pub mlp_ratio: f64,
            /// Final stochastic-depth rate (linear from 0 over the blocks).
            pub drop_path_rate: f64,
            /// Parameter naming of the merging layers (`reference` or `timm`).
            pub key_layout: SwinKeyLayout,
            /// A Swin checkpoint (`.pth` / safetensors) imported through the `swinv2` table.
            pub pretrained: Option<PathBuf>,
            /// Our safetensors checkpoint (`encoder.*` names), loaded after `pretrained`.
            pub weights: Option<PathBuf>,
        }

        impl Default for $name {
            fn default() -> Self {
                $name {
                    patch_size: 4,
                    in_chans: 3,
                    embed_dim: 96,
                    depths: vec![2, 2, 6, 2],
                    num_heads: vec![3, 6, 12, 24],
                    window_size: $window,
                    mlp_ratio: 4.0,
                    drop_path_rate: 0.2,
                    key_layout: SwinKeyLayout::Reference,
                    pretrained: None,
                    weights: None,
                }
            }
        }

        impl $name {
            /// The architecture this config describes.
            pub fn spec(&self) -> SwinSpec {
                SwinSpec {
                    v2: $v2,
                    patch_size: self.patch_size,
                    in_chans: self.in_chans,
                    embed_dim: self.embed_dim,
                    depths: self.depths.clone(),
                    num_heads: self.num_heads.clone(),
                    window_size: self.window_size,
                    mlp_ratio: self.mlp_ratio,
                    drop_path_rate: self.drop_path_rate,
                    key_layout: self.key_layout,
                }
            }
        }

        xpoint_core::component! {
            name: $reg,
            summary: $summary,
            example: concat!(
                "type: ", $reg, "\nembed_dim: 96\ndepths: [2, 2, 6, 2]\n",
                "num_heads: [3, 6, 12, 24]\nwindow_size: ", stringify!($window), "\n"
            ),
            impl EncoderConfig for $name {
                fn validate(&self, _ctx: &BuildContext) -> Result<()> {
                    self.spec().validate()
                }

                fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Encoder>> {
                    let spec = self.spec();
                    spec.validate()?;
                    let store = ctx.store(0);
                    let enc = SwinEncoder::new(&spec, &store.scope("encoder"), store.clone())?;
                    if let Some(p) = &self.pretrained {
                        let report = import_pretrained(&store, "encoder", &ctx.resolve(p))?;
                        eprintln!("{} pretrained {}: {report}", $reg, p.display());
                    }
                    ctx.load_component_weights(&store, "encoder", self.weights.as_deref())?;
                    Ok(Box::new(enc))
                }
            }
        }
    };
}

swin_config!(
    /// Configuration of the `swin_v2` encoder (SwinV2-T window 8 by default, fidelity §4.3).
    SwinV2EncoderConfig,
    "swin_v2",
    true,
    8,
    "Swin Transformer V2 encoder (SwinV2-T/8), DCR depth-to-space to stride 8 (fidelity §4.3)"
);

swin_config!(
    /// Configuration of the `swin` encoder (Swin-T v1, window 7 by default).
    SwinEncoderConfig,
    "swin",
    false,
    7,
    "Swin Transformer (v1, Swin-T/7) encoder, DCR depth-to-space to stride 8"
);

#[cfg(test)]
mod key_table_tests {
    #![allow(clippy::unwrap_used)]
    use xpoint_nn::checkpoint::KeyTable;

    #[test]
    fn swinv2_preset() {
        let t = KeyTable::preset("swinv2").unwrap();
        let keep = "layers.0.blocks.0.attn.relative_coords_table";
        assert_eq!(t.map(keep).unwrap(), keep);
        assert_eq!(t.map("module.norm.weight").unwrap(), "norm.weight");
        for k in [
            "head.fc.weight",
            "head.bias",
            "layers.0.blocks.1.attn_mask",
            "layers.1.blocks.0.attn.relative_position_index",
        ] {
            assert!(t.map(k).is_none(), "{k}");
        }
    }
}
