//! The learned detector as an ordinary registered detector, `type: learned`, for any detector
//! slot (`infer.detector`, `labels.detector`): its network, weights and extraction settings in
//! one mapping. An experiment with a `model` section and no `infer.detector` builds the same
//! detector from that section and `infer`.

use std::path::PathBuf;

use serde::{Deserialize, Serialize};
use xpoint_core::config::defaults;
use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::{Detector, Error, Result};

use crate::{LearnedDetector, ModelConfig};

/// Config of the `learned` detector.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnedDetectorConfig {
    /// The network (the shape of an experiment's `model` section).
    pub model: ModelConfig,
    /// Its weights (our safetensors, or a reference `.pth`), relative to the config's folder.
    pub weights: PathBuf,
    /// Detection threshold on the keypoint probability (0.015).
    #[serde(default = "defaults::detection_threshold")]
    pub detection_threshold: f64,
    /// Side of the NMS box in pixels (8).
    #[serde(default = "defaults::nms_size")]
    pub nms_size: usize,
}

xpoint_core::component! {
    name: "learned",
    summary: "the learned XPoint network as a detector: keypoints and descriptors from its heads",
    example: "type: learned\nmodel:\n  encoder: { type: cnn }\n  heads:\n    interest_point: { type: cell65 }\n    descriptor: { type: dense }\nweights: weights/model.safetensors\n",
    impl DetectorConfig for LearnedDetectorConfig {
        fn validate(&self, ctx: &BuildContext) -> Result<()> {
            self.model.validate(ctx)?;
            if !(self.detection_threshold.is_finite()
                && (0.0..=1.0).contains(&self.detection_threshold))
            {
                return Err(Error::invalid(
                    "detection_threshold",
                    self.detection_threshold,
                    "must be in [0, 1]",
                ));
            }
            if self.weights.as_os_str().is_empty() {
                return Err(Error::invalid("weights", "\"\"", "name the weights file"));
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Detector>> {
            Ok(Box::new(LearnedDetector::load(
                &self.model,
                &ctx.resolve(&self.weights),
                self.detection_threshold,
                self.nms_size,
                ctx,
            )?))
        }
    }
}
