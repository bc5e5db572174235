//! The `model` section of a config: an encoder and its heads.

use serde::{Deserialize, Serialize};
use xpoint_core::config::keyed;
use xpoint_core::registry::BuildContext;
use xpoint_core::Result;
use xpoint_nn::{
    DescriptorHeadConfig, EncoderConfig, HomographyHeadConfig, InterestPointHeadConfig,
};

/// The network: an encoder and its heads.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The backbone: one shared by both spectra, or with `multispectral` the config of each
    /// spectrum's own.
    pub encoder: Box<dyn EncoderConfig>,
    /// One encoder per spectrum (`encoder_optical.*`, `encoder_thermal.*`), built from
    /// `encoder` with parameters of their own, the heads shared. The reference module's
    /// default is true; the shipped experiment, and this default, one shared encoder
    /// (fidelity §4.1).
    #[serde(default)]
    pub multispectral: bool,
    /// The heads on top of it.
    pub heads: HeadsConfig,
    /// Let the homography loss train the encoder (the paper's stated intent). The reference
    /// feeds the homography head detached features (fidelity §9 item 2), so the default is false.
    #[serde(default)]
    pub hom_head_grad_to_encoder: bool,
    /// What the network does to each image before its encoder. The reference feeds values
    /// in `[0, 1]` as they are (`none`, fidelity §0).
    #[serde(default, skip_serializing_if = "InputNorm::is_none")]
    pub input_norm: InputNorm,
}

/// Normalisation of each input image.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InputNorm {
    /// Values as given (the reference).
    #[default]
    None,
    /// Each image shifted and scaled to zero mean and unit standard deviation, so that the
    /// network sees every camera's brightness and contrast alike (a global affine change of an
    /// image does not change what it computes).
    PerImage,
}

impl InputNorm {
    fn is_none(&self) -> bool {
        *self == InputNorm::None
    }
}

/// The heads of the network.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsConfig {
    /// Keypoint logits.
    pub interest_point: Box<dyn InterestPointHeadConfig>,
    /// Dense descriptors.
    pub descriptor: Box<dyn DescriptorHeadConfig>,
    /// Homography regression; omitted to disable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub homography: Option<Box<dyn HomographyHeadConfig>>,
}

impl ModelConfig {
    /// Validates every component; errors carry their key path under `model`.
    pub fn validate(&self, ctx: &BuildContext) -> Result<()> {
        let at = |key: &str, r: Result<()>| r.map_err(|e| keyed(e, key));
        at("model.encoder", self.encoder.validate(ctx))?;
        at(
            "model.heads.interest_point",
            self.heads.interest_point.validate(ctx),
        )?;
        at(
            "model.heads.descriptor",
            self.heads.descriptor.validate(ctx),
        )?;
        if let Some(h) = &self.heads.homography {
            at("model.heads.homography", h.validate(ctx))?;
        }
        Ok(())
    }
}
