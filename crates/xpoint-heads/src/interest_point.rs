//! The interest-point head `cell65` and its detector loss (XPoint, arXiv 2411.07430; the
//! SuperPoint decoder), fidelity §4.5 and §5.1.
//!
//! Shapes: features `B×C×Hc×Wc` → logits `B×(s²+1)×Hc×Wc` (65 at stride s = 8: class
//! `s·dy + dx` for the pixel at offset (dy, dx) of its cell, then the dustbin) → probabilities
//! `B×H×W` (softmax over the classes, dustbin dropped, depth-to-space). Labels and valid masks
//! are `B×H×W` with `H = s·Hc`.
//!
//! The loss: targets per cell (`assignment`), a per-cell loss (`loss`, see
//! [`crate::detector_loss`]), cells valid only where all their pixels are, then per image the
//! sum over valid cells divided by their number (at least 1), and the mean over the batch.

use std::path::PathBuf;

use candle_core::{DType, Tensor};
use rand::Rng;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};
use xpoint_nn::registry::InterestPointHeadConfig;
use xpoint_nn::traits::InterestPointHead;
use xpoint_nn::{depth_to_space, space_to_depth, Mode, ParamStore, Scope};

use crate::conv_head::{ConvHead, ConvHeadLayout};
use crate::detector_loss::{per_cell, validate_focal, DetectorLoss, DetectorLossSettings};

/// How a cell with several keypoints becomes a target (fidelity §5.1).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Assignment {
    /// Each of the cell's `n` keypoints gets `1/(n+1e-6)`, the dustbin the rest (XPoint-EXP1).
    Soft,
    /// One of the cell's keypoints, drawn uniformly, or the dustbin when there is none (the
    /// paper's "randomly selected").
    Hard,
}

/// Configuration of the `cell65` interest-point head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Cell65HeadConfig {
    /// Channels of the 3×3 convolution.
    pub hidden: usize,
    /// Reflection (true) or zero (false) padding before the 3×3 convolution.
    pub reflection_pad: bool,
    /// Batch norm after the 3×3 convolution (false: SuperPoint's plain ReLU).
    pub batch_norm: bool,
    /// Batch norm before the ReLU instead of after it.
    pub bn_first: bool,
    /// Batch norm on the logits.
    pub final_batch_norm: bool,
    /// Cross-entropy weight of the dustbin class (0.025 in XPoint-EXP1, 1 in configs/cmt.yaml).
    pub dustbin_weight: f64,
    /// Target construction for cells with several keypoints.
    pub assignment: Assignment,
    /// The per-cell loss: `cross_entropy` (every shipped training config), `focal` or
    /// `cross_entropy_focal_blended`. The reference's loss module defaults to its focal loss
    /// with an assignment it cannot run; the shipped configs' cross-entropy is ours.
    pub loss: DetectorLoss,
    /// α of the focal loss, in (0, 1] (0.25).
    pub focal_alpha: f64,
    /// γ of the focal loss, >= 0 (2).
    pub focal_gamma: f64,
    /// A safetensors checkpoint with the reference's names (`detector_head_convolutions.*`).
    pub weights: Option<PathBuf>,
}

impl Default for Cell65HeadConfig {
    fn default() -> Self {
        Cell65HeadConfig {
            hidden: 256,
            reflection_pad: true,
            batch_norm: true,
            bn_first: false,
            final_batch_norm: true,
            dustbin_weight: 0.025,
            assignment: Assignment::Soft,
            loss: DetectorLoss::CrossEntropy,
            focal_alpha: 0.25,
            focal_gamma: 2.0,
            weights: None,
        }
    }
}

xpoint_core::component! {
    name: "cell65",
    summary: "SuperPoint interest-point head: 64 cell classes + dustbin, soft/hard targets, cross-entropy or focal loss (fidelity §4.5, §5.1)",
    example: "type: cell65\ndustbin_weight: 0.025\nassignment: soft\nloss: cross_entropy\n",
    impl InterestPointHeadConfig for Cell65HeadConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            if self.hidden == 0 {
                return Err(Error::invalid("hidden", self.hidden, "must be positive"));
            }
            if !(self.dustbin_weight.is_finite() && self.dustbin_weight >= 0.0) {
                return Err(Error::invalid(
                    "dustbin_weight",
                    self.dustbin_weight,
                    "must be finite and >= 0",
                ));
            }
            validate_focal(self.focal_alpha, self.focal_gamma)
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn InterestPointHead>> {
            self.validate(ctx)?;
            let head = crate::build_head(
                ctx,
                "cell65",
                (1, "detector_head_convolutions"),
                self.weights.as_deref(),
                |c, s, scope, store| Cell65Head::new(self, c, s, scope, store),
            )?;
            Ok(Box::new(head))
        }
    }
}

/// The interest-point head (see the module docs).
#[derive(Debug)]
pub struct Cell65Head {
    layers: ConvHead,
    cell: usize,
    loss: DetectorLossSettings,
    assignment: Assignment,
    store: ParamStore,
}

impl Cell65Head {
    /// Creates the layers under `scope` for `in_channels` features at stride `cell`.
    pub fn new(
        cfg: &Cell65HeadConfig,
        in_channels: usize,
        cell: usize,
        scope: &Scope,
        store: ParamStore,
    ) -> Result<Self> {
        cfg.validate(&BuildContext::default())?;
        let layout = ConvHeadLayout {
            in_channels,
            hidden: cfg.hidden,
            out_channels: cell * cell + 1,
            reflection_pad: cfg.reflection_pad,
            batch_norm: cfg.batch_norm,
            bn_first: cfg.bn_first,
            final_batch_norm: cfg.final_batch_norm,
        };
        Ok(Cell65Head {
            layers: ConvHead::new(scope, layout)?,
            cell,
            loss: DetectorLossSettings {
                kind: cfg.loss,
                dustbin_weight: cfg.dustbin_weight,
                alpha: cfg.focal_alpha,
                gamma: cfg.focal_gamma,
            },
            assignment: cfg.assignment,
            store,
        })
    }

    /// The parameter store holding this head's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// `B×H×W` (or `B×1×H×W`) → `B×s²×Hc×Wc`, checking the size against the logits.
    fn to_cells(&self, map: &Tensor, hc: usize, wc: usize, what: &str) -> Result<Tensor> {
        let b = map.dim(0)?;
        let (h, w) = (hc * self.cell, wc * self.cell);
        if map.elem_count() != b * h * w {
            return Err(Error::SizeMismatch {
                what: format!(
                    "cell65 loss: {what} {:?} does not match logits at {hc}x{wc} cells ({h}x{w})",
                    map.dims()
                ),
            });
        }
        space_to_depth(&map.to_dtype(DType::F32)?.reshape((b, 1, h, w))?, self.cell)
    }

    /// One-hot targets `B×(s²+1)×Hc×Wc`: one of each cell's keypoints, drawn uniformly from
    /// `mode`'s generator, or the dustbin.
    fn hard_targets(&self, labels: &Tensor, mode: Mode) -> Result<Tensor> {
        let (b, k, hc, wc) = labels.dims4()?;
        let l = labels.flatten_all()?.to_vec1::<f32>()?;
        let n = hc * wc;
        let mut t = vec![0f32; b * (k + 1) * n];
        let mut rng = mode.rng(0);
        for bi in 0..b {
            for p in 0..n {
                let hits: Vec<usize> = (0..k).filter(|&c| l[(bi * k + c) * n + p] > 0.5).collect();
                let class = if hits.is_empty() {
                    k
                } else {
                    hits[rng.random_range(0..hits.len())]
                };
                t[(bi * (k + 1) + class) * n + p] = 1.0;
            }
        }
        Ok(Tensor::from_vec(t, (b, k + 1, hc, wc), labels.device())?)
    }
}

/// `log softmax` over dimension 1, composed of differentiable ops.
pub(crate) fn log_softmax_dim1(x: &Tensor) -> Result<Tensor> {
    let m = x.max_keepdim(1)?.detach();
    let shifted = x.broadcast_sub(&m)?;
    let lse = shifted.exp()?.sum_keepdim(1)?.log()?;
    Ok(shifted.broadcast_sub(&lse)?)
}

impl InterestPointHead for Cell65Head {
    fn forward_t(&self, features: &Tensor, mode: Mode) -> Result<Tensor> {
        self.layers.forward_t(features, mode.is_train())
    }

    fn probabilities(&self, logits: &Tensor) -> Result<Tensor> {
        let k = self.cell * self.cell;
        let p = log_softmax_dim1(logits)?.exp()?;
        let p = depth_to_space(&p.narrow(1, 0, k)?, self.cell)?;
        Ok(p.squeeze(1)?)
    }

    fn loss(&self, logits: &Tensor, labels: &Tensor, valid: &Tensor, mode: Mode) -> Result<Tensor> {
        let (b, c, hc, wc) = logits.dims4()?;
        let k = self.cell * self.cell;
        if c != k + 1 {
            return Err(Error::SizeMismatch {
                what: format!("cell65 loss: logits have {c} channels, need {}", k + 1),
            });
        }
        let labels = self.to_cells(labels, hc, wc, "labels")?;
        let valid = self
            .to_cells(valid, hc, wc, "valid mask")?
            .min_keepdim(1)?
            .squeeze(1)?;
        let target = match self.assignment {
            Assignment::Soft => {
                let n = labels.sum_keepdim(1)?;
                let t = labels.broadcast_div(&(n + 1e-6)?)?;
                let dust = (1.0 - t.sum_keepdim(1)?)?;
                Tensor::cat(&[t, dust], 1)?
            }
            Assignment::Hard => self.hard_targets(&labels, mode)?,
        };
        let logp = log_softmax_dim1(&logits.to_dtype(DType::F32)?)?;
        let cells = per_cell(&self.loss, &logp, &target, &valid)?;
        let per_image = (cells * &valid)?.sum((1, 2))?;
        let count = valid.sum((1, 2))?.maximum(1.0)?;
        Ok((per_image / count)?
            .sum_all()?
            .affine(1.0 / b as f64, 0.0)?)
    }
}
