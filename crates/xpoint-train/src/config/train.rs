//! The `train` section (stage B, fidelity §6.2–§6.4). Defaults are the shipped XPoint-EXP1 training
//! config (fidelity §6.4), kept in the `Default` impls below; the paper's values are noted where
//! they differ.

use serde::{Deserialize, Serialize};

use xpoint_core::{Error, Result};
use xpoint_geometry::HomographyParams;

/// Training settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Passes over the training set (3000); ignored when `steps` is set.
    pub epochs: usize,
    /// Optimiser steps to run in total; overrides `epochs` when set.
    pub steps: Option<usize>,
    /// Pairs per forward pass (16; the paper says 32).
    pub batch_size: usize,
    /// Forward passes whose gradients are summed into one optimiser step (1).
    pub accumulate: usize,
    /// Learning rate (1e-4; the paper says 1e-3).
    pub lr: f64,
    /// Weight decay (0).
    pub weight_decay: f64,
    /// Decoupled weight decay (AdamW) instead of L2 added to the gradient (Adam).
    pub decoupled_weight_decay: bool,
    /// Learning-rate schedule over optimiser steps (constant, as shipped).
    pub lr_schedule: LrScheduleConfig,
    /// Linear warm-up steps (0).
    pub warmup_steps: usize,
    /// Crop size `[height, width]`, floored to the encoder's input multiple (256×256).
    pub crop: [usize; 2],
    /// Random same/cross-spectrum pairs (false, as shipped; the paper says true).
    pub random_pairs: bool,
    /// The reference's `single_image` mode: each sample is made from one image of the pair,
    /// the first or second modality's at random, with its labels, in both slots (then one
    /// slot is warped as usual); false pairs the two spectra (as shipped).
    pub single_image: bool,
    /// Upscale a pair with a side under this many pixels (bilinear, labels scaled with it)
    /// so that both sides reach it, before the crop: the reference does this for ReDFeat
    /// datasets, to its crop height (fidelity §6.1); 0 = off, a short image is padded.
    pub upscale_to: usize,
    /// With `upscale_to`: the reference's mix-up of label axes when scaling (fidelity §9
    /// item 18); false scales each axis by its own factor.
    pub upscale_mixed_axes: bool,
    /// Warp one random slot of each pair (true).
    pub homographic: bool,
    /// Parameters of the training homographies; keys left out take the shipped values.
    #[serde(deserialize_with = "over_train_homographies")]
    pub homographies: HomographyParams,
    /// Reflect-101 border when warping (true), else black.
    pub border_reflect: bool,
    /// Valid-mask erosion is twice this (0).
    pub valid_border_margin: usize,
    /// Photometric augmentation; absent = off, as shipped (`photometric: {}` turns it on
    /// with the reference's ranges).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub photometric: Option<PhotometricConfig>,
    /// Descriptor-loss weight λ (1).
    pub lambda: f64,
    /// Homography-loss weight γ (1).
    pub gamma: f64,
    /// The reference's quirk of giving the warped image its unwarped labels (fidelity §9 item 1);
    /// false moves them with the image.
    pub unwarped_labels: bool,
    /// The reference's quirk of keeping label sets in their slots when `random_pairs` swaps
    /// the images (fidelity §9 item 19); false lets the labels follow their image.
    pub labels_stay_in_slot: bool,
    /// The reference's raw, direction-dependent homography target (fidelity §9 item 3); false
    /// uses `H_gt` with perspective division, normalised.
    pub raw_homography_target: bool,
    /// Fraction of pairs held out for a validation loss (0 = none).
    pub validation_fraction: f64,
    /// Validation-loss interval in steps (0 = only at the end).
    pub validate_every: usize,
    /// Checkpoint interval in steps (500).
    pub checkpoint_every: usize,
    /// Checkpoints kept (3).
    pub keep_checkpoints: usize,
    /// Encoder frozen for this many steps (fine-tuning from `--init`; 0).
    pub freeze_encoder_steps: usize,
    /// Seed of data order, crops, augmentation and the validation split.
    pub seed: u64,
    /// Refuse to start when a step's estimated peak memory exceeds the machine's available
    /// memory (true). Written out only when false: it protects the machine and changes no
    /// result, so it stays out of the resolved config that keys cached results.
    #[serde(skip_serializing_if = "is_true")]
    pub memory_check: bool,
}

fn is_true(v: &bool) -> bool {
    *v
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            epochs: 3000,
            steps: None,
            batch_size: 16,
            accumulate: 1,
            lr: 1.0e-4,
            weight_decay: 0.0,
            decoupled_weight_decay: false,
            lr_schedule: LrScheduleConfig::Constant,
            warmup_steps: 0,
            crop: [256, 256],
            random_pairs: false,
            single_image: false,
            upscale_to: 0,
            upscale_mixed_axes: false,
            homographic: true,
            homographies: train_homographies(),
            border_reflect: true,
            valid_border_margin: 0,
            photometric: None,
            lambda: 1.0,
            gamma: 1.0,
            unwarped_labels: false,
            labels_stay_in_slot: false,
            raw_homography_target: false,
            validation_fraction: 0.0,
            validate_every: 0,
            checkpoint_every: 500,
            keep_checkpoints: 3,
            freeze_encoder_steps: 0,
            seed: 0,
            memory_check: true,
        }
    }
}

impl TrainConfig {
    /// Cheap range checks; errors name the key.
    pub fn validate(&self) -> Result<()> {
        let pos = |k: &str, v: usize| {
            if v == 0 {
                Err(Error::invalid(k, v, "must be positive"))
            } else {
                Ok(())
            }
        };
        pos("batch_size", self.batch_size)?;
        pos("accumulate", self.accumulate)?;
        pos("crop", self.crop[0].min(self.crop[1]))?;
        pos("checkpoint_every", self.checkpoint_every)?;
        pos("keep_checkpoints", self.keep_checkpoints)?;
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return Err(Error::invalid("lr", self.lr, "must be positive"));
        }
        if !(self.weight_decay.is_finite() && self.weight_decay >= 0.0) {
            return Err(Error::invalid(
                "weight_decay",
                self.weight_decay,
                "must be >= 0",
            ));
        }
        self.lr_schedule.validate()?;
        if self.single_image && self.random_pairs {
            return Err(Error::invalid(
                "random_pairs",
                true,
                "has no effect with single_image (both slots hold one image)",
            ));
        }
        if !(0.0..1.0).contains(&self.validation_fraction) {
            return Err(Error::invalid(
                "validation_fraction",
                self.validation_fraction,
                "must be in [0, 1)",
            ));
        }
        self.homographies.validate()
    }
}

/// Learning-rate schedule over optimiser steps (counted after `warmup_steps`). The reference
/// has a scheduler that is off in every shipped config: `ExponentialLR` with γ 0.89 or
/// `StepLR` with step 2 and γ 0.89, both stepped once per epoch (fidelity §6.3).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "type", rename_all = "snake_case", deny_unknown_fields)]
pub enum LrScheduleConfig {
    /// The base rate throughout.
    Constant,
    /// Multiply by `gamma` every `step_size` optimiser steps (the reference's `StepLR` counts
    /// epochs: its step 2 is `step_size` = 2 epochs' steps).
    Step {
        /// Optimiser steps between decays.
        step_size: usize,
        /// Decay factor.
        gamma: f64,
    },
    /// Cosine annealing to `min_lr` over the run.
    Cosine {
        /// Final rate.
        min_lr: f64,
    },
    /// Multiply by `gamma` every `every` optimiser steps: the reference's `ExponentialLR`,
    /// stepped once per epoch.
    Exponential {
        /// Decay factor, in (0, 1] (0.89, the reference's).
        #[serde(default = "exponential_gamma")]
        gamma: f64,
        /// Optimiser steps per decay; absent: one epoch's steps, `ceil(training pairs /
        /// (batch_size · accumulate))`, as the reference.
        #[serde(default)]
        every: Option<usize>,
    },
}

/// The reference's `ExponentialLR` factor.
fn exponential_gamma() -> f64 {
    0.89
}

impl LrScheduleConfig {
    /// Range checks; errors name the key.
    pub fn validate(&self) -> Result<()> {
        let factor = |gamma: f64, upper: bool| {
            if gamma.is_finite() && gamma > 0.0 && (!upper || gamma <= 1.0) {
                return Ok(());
            }
            let range = if upper {
                "must be in (0, 1]"
            } else {
                "must be positive"
            };
            Err(Error::invalid("lr_schedule.gamma", gamma, range))
        };
        match *self {
            LrScheduleConfig::Constant => Ok(()),
            LrScheduleConfig::Step { step_size, gamma } => {
                if step_size == 0 {
                    return Err(Error::invalid(
                        "lr_schedule.step_size",
                        step_size,
                        "must be positive",
                    ));
                }
                factor(gamma, false)
            }
            LrScheduleConfig::Cosine { min_lr } => {
                if min_lr.is_finite() && min_lr >= 0.0 {
                    Ok(())
                } else {
                    Err(Error::invalid("lr_schedule.min_lr", min_lr, "must be >= 0"))
                }
            }
            LrScheduleConfig::Exponential { gamma, every } => {
                if every == Some(0) {
                    return Err(Error::invalid("lr_schedule.every", 0, "must be positive"));
                }
                factor(gamma, true)
            }
        }
    }
}

/// Photometric augmentation (fidelity §6.2 step 5): primitives applied in random order to each
/// slot independently. Ranges are the reference's, on images in `[0, 1]`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PhotometricConfig {
    /// Brightness shift δ ~ U(−b, b) (0.15).
    pub brightness: f64,
    /// Contrast factor about the mean ~ U(lo, hi) ([0.3, 1.8]).
    pub contrast: [f64; 2],
    /// Salt-and-pepper probability ~ U(0, p) (0.0035).
    pub speckle: f64,
    /// Gaussian noise σ ~ U(0, s) (0.06).
    pub gaussian_noise: f64,
    /// Shade ellipses (20).
    pub shade_ellipses: usize,
    /// Shade transparency range ([-0.5, 0.8]).
    pub shade_transparency: [f64; 2],
    /// Shade blur kernel range, made odd ([50, 100)).
    pub shade_kernel: [usize; 2],
    /// Largest motion-blur kernel (3).
    pub motion_blur_max_kernel: usize,
}

impl Default for PhotometricConfig {
    fn default() -> Self {
        PhotometricConfig {
            brightness: 0.15,
            contrast: [0.3, 1.8],
            speckle: 0.0035,
            gaussian_noise: 0.06,
            shade_ellipses: 20,
            shade_transparency: [-0.5, 0.8],
            shade_kernel: [50, 100],
            motion_blur_max_kernel: 3,
        }
    }
}

/// The training homographies of the shipped configs (fidelity §6.4).
pub fn train_homographies() -> HomographyParams {
    HomographyParams {
        scaling_amplitude: 0.2,
        perspective_amplitude_x: 0.2,
        perspective_amplitude_y: 0.2,
        patch_ratio: 0.85,
        max_angle: 1.57,
        allow_artifacts: true,
        translation_overflow: 0.05,
        ..Default::default()
    }
}

/// The keys a user wrote, on [`train_homographies`].
fn over_train_homographies<'de, D: serde::Deserializer<'de>>(
    d: D,
) -> std::result::Result<HomographyParams, D::Error> {
    xpoint_core::config::overlay_on(d, train_homographies())
}
