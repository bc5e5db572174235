//! The learned detector as an ordinary registered detector, `type: learned`, for any detector
//! slot (`infer.detector`, `labels.detector`): its network, weights and extraction settings in
//! one mapping. Without a `model` of its own it runs the experiment's `model` section, which
//! the experiment hands to it through the build context ([`ModelSection`]), so the network a
//! config trains is written once.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use xpoint_core::config::defaults;
use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::{Detector, Error, Result};

use crate::{ExtractConfig, LearnedDetector, ModelConfig};

/// The experiment's `model` section, as a learned detector without a `model` of its own finds
/// it in [`BuildContext::extensions`].
#[derive(Clone, Debug)]
pub struct ModelSection(serde_json::Value);

impl ModelSection {
    /// Holds a copy of `model`.
    pub fn new(model: &ModelConfig) -> Result<Self> {
        serde_json::to_value(model)
            .map(ModelSection)
            .map_err(|e| Error::msg(format!("cannot copy the `model` section: {e}")))
    }

    /// A build context like `ctx` that carries `model` (or, for `None`, `ctx` unchanged).
    pub fn context(ctx: &BuildContext, model: Option<&ModelConfig>) -> Result<BuildContext> {
        let mut out = ctx.clone();
        if let Some(m) = model {
            out.extensions.insert(ModelSection::new(m)?);
        }
        Ok(out)
    }

    fn config(&self) -> Result<ModelConfig> {
        serde_json::from_value(self.0.clone())
            .map_err(|e| Error::msg(format!("cannot read back the `model` section: {e}")))
    }
}

/// Config of the `learned` detector.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedDetectorConfig {
    /// The network (the shape of an experiment's `model` section); left out, the experiment's
    /// `model` section.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelConfig>,
    /// Its weights (our safetensors, or a reference `.pth`), relative to the config's folder;
    /// required to build (`--weights` sets it from the command line).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// Detection threshold on the keypoint probability (0.015).
    #[serde(default = "defaults::detection_threshold")]
    pub detection_threshold: f64,
    /// Side of the NMS box in pixels (8).
    #[serde(default = "defaults::nms_size")]
    pub nms_size: usize,
    /// Keep at most this many keypoints, the most probable first (0: all).
    #[serde(default)]
    pub top_k: usize,
}

impl Default for LearnedDetectorConfig {
    fn default() -> Self {
        LearnedDetectorConfig {
            model: None,
            weights: None,
            detection_threshold: defaults::detection_threshold(),
            nms_size: defaults::nms_size(),
            top_k: 0,
        }
    }
}

impl LearnedDetectorConfig {
    /// Runs `f` on the network this detector runs: its own, else the experiment's.
    fn with_model<T>(
        &self,
        ctx: &BuildContext,
        f: impl FnOnce(&ModelConfig) -> Result<T>,
    ) -> Result<T> {
        match (&self.model, ctx.extensions.get::<ModelSection>()) {
            (Some(m), _) => f(m),
            (None, Some(section)) => f(&section.config()?),
            (None, None) => Err(Error::invalid(
                "model",
                "(none)",
                "give the learned detector a `model`, or the config a `model` section",
            )),
        }
    }
}

xpoint_core::component! {
    name: "learned",
    summary: "the learned XPoint network as a detector: keypoints and descriptors from its heads",
    example: "type: learned\nmodel:   # left out: the config's `model` section\n  encoder: { type: cnn }\n  heads:\n    interest_point: { type: cell65 }\n    descriptor: { type: dense }\nweights: weights/model.safetensors\ndetection_threshold: 0.015\nnms_size: 8\n",
    impl DetectorConfig for LearnedDetectorConfig {
        fn validate(&self, ctx: &BuildContext) -> Result<()> {
            self.with_model(ctx, |m| m.validate(ctx))?;
            if !(self.detection_threshold.is_finite()
                && (0.0..=1.0).contains(&self.detection_threshold))
            {
                return Err(Error::invalid(
                    "detection_threshold",
                    self.detection_threshold,
                    "must be in [0, 1]",
                ));
            }
            if self.weights.as_ref().is_some_and(|w| w.as_os_str().is_empty()) {
                return Err(Error::invalid("weights", "\"\"", "name the weights file"));
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Detector>> {
            let weights = self.weights.as_ref().ok_or_else(|| {
                Error::invalid(
                    "weights",
                    "(none)",
                    "the learned detector needs weights: set `weights` or pass --weights",
                )
            })?;
            let detector = self.with_model(ctx, |m| {
                let extract = ExtractConfig {
                    detection_threshold: self.detection_threshold as f32,
                    nms_size: self.nms_size,
                    top_k: self.top_k,
                    ..ExtractConfig::default()
                };
                LearnedDetector::load(m, &ctx.resolve(weights), extract, ctx)
            })?;
            Ok(Box::new(detector))
        }
    }
}
