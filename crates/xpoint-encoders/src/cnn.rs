//! The MultiPoint/SuperPoint VGG-style CNN encoder (SuperPoint, DeTone et al. 2018; MultiPoint,
//! Achermann et al. 2020), as configured by XPoint (arXiv 2411.07430), fidelity §4.2.
//!
//! Shapes: `B×C₀×H×W → B×C_last×H/s×W/s` with `channels = [C₀, C₁, …, C_last]`, one stage per
//! consecutive pair, a 2×2 max pool after every stage but the last, so `s = 2^(stages−1)`
//! (8 for the default `[1, 64, 64, 128, 128]`). Each stage is two units of
//! `pad 1 → conv 3×3 (bias) → ReLU → BN` (`bn_first`: BN before ReLU). Parameter names follow
//! the reference's `nn.Sequential` indices (`encoder.1.weight`, `encoder.3.running_mean`, …) so
//! that its checkpoints load as they are.

use std::path::PathBuf;

use candle_core::Tensor;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};
use xpoint_nn::registry::EncoderConfig;
use xpoint_nn::traits::Encoder;
use xpoint_nn::NetContext;
use xpoint_nn::{
    conv_block_eval_pooled, max_pool2d, relu, BatchNorm2d, Conv2d, Mode, ParamStore, Post, Scope,
};

/// Configuration of the `cnn` encoder.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CnnEncoderConfig {
    /// Channels, input first, one stage per consecutive pair (reference channel_version 0:
    /// `[1, 64, 64, 128, 128]`; 1: `[1, 32, 64, 96, 128]`; 2: `[1, 8, 16, 32, 64]`).
    pub channels: Vec<usize>,
    /// Reflection (true) or zero (false) 1-px padding before every convolution.
    pub reflection_pad: bool,
    /// Batch norm after every convolution.
    pub batch_norm: bool,
    /// Batch norm before the ReLU instead of after it.
    pub bn_first: bool,
    /// A safetensors checkpoint with the reference's key names (`encoder.1.weight`, …).
    pub weights: Option<PathBuf>,
}

impl Default for CnnEncoderConfig {
    fn default() -> Self {
        CnnEncoderConfig {
            channels: vec![1, 64, 64, 128, 128],
            reflection_pad: true,
            batch_norm: true,
            bn_first: false,
            weights: None,
        }
    }
}

xpoint_core::component! {
    name: "cnn",
    summary: "MultiPoint/SuperPoint VGG encoder, stride 8 (fidelity §4.2)",
    example: "type: cnn\nchannels: [1, 64, 64, 128, 128]\nreflection_pad: true\n",
    impl EncoderConfig for CnnEncoderConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            if self.channels.len() < 2 || self.channels.len() > 8 {
                return Err(Error::invalid(
                    "channels",
                    format!("{:?}", self.channels),
                    "need between 2 and 8 entries (input channels, then one per stage)",
                ));
            }
            if self.channels.contains(&0) {
                return Err(Error::invalid(
                    "channels",
                    format!("{:?}", self.channels),
                    "every entry must be positive",
                ));
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Encoder>> {
            self.validate(ctx)?;
            let store = ctx.store(0);
            let enc = CnnEncoder::new(self, &store.scope("encoder"), store.clone())?;
            ctx.load_component_weights(&store, "encoder", self.weights.as_deref())?;
            Ok(Box::new(enc))
        }
    }
}

/// One `pad → conv → ReLU/BN` unit.
#[derive(Debug)]
struct Unit {
    conv: Conv2d,
    bn: Option<BatchNorm2d>,
    /// Max pool 2×2 after this unit (the last unit of every stage but the last).
    pool: bool,
}

/// The CNN encoder (see the module docs for shapes and names).
#[derive(Debug)]
pub struct CnnEncoder {
    units: Vec<Unit>,
    reflection_pad: bool,
    bn_first: bool,
    in_channels: usize,
    out_channels: usize,
    stride: usize,
    store: ParamStore,
}

impl CnnEncoder {
    /// Creates the layers under `scope` (normally `store.scope("encoder")`); `store` is kept so
    /// that [`CnnEncoder::params`] can reach the variables.
    pub fn new(cfg: &CnnEncoderConfig, scope: &Scope, store: ParamStore) -> Result<Self> {
        cfg.validate(&BuildContext::default())?;
        let stages = cfg.channels.len() - 1;
        let pad = usize::from(!cfg.reflection_pad);
        let mut units = Vec::new();
        let mut idx = 0usize;
        for s in 0..stages {
            let (cin, cout) = (cfg.channels[s], cfg.channels[s + 1]);
            for u in 0..2 {
                idx += 1; // the padding module
                let conv =
                    scope
                        .pp(idx)
                        .conv2d(if u == 0 { cin } else { cout }, cout, 3, pad, true)?;
                idx += 1;
                let bn = if cfg.batch_norm {
                    let bn_idx = if cfg.bn_first { idx } else { idx + 1 };
                    idx += 2;
                    Some(scope.pp(bn_idx).batch_norm(cout)?)
                } else {
                    idx += 1;
                    None
                };
                units.push(Unit {
                    conv,
                    bn,
                    pool: u == 1 && s + 1 < stages,
                });
            }
            if s + 1 < stages {
                idx += 1; // the pooling module
            }
        }
        Ok(CnnEncoder {
            units,
            reflection_pad: cfg.reflection_pad,
            bn_first: cfg.bn_first,
            in_channels: cfg.channels[0],
            out_channels: cfg.channels[stages],
            stride: 1 << (stages - 1),
            store,
        })
    }

    /// The parameter store holding this encoder's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }
}

impl Encoder for CnnEncoder {
    fn forward_t(&self, images: &Tensor, mode: Mode) -> Result<Tensor> {
        let train = mode.is_train();
        let (_, c, h, w) = images.dims4().map_err(|_| Error::SizeMismatch {
            what: format!(
                "cnn encoder: images must be B×C×H×W, got {:?}",
                images.dims()
            ),
        })?;
        if c != self.in_channels
            || h % self.stride != 0
            || w % self.stride != 0
            || h < self.stride
            || w < self.stride
        {
            return Err(Error::SizeMismatch {
                what: format!(
                    "cnn encoder: needs {} channel(s) and sizes that are positive multiples of {}, got {:?}",
                    self.in_channels,
                    self.stride,
                    images.dims()
                ),
            });
        }
        let mut x = images.clone();
        for unit in &self.units {
            if !train {
                // Inference: one fused pass per unit (same values, no autograd graph).
                let post = match (&unit.bn, self.bn_first) {
                    (Some(bn), true) => Post::BnRelu(bn),
                    (Some(bn), false) => Post::ReluBn(bn),
                    (None, _) => Post::Relu,
                };
                let pad = usize::from(self.reflection_pad);
                x = conv_block_eval_pooled(&x, &unit.conv, pad, post, unit.pool)?;
                continue;
            }
            // Training: padding, bias and ReLU fused into the convolution and batch-norm ops.
            x = unit
                .conv
                .forward_padded(&x, usize::from(self.reflection_pad))?;
            x = match (&unit.bn, self.bn_first) {
                (Some(bn), true) => relu(&bn.forward_t(&x, train)?)?,
                (Some(bn), false) => bn.forward_relu_t(&x, train)?,
                (None, _) => relu(&x)?,
            };
            if unit.pool {
                x = max_pool2d(&x, 2, 2, 0)?;
            }
        }
        Ok(x)
    }

    fn out_channels(&self) -> usize {
        self.out_channels
    }

    fn stride(&self) -> usize {
        self.stride
    }
}
