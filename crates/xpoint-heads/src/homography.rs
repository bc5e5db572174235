//! The homography regression head `cost_volume` (XPoint's RegNet, arXiv 2411.07430), fidelity §4.6
//! and §5.4, with its input channels and pooled size derived from the encoder and the crop
//! instead of the reference's hard-coded 48 channels and 256 positions (fidelity §9 item 4).
//!
//! Shapes: two feature maps `B×C×Hc×Wc` → shared `conv 3×3 C→c₁ (no bias) → BN → ReLU →
//! conv 3×3 c₁→c₂ → BN → ReLU → max pool 2` → `B×c₂×h×w` (h = Hc/2) → L2-normalise over
//! channels → cost volume `CV[i, j] = ⟨f¹_i, f²_j⟩` (`B×hw×hw`) → mean over j (`B×hw`) →
//! `dropout → linear hw→hidden → ReLU → dropout → linear hidden→8` → `B×8`.
//! Loss: mean squared error against the target corner displacements, L2-normalised to unit
//! length first (the reference's scale-free target; `normalize_target: false` regresses the
//! raw values).

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};
use xpoint_nn::registry::HomographyHeadConfig;
use xpoint_nn::traits::HomographyHead;
use xpoint_nn::{
    dropout, l2_normalize, max_pool2d, relu, BatchNorm2d, Conv2d, Linear, Mode, ParamStore, Scope,
};

/// Configuration of the `cost_volume` homography head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CostVolumeHeadConfig {
    /// Channels of the two convolutions (reference: 96, 192).
    pub channels: [usize; 2],
    /// Width of the hidden fully connected layer.
    pub hidden: usize,
    /// Dropout probability before each linear layer.
    pub dropout: f64,
    /// Training crop `[height, width]` in pixels; fixes the pooled length
    /// `(H/s/2)·(W/s/2)` (256 for the reference's 256×256 crops at stride 8).
    pub crop: [usize; 2],
    /// Normalise the target to unit length before the squared error (the reference).
    pub normalize_target: bool,
    /// A safetensors checkpoint with the reference's names (`hm_regressor.*`).
    pub weights: Option<std::path::PathBuf>,
}

impl Default for CostVolumeHeadConfig {
    fn default() -> Self {
        CostVolumeHeadConfig {
            channels: [96, 192],
            hidden: 64,
            dropout: 0.5,
            crop: [256, 256],
            normalize_target: true,
            weights: None,
        }
    }
}

impl CostVolumeHeadConfig {
    fn pooled_len(&self, stride: usize) -> Result<usize> {
        let cell = 2 * stride;
        if !self.crop[0].is_multiple_of(cell)
            || !self.crop[1].is_multiple_of(cell)
            || self.crop.contains(&0)
        {
            return Err(Error::invalid(
                "crop",
                format!("{:?}", self.crop),
                format!("must be positive multiples of 2 × the encoder stride = {cell}"),
            ));
        }
        Ok((self.crop[0] / cell) * (self.crop[1] / cell))
    }
}

xpoint_core::component! {
    name: "cost_volume",
    summary: "RegNet homography regression: shared convs, cosine cost volume, 2 FC layers (fidelity §4.6, §5.4)",
    example: "type: cost_volume\ncrop: [256, 256]\n",
    impl HomographyHeadConfig for CostVolumeHeadConfig {
        fn validate(&self, ctx: &BuildContext) -> Result<()> {
            if self.channels.contains(&0) {
                return Err(Error::invalid(
                    "channels",
                    format!("{:?}", self.channels),
                    "must be positive",
                ));
            }
            if self.hidden == 0 {
                return Err(Error::invalid("hidden", self.hidden, "must be positive"));
            }
            if !(0.0..1.0).contains(&self.dropout) {
                return Err(Error::invalid(
                    "dropout",
                    self.dropout,
                    "must lie in [0, 1)",
                ));
            }
            self.pooled_len(ctx.encoder_stride.unwrap_or(8))?;
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn HomographyHead>> {
            self.validate(ctx)?;
            let head = crate::build_head(
                ctx,
                "cost_volume",
                (3, "hm_regressor"),
                self.weights.as_deref(),
                |c, s, scope, store| CostVolumeHead::new(self, c, s, scope, store),
            )?;
            Ok(Box::new(head))
        }
    }
}

/// The cost-volume homography head (see the module docs).
#[derive(Debug)]
pub struct CostVolumeHead {
    conv1: Conv2d,
    bn1: BatchNorm2d,
    conv2: Conv2d,
    bn2: BatchNorm2d,
    fc1: Linear,
    fc2: Linear,
    dropout: f64,
    normalize_target: bool,
    store: ParamStore,
}

impl CostVolumeHead {
    /// Creates the layers under `scope` (reference names `layer1.{0,1,3,4}`, `fc.{1,4}`) for
    /// `in_channels` features at `stride`.
    pub fn new(
        cfg: &CostVolumeHeadConfig,
        in_channels: usize,
        stride: usize,
        scope: &Scope,
        store: ParamStore,
    ) -> Result<Self> {
        let pooled = cfg.pooled_len(stride)?;
        let l = scope.pp("layer1");
        let [c1, c2] = cfg.channels;
        let fc = scope.pp("fc");
        Ok(CostVolumeHead {
            conv1: l.pp(0).conv2d(in_channels, c1, 3, 1, false)?,
            bn1: l.pp(1).batch_norm(c1)?,
            conv2: l.pp(3).conv2d(c1, c2, 3, 1, false)?,
            bn2: l.pp(4).batch_norm(c2)?,
            fc1: fc.pp(1).linear(pooled, cfg.hidden)?,
            fc2: fc.pp(4).linear(cfg.hidden, 8)?,
            dropout: cfg.dropout,
            normalize_target: cfg.normalize_target,
            store,
        })
    }

    /// The parameter store holding this head's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    fn features(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        let x = relu(&self.bn1.forward_t(&self.conv1.forward(x)?, train)?)?;
        let x = relu(&self.bn2.forward_t(&self.conv2.forward(&x)?, train)?)?;
        let x = max_pool2d(&x, 2, 2, 0)?;
        l2_normalize(&x, 1, 1e-12)
    }

    /// The pooled cost volume `B×hw`: for each position of the first image, the mean cosine
    /// similarity with every position of the second.
    pub fn pooled(&self, first: &Tensor, second: &Tensor, train: bool) -> Result<Tensor> {
        if first.dims() != second.dims() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "cost_volume: features {:?} and {:?}",
                    first.dims(),
                    second.dims()
                ),
            });
        }
        let f1 = self.features(first, train)?.flatten_from(2)?;
        let f2 = self.features(second, train)?.flatten_from(2)?;
        // mean_j ⟨f¹_i, f²_j⟩ = ⟨f¹_i, mean_j f²_j⟩: one product instead of the hw×hw volume.
        let mean2 = f2.mean_keepdim(2)?;
        let pooled = f1.broadcast_mul(&mean2)?.sum(1)?;
        if pooled.dim(1)? != self.fc1.in_features() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "cost_volume: features {:?} pool to {} positions, the head was built for {} (set `crop`)",
                    first.dims(),
                    pooled.dim(1)?,
                    self.fc1.in_features()
                ),
            });
        }
        Ok(pooled)
    }
}

impl HomographyHead for CostVolumeHead {
    fn forward_t(&self, first: &Tensor, second: &Tensor, mode: Mode) -> Result<Tensor> {
        let train = mode.is_train();
        let x = self.pooled(first, second, train)?;
        let mut rng = mode.rng(0);
        let x = dropout(&x, self.dropout, train, &mut rng)?;
        let x = relu(&self.fc1.forward(&x)?)?;
        let x = dropout(&x, self.dropout, train, &mut rng)?;
        self.fc2.forward(&x)
    }

    fn loss(&self, predicted: &Tensor, target: &Tensor) -> Result<Tensor> {
        let b = predicted.dim(0)?;
        if predicted.dims() != [b, 8] || target.elem_count() != b * 8 {
            return Err(Error::SizeMismatch {
                what: format!(
                    "cost_volume loss: prediction {:?}, target {:?}, need B×8",
                    predicted.dims(),
                    target.dims()
                ),
            });
        }
        let t = target.to_dtype(DType::F32)?.reshape((b, 8))?;
        let t = if self.normalize_target {
            l2_normalize(&t, 1, 1e-12)?
        } else {
            t
        };
        Ok((predicted - t)?.sqr()?.mean_all()?)
    }
}
