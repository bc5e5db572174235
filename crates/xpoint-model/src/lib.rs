//! xpoint-model: the XPoint network assembled from config (XPoint, arXiv 2411.07430, fidelity §4.1): one encoder
//! (or one per spectrum, `model.multispectral`), the interest-point and descriptor heads, and
//! the optional homography head, all in one [`ParamStore`] under the reference's PyTorch
//! names, so that its checkpoints load directly.
//!
//! Shapes: images `B×C×H×W` (`H`, `W` multiples of [`Encoder::input_multiple`]), each of one
//! [`Spectrum`] → features `B×F×H/s×W/s` → logits `B×(s²+1)×H/s×W/s` and descriptors
//! `B×D×H/s×W/s`; the homography head maps a pair of feature maps to `B×8` corner
//! displacements.

pub mod config;
mod detector;
mod encoders;
mod learned;

use std::path::Path;

use candle_core::Tensor;

pub use config::{HeadsConfig, InputNorm, ModelConfig};
pub use detector::LearnedDetector;
pub use encoders::{OPTICAL_PREFIX, SHARED_PREFIX, THERMAL_PREFIX};
pub use learned::{LearnedDetectorConfig, ModelSection};
pub use xpoint_heads::extract::{box_nms, extract_keypoints, sample_descriptors, ExtractConfig};

use encoders::Encoders;
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result, Spectrum};
use xpoint_nn::checkpoint::{import_into, read_checkpoint, ImportReport, KeyRule, KeyTable};
use xpoint_nn::traits::{DescriptorHead, Encoder, HomographyHead, InterestPointHead};
use xpoint_nn::{Mode, NetContext, ParamStore};

// The sub-passes of a model's pass, each with randomness of its own (see `Mode::derive`).
const STREAM_FIRST: u64 = 1;
const STREAM_SECOND: u64 = 2;
const STREAM_INTEREST_POINT: u64 = 4;
const STREAM_DESCRIPTOR: u64 = 5;
const STREAM_HOMOGRAPHY: u64 = 6;

// MagicLeap's names onto the `cnn` encoder and `cell65` / `dense` heads built without batch
// norms and with zero padding (encoder modules: pad, conv, ReLU per unit, a pool after each
// stage but the last).
xpoint_nn::register_key_table!(
    "superpoint",
    "MagicLeap's SuperPoint (`conv1a` … `convDb`) as the no-batch-norm CNN model",
    [
        KeyRule::strip("module."),
        KeyRule::rename("conv1a.", "encoder.1."),
        KeyRule::rename("conv1b.", "encoder.4."),
        KeyRule::rename("conv2a.", "encoder.8."),
        KeyRule::rename("conv2b.", "encoder.11."),
        KeyRule::rename("conv3a.", "encoder.15."),
        KeyRule::rename("conv3b.", "encoder.18."),
        KeyRule::rename("conv4a.", "encoder.22."),
        KeyRule::rename("conv4b.", "encoder.25."),
        KeyRule::rename("convPa.", "detector_head_convolutions.1."),
        KeyRule::rename("convPb.", "detector_head_convolutions.4."),
        KeyRule::rename("convDa.", "descriptor_head_convolutions.1."),
        KeyRule::rename("convDb.", "descriptor_head_convolutions.4."),
    ]
);

/// What the network computes for one batch of images of one spectrum.
#[derive(Debug)]
pub struct Outputs {
    /// Encoder features `B×F×Hc×Wc`.
    pub features: Tensor,
    /// Interest-point logits `B×(s²+1)×Hc×Wc`.
    pub logits: Tensor,
    /// Dense descriptors `B×D×Hc×Wc`.
    pub descriptors: Tensor,
}

/// What the network computes for a batch of pairs.
#[derive(Debug)]
pub struct PairOutputs {
    /// The first spectrum's outputs.
    pub first: Outputs,
    /// The second spectrum's outputs.
    pub second: Outputs,
    /// Predicted corner displacements `B×8`, when the model has a homography head.
    pub homography: Option<Tensor>,
}

/// The assembled network (see the module docs).
#[derive(Debug)]
pub struct XPointModel {
    store: ParamStore,
    encoders: Encoders,
    interest_point: Box<dyn InterestPointHead>,
    descriptor: Box<dyn DescriptorHead>,
    homography: Option<Box<dyn HomographyHead>>,
    hom_grad_to_encoder: bool,
    input_norm: InputNorm,
}

impl XPointModel {
    /// Builds the encoder(s), then the heads on their channels and stride, into one store
    /// (that of `ctx.params()` when given, else a new one seeded from `ctx.seed`).
    pub fn build(cfg: &ModelConfig, ctx: &BuildContext) -> Result<Self> {
        let store = ctx.params().unwrap_or_else(|| ParamStore::new(ctx.seed));
        let mut ctx = ctx.clone();
        ctx.set_params(store.clone());
        let encoders = Encoders::build(cfg, &ctx, &store)?;
        ctx.encoder_channels = Some(encoders.first().out_channels());
        ctx.encoder_stride = Some(encoders.first().stride());
        let interest_point = cfg.heads.interest_point.checked_build(&ctx)?;
        let descriptor = cfg.heads.descriptor.checked_build(&ctx)?;
        let homography = match &cfg.heads.homography {
            Some(h) => Some(h.checked_build(&ctx)?),
            None => None,
        };
        Ok(XPointModel {
            store,
            encoders,
            interest_point,
            descriptor,
            homography,
            hom_grad_to_encoder: cfg.hom_head_grad_to_encoder,
            input_norm: cfg.input_norm,
        })
    }

    /// Every variable of the model, under the reference's names.
    pub fn store(&self) -> &ParamStore {
        &self.store
    }

    /// The encoder: the shared one, or a multispectral model's optical one (both are built
    /// from one config, so their sizes agree).
    pub fn encoder(&self) -> &dyn Encoder {
        self.encoders.first()
    }

    /// The encoder that images of `spectrum` go through.
    pub fn encoder_for(&self, spectrum: Spectrum) -> &dyn Encoder {
        self.encoders.get(spectrum)
    }

    /// Whether each spectrum has an encoder of its own (`model.multispectral`).
    pub fn is_multispectral(&self) -> bool {
        matches!(self.encoders, Encoders::PerSpectrum { .. })
    }

    /// Whether the store entry `name` belongs to an encoder (`encoder.*`, or
    /// `encoder_optical.*` and `encoder_thermal.*`).
    pub fn is_encoder_variable(&self, name: &str) -> bool {
        self.encoders.prefixes().iter().any(|p| {
            name.strip_prefix(p)
                .is_some_and(|rest| rest.starts_with('.'))
        })
    }

    /// The interest-point head (its loss included).
    pub fn interest_point(&self) -> &dyn InterestPointHead {
        self.interest_point.as_ref()
    }

    /// The descriptor head (its loss included).
    pub fn descriptor(&self) -> &dyn DescriptorHead {
        self.descriptor.as_ref()
    }

    /// The homography head, if configured.
    pub fn homography(&self) -> Option<&dyn HomographyHead> {
        self.homography.as_deref()
    }

    /// Loads the whole model from a checkpoint: our safetensors, or a reference PyTorch
    /// `.pth` (through the `xpoint` key table). Every variable must be present.
    pub fn load_weights(&self, path: &Path) -> Result<ImportReport> {
        let ckpt = read_checkpoint(path)?;
        let report = import_into(&self.store, &ckpt, &KeyTable::preset("xpoint")?)?;
        self.check_complete(path, &report)?;
        Ok(report)
    }

    /// An error when an import from the checkpoint at `path` left some of the model's tensors
    /// missing: what is missing and left over, by name, and the likely cause when one encoder
    /// layout (shared, or one per spectrum) meets the other.
    pub fn check_complete(&self, path: &Path, report: &ImportReport) -> Result<()> {
        if report.missing.is_empty() {
            Ok(())
        } else {
            Err(incomplete(path, report, self.is_multispectral()))
        }
    }

    /// Saves the whole model to a safetensors checkpoint, atomically.
    pub fn save_weights(&self, path: &Path) -> Result<()> {
        self.store.save(path)
    }

    /// A batch through the shared encoder (a multispectral model needs each image's spectrum:
    /// [`forward_as`](Self::forward_as)); `mode` selects batch statistics and drop path and
    /// gives their randomness (the encoder and each head draw from their own streams).
    pub fn forward_t(&self, images: &Tensor, mode: Mode) -> Result<Outputs> {
        if self.is_multispectral() {
            return Err(Error::msg(
                "a multispectral model needs the spectrum of each image (forward_as)",
            ));
        }
        let b = images.dims().first().copied().unwrap_or(0);
        self.forward_as(images, &vec![Spectrum::Optical; b], mode)
    }

    /// A batch whose image `i` is of `spectra[i]`, which picks its encoder in a multispectral
    /// model (a mixed batch is split by spectrum for the encoders, and the heads see it
    /// whole, as in the reference); a shared encoder takes every image alike. Gray
    /// (1-channel) batches are repeated to the encoder's channels, as the reference feeds its
    /// RGB encoders.
    pub fn forward_as(&self, images: &Tensor, spectra: &[Spectrum], mode: Mode) -> Result<Outputs> {
        let (_, c, h, w) = images.dims4().map_err(|_| Error::SizeMismatch {
            what: format!("model input: expected B×C×H×W, got {:?}", images.dims()),
        })?;
        let want = self.encoder().in_channels();
        let repeated;
        let images = if c == 1 && want > 1 {
            repeated = images.repeat((1, want, 1, 1))?;
            &repeated
        } else {
            images
        };
        let c = images.dim(1)?;
        let m = self.encoder().input_multiple();
        if c != want || h % m != 0 || w % m != 0 || h == 0 || w == 0 {
            return Err(Error::SizeMismatch {
                what: format!(
                    "model input {:?}: the encoder needs {} channel(s) and a non-empty size \
                     that is a multiple of {m}",
                    images.dims(),
                    self.encoder().in_channels()
                ),
            });
        }
        let normalised;
        let images = match self.input_norm {
            InputNorm::None => images,
            InputNorm::PerImage => {
                normalised = per_image_standardised(images)?;
                &normalised
            }
        };
        let features = self.encoders.forward(images, spectra, mode)?;
        let logits = self
            .interest_point
            .forward_t(&features, mode.derive(STREAM_INTEREST_POINT))?;
        let descriptors = self
            .descriptor
            .forward_t(&features, mode.derive(STREAM_DESCRIPTOR))?;
        Ok(Outputs {
            features,
            logits,
            descriptors,
        })
    }

    /// A batch of pairs, the first images optical and the second thermal. Each slot goes
    /// through the network on its own, so that batch-norm statistics (and their running
    /// averages) are per spectrum, as in the reference (fidelity §9 item 26); the homography
    /// head sees both feature maps, detached unless `hom_head_grad_to_encoder` is set
    /// (fidelity §9 item 2).
    pub fn forward_pair(&self, first: &Tensor, second: &Tensor, mode: Mode) -> Result<PairOutputs> {
        let b = first.dims().first().copied().unwrap_or(0);
        let (optical, thermal) = (vec![Spectrum::Optical; b], vec![Spectrum::Thermal; b]);
        self.forward_pair_as(first, second, [&optical, &thermal], mode)
    }

    /// [`forward_pair`](Self::forward_pair) with the spectrum of each image of each slot
    /// given (training with `random_pairs`, where either slot may hold either spectrum); see
    /// [`forward_as`](Self::forward_as).
    pub fn forward_pair_as(
        &self,
        first: &Tensor,
        second: &Tensor,
        spectra: [&[Spectrum]; 2],
        mode: Mode,
    ) -> Result<PairOutputs> {
        if first.dims() != second.dims() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "model pair: first {:?} and second {:?} differ",
                    first.dims(),
                    second.dims()
                ),
            });
        }
        let a = self.forward_as(first, spectra[0], mode.derive(STREAM_FIRST))?;
        let b = self.forward_as(second, spectra[1], mode.derive(STREAM_SECOND))?;
        let homography = match &self.homography {
            Some(head) => {
                let (fa, fb) = if self.hom_grad_to_encoder {
                    (a.features.clone(), b.features.clone())
                } else {
                    (a.features.detach(), b.features.detach())
                };
                Some(head.forward_t(&fa, &fb, mode.derive(STREAM_HOMOGRAPHY))?)
            }
            None => None,
        };
        Ok(PairOutputs {
            first: a,
            second: b,
            homography,
        })
    }

    /// Full-resolution keypoint probabilities `B×H×W` of a batch (eval mode).
    pub fn probabilities(&self, logits: &Tensor) -> Result<Tensor> {
        self.interest_point.probabilities(logits)
    }
}

/// Each image of a `B×C×H×W` batch shifted and scaled to zero mean and unit standard
/// deviation over its `C×H×W` values; a flat image (σ below 1e-6 of the unit range) is only
/// shifted, so that it stays flat instead of amplifying rounding noise.
fn per_image_standardised(x: &Tensor) -> Result<Tensor> {
    let b = x.dim(0)?;
    let flat = x.reshape((b, ()))?;
    let mean = flat.mean_keepdim(1)?;
    let centred = flat.broadcast_sub(&mean)?;
    let std = centred.sqr()?.mean_keepdim(1)?.sqrt()?;
    let scale = std.maximum(1e-6)?.recip()?;
    let scale = std.ge(1e-6)?.where_cond(&scale, &std.ones_like()?)?;
    Ok(centred.broadcast_mul(&scale)?.reshape(x.dims())?)
}

/// The error of a checkpoint that lacks some of the model's tensors: what is missing and what
/// is left over, by name, and the likely cause when one encoder layout meets the other.
fn incomplete(path: &Path, report: &ImportReport, multispectral: bool) -> Error {
    let list = |names: &[String]| {
        const SHOWN: usize = 8;
        let mut s = names
            .iter()
            .take(SHOWN)
            .cloned()
            .collect::<Vec<_>>()
            .join(", ");
        if names.len() > SHOWN {
            s.push_str(&format!(", … and {} more", names.len() - SHOWN));
        }
        s
    };
    let mut reason = format!(
        "the model needs {} tensor(s) the checkpoint lacks ({})",
        report.missing.len(),
        list(&report.missing)
    );
    if !report.unused.is_empty() {
        reason.push_str(&format!(
            "; the checkpoint has {} tensor(s) the model does not ({})",
            report.unused.len(),
            list(&report.unused)
        ));
    }
    let has = |p: &str| {
        report
            .unused
            .iter()
            .any(|n| n.starts_with(&format!("{p}.")))
    };
    if multispectral && has(SHARED_PREFIX) {
        reason.push_str(
            "; the checkpoint holds one shared encoder (`encoder.*`): set \
             `model.multispectral: false`",
        );
    } else if !multispectral && (has(OPTICAL_PREFIX) || has(THERMAL_PREFIX)) {
        reason.push_str(
            "; the checkpoint holds an encoder per spectrum (`encoder_optical.*`, \
             `encoder_thermal.*`): set `model.multispectral: true`",
        );
    }
    Error::Checkpoint {
        path: path.to_path_buf(),
        key: report.missing[0].clone(),
        reason,
    }
}

#[cfg(test)]
mod input_norm_tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn each_image_gets_zero_mean_and_unit_deviation_and_flat_ones_stay_flat() {
        let x = Tensor::new(
            &[1f32, 2., 3., 4., 0.5, 0.5, 0.5, 0.5],
            &candle_core::Device::Cpu,
        )
        .unwrap()
        .reshape((2, 1, 2, 2))
        .unwrap();
        let y = per_image_standardised(&x).unwrap();
        assert_eq!(y.dims(), x.dims());
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let s = 1.25f32.sqrt();
        for (got, want) in v[..4].iter().zip([-1.5 / s, -0.5 / s, 0.5 / s, 1.5 / s]) {
            assert!((got - want).abs() < 1e-6, "{v:?}");
        }
        assert_eq!(&v[4..], &[0.0; 4]);
    }
}

#[cfg(test)]
mod key_table_tests {
    #![allow(clippy::unwrap_used)]
    use xpoint_nn::checkpoint::KeyTable;

    #[test]
    fn superpoint_names_map_onto_the_cnn_model() {
        let t = KeyTable::preset("superpoint").unwrap();
        assert_eq!(t.map("conv1a.weight").unwrap(), "encoder.1.weight");
        assert_eq!(t.map("conv4b.bias").unwrap(), "encoder.25.bias");
        assert_eq!(
            t.map("module.convDb.weight").unwrap(),
            "descriptor_head_convolutions.4.weight"
        );
        assert_eq!(
            t.map("convPa.bias").unwrap(),
            "detector_head_convolutions.1.bias"
        );
    }
}
