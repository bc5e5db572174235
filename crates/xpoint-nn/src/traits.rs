//! The runtime traits of the network slots: the encoder and the three heads. Like the
//! classical slots' traits in `xpoint-core` they are object safe and carry no serde; their
//! config traits are in [`crate::registry`].

use candle_core::Tensor;

use crate::{Mode, Result};

/// A backbone: `B×C_in×H×W → B×C×H/s×W/s` with `s = stride()`.
pub trait Encoder: Send + Sync + std::fmt::Debug {
    /// Runs the encoder; `mode` selects training behaviour (batch statistics, drop path) and
    /// gives its randomness.
    fn forward_t(&self, images: &Tensor, mode: Mode) -> Result<Tensor>;
    /// Output channels `C`.
    fn out_channels(&self) -> usize;
    /// Output stride `s` (8 for every XPoint encoder).
    fn stride(&self) -> usize;
    /// Input channels (1 for grey images; 3 for encoders pretrained on RGB, which get the
    /// grey image repeated).
    fn in_channels(&self) -> usize {
        1
    }
    /// Input height and width must be multiples of this (the stride for convolutional
    /// encoders; window size × patch size × merges for the transformers).
    fn input_multiple(&self) -> usize {
        self.stride()
    }
}

/// The interest-point head: features → `B×(s²+1)×Hc×Wc` logits (`s²` cell positions, class
/// `s·dy + dx`, then the dustbin; 65 channels at stride 8).
pub trait InterestPointHead: Send + Sync + std::fmt::Debug {
    /// Logits from encoder features `B×C×Hc×Wc`.
    fn forward_t(&self, features: &Tensor, mode: Mode) -> Result<Tensor>;
    /// Full-resolution probabilities `B×H×W` from logits (softmax, dustbin dropped,
    /// depth-to-space).
    fn probabilities(&self, logits: &Tensor) -> Result<Tensor>;
    /// Detector loss (a scalar) against keypoint label maps `B×H×W` (1 at keypoints) and a
    /// valid mask `B×H×W` (1 where the image is valid).
    /// `mode` gives the randomness of a hard label assignment.
    fn loss(&self, logits: &Tensor, labels: &Tensor, valid: &Tensor, mode: Mode) -> Result<Tensor>;
}

/// The parts of a descriptor loss, each a scalar: `total = positive + negative`.
#[derive(Clone, Debug)]
pub struct DescriptorLoss {
    /// The loss to minimise.
    pub total: Tensor,
    /// The part from corresponding cells (`λ_d·s·max(0, m_p − d)`).
    pub positive: Tensor,
    /// The part from non-corresponding cells (`(1−s)·max(0, d − m_n)`).
    pub negative: Tensor,
}

/// The descriptor head: features → dense `B×D×Hc×Wc` descriptors (L2-normalised along D).
pub trait DescriptorHead: Send + Sync + std::fmt::Debug {
    /// Dense descriptors from encoder features.
    fn forward_t(&self, features: &Tensor, mode: Mode) -> Result<Tensor>;
    /// Descriptor length `D`.
    fn dim(&self) -> usize;
    /// Hinge loss between the dense descriptors of the two images of a pair. Each image has
    /// its homography `B×3×3` from the common original frame to that image (`(x, y, 1)`,
    /// identity for the unwarped one) and its valid mask `B×H×W`.
    fn loss(
        &self,
        first: &Tensor,
        second: &Tensor,
        first_homography: &Tensor,
        second_homography: &Tensor,
        first_valid: &Tensor,
        second_valid: &Tensor,
    ) -> Result<DescriptorLoss>;
}

/// The homography regression head: features of a pair → `B×8` corner offsets.
pub trait HomographyHead: Send + Sync + std::fmt::Debug {
    /// Regresses the 4-point parameterisation from both images' features (`B×C×Hc×Wc`).
    fn forward_t(&self, first: &Tensor, second: &Tensor, mode: Mode) -> Result<Tensor>;
    /// Loss (a scalar) against the target corner displacements `B×8`.
    fn loss(&self, predicted: &Tensor, target: &Tensor) -> Result<Tensor>;
}
