//! The runtime traits of every pipeline slot. They are object safe and carry no serde: the
//! YAML side lives in [`crate::registry`], whose config traits build these.

use candle_core::Tensor;

use crate::{Features, Homography, Image, Matches, Point, Result};

/// A classical keypoint detector (SURF, RIFT2, …): pseudo-label source and a pipeline on its own.
pub trait BaseDetector: Send + Sync + std::fmt::Debug {
    /// Detects keypoints (with scores, and descriptors where the detector describes).
    fn detect(&self, image: &Image) -> Result<Features>;

    /// Builds what depends only on the image size (filter banks, FFT plans), so that images of
    /// one size detected at the same time share one build. The default does nothing.
    fn prepare(&self, _width: usize, _height: usize) -> Result<()> {
        Ok(())
    }

    /// Detects keypoints in two images (a registration's pair); the default runs both
    /// detections at the same time. A detector may order the work differently, with the same
    /// results as two [`detect`](Self::detect) calls.
    fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        let (a, b) = rayon::join(|| self.detect(first), || self.detect(second));
        Ok((a?, b?))
    }
}

/// A dense per-pixel map (row-major `height × width`), used for detection probabilities,
/// view counts and accumulators during homographic adaptation.
#[derive(Clone, Debug, PartialEq)]
pub struct ProbMap {
    /// Width in pixels.
    pub width: usize,
    /// Height in pixels.
    pub height: usize,
    /// Row-major values.
    pub data: Vec<f32>,
}

impl ProbMap {
    /// A map of zeros.
    pub fn zeros(width: usize, height: usize) -> Self {
        ProbMap {
            width,
            height,
            data: vec![0.0; width * height],
        }
    }
}

/// Where an acceptance rule combines the two spectra of one view.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum CombineFrame {
    /// In the warped frame, before the result is brought back (MultiPoint's product).
    Warped,
    /// After each spectrum is brought back to the original frame (the window rules).
    Original,
}

/// The result of combining the two spectra of a view.
#[derive(Clone, Debug, PartialEq)]
pub enum Combined {
    /// One map shared by both spectra.
    Shared(ProbMap),
    /// One map per spectrum (first, second).
    PerSpectrum(ProbMap, ProbMap),
}

/// How detections of the two spectra are accepted as pseudo labels (the ablation varies this).
pub trait KeypointAcceptance: Send + Sync + std::fmt::Debug {
    /// The frame in which [`KeypointAcceptance::combine`] runs.
    fn frame(&self) -> CombineFrame;
    /// Combines one view's maps of the two spectra.
    fn combine(&self, first: &ProbMap, second: &ProbMap) -> Result<Combined>;
    /// Turns the accumulated sums and the per-pixel view count into final probabilities.
    fn finish(&self, accumulated: Combined, count: &ProbMap) -> Result<Combined>;
}

/// A backbone: `B×C_in×H×W → B×C×H/s×W/s` with `s = stride()`.
pub trait Encoder: Send + Sync + std::fmt::Debug {
    /// Runs the encoder; `train` selects training behaviour (batch statistics, dropout).
    fn forward_t(&self, images: &Tensor, train: bool) -> Result<Tensor>;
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
    fn forward_t(&self, features: &Tensor, train: bool) -> Result<Tensor>;
    /// Full-resolution probabilities `B×H×W` from logits (softmax, dustbin dropped,
    /// depth-to-space).
    fn probabilities(&self, logits: &Tensor) -> Result<Tensor>;
    /// Detector loss (a scalar) against keypoint label maps `B×H×W` (1 at keypoints) and a
    /// valid mask `B×H×W` (1 where the image is valid).
    fn loss(&self, logits: &Tensor, labels: &Tensor, valid: &Tensor) -> Result<Tensor>;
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
    fn forward_t(&self, features: &Tensor, train: bool) -> Result<Tensor>;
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
    fn forward_t(&self, first: &Tensor, second: &Tensor, train: bool) -> Result<Tensor>;
    /// Loss (a scalar) against the target corner displacements `B×8`.
    fn loss(&self, predicted: &Tensor, target: &Tensor) -> Result<Tensor>;
}

/// Matches two feature sets by their descriptors; empty input gives empty matches.
pub trait Matcher: Send + Sync + std::fmt::Debug {
    /// Matches `first` (queries) against `second` (train set).
    fn match_features(&self, first: &Features, second: &Features) -> Result<Matches>;
}

/// The outcome of robust estimation. "No model" is a value, not an error.
#[derive(Clone, Debug, PartialEq, serde::Serialize)]
pub struct Estimate {
    /// The homography `src → dst`, when one was found.
    pub homography: Option<Homography>,
    /// Per-correspondence inlier flags (all false when no model was found).
    pub inliers: Vec<bool>,
    /// Iterations (hypotheses) evaluated.
    pub iterations: usize,
    /// Why no model was returned, when none was.
    pub reason: Option<String>,
}

impl Estimate {
    /// No model, for `reason`.
    pub fn none(n: usize, iterations: usize, reason: impl Into<String>) -> Self {
        Estimate {
            homography: None,
            inliers: vec![false; n],
            iterations,
            reason: Some(reason.into()),
        }
    }

    /// Number of inliers.
    pub fn num_inliers(&self) -> usize {
        self.inliers.iter().filter(|&&b| b).count()
    }
}

/// Robustly estimates a homography from putative correspondences `src[i] ↔ dst[i]`.
pub trait OutlierRejector: Send + Sync + std::fmt::Debug {
    /// Estimates `src → dst`; inputs of different lengths or non-finite points are errors.
    fn estimate(&self, src: &[Point], dst: &[Point]) -> Result<Estimate>;
}
