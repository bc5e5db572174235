//! The VMamba-T encoder of the final XPoint (VMamba, arXiv 2401.10166; XPoint, arXiv
//! 2411.07430; fidelity §4.4), forward type `v05_noz`.
//!
//! Shapes (`C₀` = embed_dim, `Cᵢ = C₀·2ⁱ`, `S` stages):
//! `B×3×H×W` → patch embed v2 → `B×H/4×W/4×C₀` (channel-last) → stage `i`: VSS blocks at
//! `H/2^(i+2)`, then (all but the last) downsample v3 to `2Cᵢ` → raw last-stage output
//! `B×C_{S−1}×H/2^(S+1)×W/2^(S+1)` (no final norm) → DCR depth-to-space, block 4 →
//! `B×C_{S−1}/16×H/2^(S−1)×W/2^(S−1)`. With the default 4 stages and `C₀ = 96`: 48 channels at
//! stride 8, and `H`, `W` multiples of 32. A 1-channel (grey) input is repeated to 3 channels.
//!
//! Parameter names are the reference's `state_dict` keys under the encoder prefix
//! (`encoder.patch_embed.0.weight`, `encoder.layers.0.blocks.1.op.A_logs`,
//! `encoder.layers.2.downsample.1.weight`, …); `pretrained` reads a VMamba checkpoint through
//! the `vmamba` key table (`backbone.` stripped, segmentation heads dropped).

mod block;
mod dwconv;
mod init;
mod patch_embed;
pub mod scan;
mod ss2d;

use std::path::{Path, PathBuf};

use candle_core::Tensor;

use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};
use xpoint_nn::checkpoint::{import_into, read_checkpoint, ImportReport, KeyRule, KeyTable};
use xpoint_nn::registry::EncoderConfig;
use xpoint_nn::traits::Encoder;
use xpoint_nn::NetContext;
use xpoint_nn::{depth_to_space_dcr, Mode, ParamStore};

pub use dwconv::depthwise_conv2d;

use block::VssBlock;
use init::Names;
use patch_embed::{Downsample, PatchEmbed};
use ss2d::Ss2dDims;

/// The keyword form of [`DtRank`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DtRankKeyword {
    /// `ceil(d_model / 16)`.
    #[serde(rename = "auto")]
    Auto,
}

/// Rank of the Δ projection: `auto` or a number.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(untagged)]
pub enum DtRank {
    /// A fixed rank.
    Fixed(usize),
    /// `auto`: `ceil(d_model / 16)` per stage.
    Keyword(DtRankKeyword),
}

impl DtRank {
    /// The rank for a stage of width `d_model`.
    pub fn resolve(self, d_model: usize) -> usize {
        match self {
            DtRank::Fixed(r) => r,
            DtRank::Keyword(DtRankKeyword::Auto) => d_model.div_ceil(16),
        }
    }
}

/// Configuration of the `vmamba` encoder (defaults: the shipped XPoint-EXP1 encoder).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct VmambaEncoderConfig {
    /// VSS blocks per stage (the reference ran `[2, 2, 2, 2]`; the paper says `[2, 2, 8, 2]`).
    pub depths: Vec<usize>,
    /// Width of the first stage; each later stage doubles it.
    pub embed_dim: usize,
    /// SSM state size `N`.
    pub d_state: usize,
    /// `d_inner / d_model`.
    pub ssm_ratio: f64,
    /// Rank of the Δ projection.
    pub dt_rank: DtRank,
    /// MLP hidden width / model width.
    pub mlp_ratio: f64,
    /// Stochastic depth, linear from 0 over all blocks up to this value.
    pub drop_path_rate: f64,
    /// Our safetensors checkpoint of the encoder (names `encoder.*`), loaded last.
    pub weights: Option<PathBuf>,
    /// A VMamba checkpoint (`.pth` or safetensors, e.g. the ADE20K UperNet-T) imported through
    /// the `vmamba` key table; what matched is printed and kept ([`VmambaEncoder::import_report`]).
    pub pretrained: Option<PathBuf>,
}

impl Default for VmambaEncoderConfig {
    fn default() -> Self {
        VmambaEncoderConfig {
            depths: vec![2, 2, 2, 2],
            embed_dim: 96,
            d_state: 1,
            ssm_ratio: 1.0,
            dt_rank: DtRank::Keyword(DtRankKeyword::Auto),
            mlp_ratio: 4.0,
            drop_path_rate: 0.2,
            weights: None,
            pretrained: None,
        }
    }
}

impl VmambaEncoderConfig {
    fn last_dim(&self) -> usize {
        self.embed_dim << (self.depths.len().saturating_sub(1))
    }
}

// Spec 4.4: the VMamba ADE20K UperNet checkpoint, loaded into the encoder.
xpoint_nn::register_key_table!(
    "vmamba",
    "a VMamba segmentation checkpoint, its `backbone.` loaded as the encoder",
    [
        KeyRule::strip("module."),
        KeyRule::strip("backbone."),
        KeyRule::drop_keys("decode_head.*"),
        KeyRule::drop_keys("auxiliary_head.*"),
        KeyRule::drop_keys("outnorm*"),
        KeyRule::drop_keys("*.num_batches_tracked"),
        KeyRule::segment("ln_1", "norm"),
        KeyRule::segment("self_attention", "op"),
    ]
);

xpoint_core::component! {
    name: "vmamba",
    summary: "VMamba-T (SS2D v05_noz), stride 8, 3-channel input, sizes multiple of 32 (fidelity §4.4)",
    example: "type: vmamba\ndepths: [2, 2, 2, 2]\nembed_dim: 96\ndt_rank: auto\n",
    impl EncoderConfig for VmambaEncoderConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            let depths = format!("{:?}", self.depths);
            if self.depths.len() < 2 || self.depths.len() > 6 {
                return Err(Error::invalid(
                    "depths",
                    depths,
                    "need between 2 and 6 stages",
                ));
            }
            if self.embed_dim < 2
                || !self.embed_dim.is_multiple_of(2)
                || !self.last_dim().is_multiple_of(16)
            {
                return Err(Error::invalid(
                    "embed_dim",
                    self.embed_dim,
                    "must be even, and the last stage's width a multiple of 16 (depth-to-space 4)",
                ));
            }
            if self.d_state == 0 {
                return Err(Error::invalid("d_state", self.d_state, "must be positive"));
            }
            if !(self.ssm_ratio > 0.0 && self.ssm_ratio.is_finite())
                || (self.embed_dim as f64 * self.ssm_ratio) < 1.0
            {
                return Err(Error::invalid(
                    "ssm_ratio",
                    self.ssm_ratio,
                    "must be positive",
                ));
            }
            if self.dt_rank == DtRank::Fixed(0) {
                return Err(Error::invalid("dt_rank", 0, "must be positive or `auto`"));
            }
            if !(self.mlp_ratio > 0.0 && self.mlp_ratio.is_finite()) {
                return Err(Error::invalid(
                    "mlp_ratio",
                    self.mlp_ratio,
                    "must be positive",
                ));
            }
            if !(0.0..1.0).contains(&self.drop_path_rate) {
                return Err(Error::invalid(
                    "drop_path_rate",
                    self.drop_path_rate,
                    "must lie in [0, 1)",
                ));
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Encoder>> {
            self.validate(ctx)?;
            let store = ctx.store(0);
            let mut enc = VmambaEncoder::new(self, &store, "encoder")?;
            if let Some(p) = &self.pretrained {
                let report = enc.import_pretrained(&ctx.resolve(p))?;
                eprintln!("vmamba pretrained {}: {report}", p.display());
            }
            ctx.load_component_weights(&store, "encoder", self.weights.as_deref())?;
            Ok(Box::new(enc))
        }
    }
}

/// One stage: its blocks and the downsample after them (all but the last stage).
#[derive(Debug)]
struct Stage {
    blocks: Vec<VssBlock>,
    downsample: Option<Downsample>,
}

/// The VMamba encoder (see the module docs for shapes and names).
#[derive(Debug)]
pub struct VmambaEncoder {
    patch_embed: PatchEmbed,
    stages: Vec<Stage>,
    prefix: String,
    store: ParamStore,
    out_channels: usize,
    stride: usize,
    multiple: usize,
    report: Option<ImportReport>,
}

impl VmambaEncoder {
    /// Creates the variables under `prefix` (normally `encoder`) in `store`, initialised as the
    /// reference's v0 (fidelity §4.4).
    pub fn new(cfg: &VmambaEncoderConfig, store: &ParamStore, prefix: &str) -> Result<Self> {
        cfg.validate(&BuildContext::default())?;
        let names = Names::new(store.clone(), prefix);
        let patch_embed = PatchEmbed::new(&names.pp("patch_embed"), 3, cfg.embed_dim)?;
        let total: usize = cfg.depths.iter().sum();
        let mut stages = Vec::new();
        let mut idx = 0usize;
        for (i, &depth) in cfg.depths.iter().enumerate() {
            let c = cfg.embed_dim << i;
            let dims = Ss2dDims {
                model: c,
                inner: ((c as f64) * cfg.ssm_ratio) as usize,
                state: cfg.d_state,
                dt_rank: cfg.dt_rank.resolve(c),
            };
            let layer = names.pp("layers").pp(i);
            let mut blocks = Vec::new();
            for j in 0..depth {
                // torch.linspace(0, rate, total)[idx]
                let dp = if total > 1 {
                    cfg.drop_path_rate * idx as f64 / (total - 1) as f64
                } else {
                    0.0
                };
                idx += 1;
                let b = VssBlock::new(&layer.pp("blocks").pp(j), dims, cfg.mlp_ratio, dp)?;
                blocks.push(b);
            }
            let downsample = if i + 1 < cfg.depths.len() {
                Some(Downsample::new(&layer.pp("downsample"), c)?)
            } else {
                None
            };
            stages.push(Stage { blocks, downsample });
        }
        let n = cfg.depths.len();
        Ok(VmambaEncoder {
            patch_embed,
            stages,
            prefix: prefix.to_string(),
            store: store.clone(),
            out_channels: cfg.last_dim() / 16,
            stride: 1 << (n - 1),
            multiple: 1 << (n + 1),
            report: None,
        })
    }

    /// The parameter store holding this encoder's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// Imports a VMamba checkpoint (`.pth` or safetensors) through the `vmamba` key table into
    /// this encoder's variables; the report names our store keys (`encoder.…`). Missing keys
    /// keep their values; only this encoder's variables are reported as missing.
    pub fn import_pretrained(&mut self, path: &Path) -> Result<ImportReport> {
        let ckpt = read_checkpoint(path)?;
        let preset = KeyTable::preset("vmamba")?;
        let mut rules = preset.rules().to_vec();
        rules.push(KeyRule::RenamePrefix {
            from: "".into(),
            to: format!("{}.", self.prefix).into(),
        });
        let table = KeyTable::new("vmamba", rules);
        let mut report = import_into(&self.store, &ckpt, &table)?;
        let ours = format!("{}.", self.prefix);
        report.missing.retain(|n| n.starts_with(&ours));
        self.report = Some(report.clone());
        Ok(report)
    }

    /// The report of the last [`VmambaEncoder::import_pretrained`], if any.
    pub fn import_report(&self) -> Option<&ImportReport> {
        self.report.as_ref()
    }

    /// The forward pass with the intermediate activations, named as the reference's modules:
    /// `patch_embed`, `layers.0.blocks.0.op` (the first SS2D output) and `layers.i` (stage
    /// outputs after their downsample), all channel-last.
    pub fn forward_traced(
        &self,
        images: &Tensor,
        mode: Mode,
    ) -> Result<(Tensor, Vec<(String, Tensor)>)> {
        let (_, c, h, w) = images.dims4().map_err(|_| Error::SizeMismatch {
            what: format!(
                "vmamba encoder: images must be B×C×H×W, got {:?}",
                images.dims()
            ),
        })?;
        let m = self.multiple;
        if (c != 1 && c != 3) || h % m != 0 || w % m != 0 || h == 0 || w == 0 {
            return Err(Error::SizeMismatch {
                what: format!(
                    "vmamba encoder: needs 3 (or 1, repeated) channels and sizes that are \
                     positive multiples of {m}, got {:?}",
                    images.dims()
                ),
            });
        }
        let x = if c == 1 {
            images.repeat((1, 3, 1, 1))?
        } else {
            images.clone()
        };
        let mut acts = Vec::new();
        let mut rng = mode.rng(0);
        let mut x = self.patch_embed.forward(&x)?;
        acts.push(("patch_embed".to_string(), x.clone()));
        for (i, stage) in self.stages.iter().enumerate() {
            for (j, block) in stage.blocks.iter().enumerate() {
                let (y, op) = block.forward_t(&x, mode.is_train(), &mut rng)?;
                acts.push((format!("layers.{i}.blocks.{j}.op"), op));
                x = y;
            }
            if let Some(ds) = &stage.downsample {
                x = ds.forward(&x)?;
            }
            acts.push((format!("layers.{i}"), x.clone()));
        }
        let y = depth_to_space_dcr(&x.permute((0, 3, 1, 2))?.contiguous()?, 4)?;
        Ok((y, acts))
    }
}

impl Encoder for VmambaEncoder {
    fn forward_t(&self, images: &Tensor, mode: Mode) -> Result<Tensor> {
        Ok(self.forward_traced(images, mode)?.0)
    }

    fn out_channels(&self) -> usize {
        self.out_channels
    }

    fn stride(&self) -> usize {
        self.stride
    }

    fn in_channels(&self) -> usize {
        3
    }

    fn input_multiple(&self) -> usize {
        self.multiple
    }
}

#[cfg(test)]
mod key_table_tests {
    #![allow(clippy::unwrap_used)]
    use xpoint_nn::checkpoint::KeyTable;

    #[test]
    fn vmamba_preset() {
        let t = KeyTable::preset("vmamba").unwrap();
        let ours = "layers.0.blocks.0.op.x_proj_weight";
        assert_eq!(t.map(ours).unwrap(), ours);
        assert_eq!(t.map(&format!("backbone.{ours}")).unwrap(), ours);
        assert_eq!(
            t.map("backbone.patch_embed.5.weight").unwrap(),
            "patch_embed.5.weight"
        );
        assert_eq!(
            t.map("backbone.layers.2.blocks.1.self_attention.A_logs")
                .unwrap(),
            "layers.2.blocks.1.op.A_logs"
        );
        assert_eq!(
            t.map("layers.1.blocks.0.ln_1.bias").unwrap(),
            "layers.1.blocks.0.norm.bias"
        );
        for k in [
            "decode_head.conv_seg.weight",
            "auxiliary_head.bn.num_batches_tracked",
            "backbone.outnorm3.weight",
        ] {
            assert!(t.map(k).is_none(), "{k}");
        }
    }
}
