//! The runtime traits of the classical pipeline slots (detector, acceptance, matcher, outlier
//! rejector). They are object safe and carry no serde: the YAML side lives in
//! [`crate::registry`], whose config traits build these. The network slots' traits (encoder and
//! heads) live in `xpoint-nn`, since they speak in tensors.

use crate::{Features, Homography, Image, Keypoint, Matches, Point, Result, Spectrum};

/// A classical keypoint detector (SURF, RIFT2, …): pseudo-label source and a pipeline on its own.
pub trait Detector: Send + Sync + std::fmt::Debug {
    /// Detects keypoints (with scores, and descriptors where the detector describes).
    fn detect(&self, image: &Image) -> Result<Features>;

    /// The keypoints [`detect`](Self::detect) finds (the same ones, in the same order),
    /// without descriptors: homographic adaptation needs only positions, and a detector that
    /// can skip its description overrides this. The default detects and drops the descriptors.
    fn keypoints(&self, image: &Image) -> Result<Vec<Keypoint>> {
        Ok(self.detect(image)?.keypoints)
    }

    /// Builds what depends only on the image size (filter banks, FFT plans), so that images of
    /// one size detected at the same time share one build. The default does nothing.
    fn prepare(&self, _width: usize, _height: usize) -> Result<()> {
        Ok(())
    }

    /// The dense keypoint probability of every pixel (`height × width`, in `[0, 1]`), for a
    /// detector that has one (the learned network). Homographic adaptation aggregates it as a
    /// soft map instead of the thresholded detections. The default has none.
    fn probability_map(&self, _image: &Image) -> Result<Option<ProbMap>> {
        Ok(None)
    }

    /// For a detector with a [`probability_map`](Self::probability_map): one `Features` per map
    /// that `derive` makes from it (keypoints by this detector's own threshold and NMS, with
    /// descriptors sampled as [`detect`](Self::detect) samples them), all from one inference.
    /// The reference's evaluation extracts from the map multiplied by a valid mask (fidelity
    /// §7.1). Maps must keep the image's size. The default has no map and returns `None`.
    fn detect_from_maps(
        &self,
        _image: &Image,
        _derive: &dyn Fn(&ProbMap) -> Vec<ProbMap>,
    ) -> Result<Option<Vec<Features>>> {
        Ok(None)
    }

    /// The detection map this classical detector hands the reference's pipeline (label export,
    /// and the reference evaluation protocol), for a detector that shapes it itself, such as
    /// SURF's `prob_smoothing` (a Gaussian over the keypoint pixels, fidelity §3.1 step 4).
    /// The default has none: callers draw the binary map of [`keypoints`](Self::keypoints).
    fn detection_map(&self, _image: &Image) -> Result<Option<ProbMap>> {
        Ok(None)
    }

    /// [`detection_map`](Self::detection_map) drawn from `features` this detector already
    /// found in a `width × height` image, so that a caller holding them does not detect again.
    /// `None` exactly when `detection_map` gives none.
    fn detection_map_of(
        &self,
        _features: &Features,
        _width: usize,
        _height: usize,
    ) -> Result<Option<ProbMap>> {
        Ok(None)
    }

    /// This detector bound to images of `spectrum`, for a detector that treats the spectra
    /// apart (a learned network with an encoder per spectrum, `model.multispectral`); every
    /// method of the returned detector then takes its images as that spectrum. The default,
    /// `None`, means this detector treats every image alike.
    fn for_spectrum(&self, _spectrum: Spectrum) -> Option<Box<dyn Detector>> {
        None
    }

    /// Detects keypoints in two images (a registration's pair: the first optical, the second
    /// thermal); the default runs both detections at the same time, each through
    /// [`for_spectrum`](Self::for_spectrum) where the detector has one. A detector may order
    /// the work differently, with the same results as those two detections.
    fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        let optical = self.for_spectrum(Spectrum::Optical);
        let thermal = self.for_spectrum(Spectrum::Thermal);
        let (a, b) = rayon::join(
            || {
                optical
                    .as_deref()
                    .map_or_else(|| self.detect(first), |d| d.detect(first))
            },
            || {
                thermal
                    .as_deref()
                    .map_or_else(|| self.detect(second), |d| d.detect(second))
            },
        );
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
pub trait Acceptance: Send + Sync + std::fmt::Debug {
    /// The frame in which [`Acceptance::combine`] runs.
    fn frame(&self) -> CombineFrame;
    /// Combines one view's maps of the two spectra.
    fn combine(&self, first: &ProbMap, second: &ProbMap) -> Result<Combined>;
    /// Turns the accumulated sums and the per-pixel view count into final probabilities.
    fn finish(&self, accumulated: Combined, count: &ProbMap) -> Result<Combined>;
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
pub trait Rejector: Send + Sync + std::fmt::Debug {
    /// Estimates `src → dst`; inputs of different lengths or non-finite points are errors.
    fn estimate(&self, src: &[Point], dst: &[Point]) -> Result<Estimate>;
}
