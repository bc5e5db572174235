//! SURF: speeded-up robust features (Bay, Ess, Tuytelaars & Van Gool, CVIU 2008).
//!
//! Pipeline, on the 8-bit gray image (`H × W`): integral image ([`integral`]) → box-filter
//! Hessian determinants over octaves and layers ([`hessian`]) → 3 × 3 × 3 non-maximum
//! suppression with quadratic interpolation ([`extrema`]) → Haar-wavelet orientation
//! ([`orientation`]) → 64-D / 128-D descriptor ([`descriptor`]). Conventions (filter sides,
//! sampling steps, keypoint `size`, window layouts) follow OpenCV's `SURF_create`, so results
//! are comparable with it keypoint by keypoint; defaults are OpenCV's.
//!
//! The XPoint reference runs SURF at threshold 1500 and retries at 300 when fewer than 100
//! keypoints come back ([`SurfConfig::reference`]), then turns detections into a probability
//! map with [`detections_to_prob_map`].

mod descriptor;
mod extrema;
mod hessian;
mod integral;
mod orientation;
mod prob;
mod window;
mod window_avx512;

use rayon::prelude::*;
use serde::{Deserialize, Serialize};
use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::traits::ProbMap;
use xpoint_core::{Descriptors, Detector, Error, Features, Image, Keypoint, Result};

use descriptor::Describer;
use integral::{round_i, Integral};
use orientation::OrientationSampler;
use window::GrayView;

pub use prob::{detections_to_prob_map, smoothing_kernel, smoothing_sigma};

/// Configuration of the SURF detector (`type: surf`); defaults are OpenCV's `SURF_create()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SurfConfig {
    /// Minimum Hessian determinant of a keypoint (on 0–255 intensities). Default 100.
    pub hessian_threshold: f64,
    /// Number of octaves (each doubles the filter sides and the sampling step). Default 4.
    pub n_octaves: usize,
    /// Layers searched per octave (each octave evaluates two more). Default 3.
    pub n_octave_layers: usize,
    /// 128-D descriptors (sign-split sums) instead of 64-D. Default false.
    pub extended: bool,
    /// Skip orientation assignment (keypoints then have no angle). Default false.
    pub upright: bool,
    /// Threshold of a second pass when the first finds fewer than `min_keypoints`
    /// (the reference uses 300). Default none.
    pub fallback_threshold: Option<f64>,
    /// Keypoint count below which `fallback_threshold` is tried. Default 100 (the reference's).
    pub min_keypoints: usize,
    /// Quantise `[0, 1]` input to 8 bits by truncation, as the reference does
    /// (`(image * 255).astype(uint8)`), instead of rounding. Rounding (the default) returns
    /// the original pixels of an image loaded from an 8-bit file exactly; truncation can lose
    /// one level where f32 lands just below an integer.
    pub truncate_input: bool,
    /// Smooth the detection map that label export (and the reference evaluation protocol)
    /// sees with a Gaussian, zero padded ([`SurfConfig::prob_map`]). Default false.
    pub prob_smoothing: bool,
    /// With `prob_smoothing`: odd side of the smoothing Gaussian. Default 3 (the
    /// reference's shipped `surf/params.yaml`; its class default is 5).
    pub smoothing_kernel_size: usize,
}

impl Default for SurfConfig {
    fn default() -> Self {
        SurfConfig {
            hessian_threshold: 100.0,
            n_octaves: 4,
            n_octave_layers: 3,
            extended: false,
            upright: false,
            fallback_threshold: None,
            min_keypoints: 100,
            truncate_input: false,
            prob_smoothing: false,
            smoothing_kernel_size: 3,
        }
    }
}

impl SurfConfig {
    /// The XPoint reference's label detector: threshold 1500, retried at 300 below 100
    /// keypoints, truncating input quantisation, otherwise OpenCV defaults.
    pub fn reference() -> Self {
        SurfConfig {
            hessian_threshold: 1500.0,
            fallback_threshold: Some(300.0),
            truncate_input: true,
            ..SurfConfig::default()
        }
    }

    /// The reference's probability map of `features` under this config's `prob_smoothing`
    /// and `smoothing_kernel_size` (row-major `height × width`).
    pub fn prob_map(&self, features: &Features, width: usize, height: usize) -> Vec<f32> {
        detections_to_prob_map(
            features,
            width,
            height,
            self.prob_smoothing,
            self.smoothing_kernel_size,
        )
    }

    fn check(&self) -> Result<()> {
        let threshold_ok = |v: f64| v.is_finite() && v >= 0.0;
        if !threshold_ok(self.hessian_threshold) {
            return Err(Error::invalid(
                "hessian_threshold",
                self.hessian_threshold,
                "must be finite and >= 0",
            ));
        }
        if let Some(t) = self.fallback_threshold {
            if !threshold_ok(t) {
                return Err(Error::invalid(
                    "fallback_threshold",
                    t,
                    "must be finite and >= 0",
                ));
            }
        }
        if !(1..=8).contains(&self.n_octaves) {
            return Err(Error::invalid(
                "n_octaves",
                self.n_octaves,
                "must be in 1..=8",
            ));
        }
        if !(1..=16).contains(&self.n_octave_layers) {
            return Err(Error::invalid(
                "n_octave_layers",
                self.n_octave_layers,
                "must be in 1..=16",
            ));
        }
        if self.smoothing_kernel_size.is_multiple_of(2) {
            return Err(Error::invalid(
                "smoothing_kernel_size",
                self.smoothing_kernel_size,
                "must be odd",
            ));
        }
        Ok(())
    }
}

xpoint_core::component! {
    name: "surf",
    summary: "SURF (Bay et al. 2008): Hessian box filters, Haar orientation, 64/128-D descriptors, OpenCV-compatible",
    example: "type: surf\nhessian_threshold: 100.0\n",
    impl DetectorConfig for SurfConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            self.check()
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Detector>> {
            Ok(Box::new(SurfDetector::new(self.clone())?))
        }
    }
}

/// A SURF keypoint with everything OpenCV reports about it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SurfKeypoint {
    /// Column in pixels (centres at integers).
    pub x: f32,
    /// Row in pixels.
    pub y: f32,
    /// Diameter in pixels (OpenCV's `size`): the interpolated filter side, an integer.
    pub size: f32,
    /// Orientation in degrees `[0, 360)`; `None` when upright (OpenCV reports 270 then).
    pub angle: Option<f32>,
    /// Hessian determinant (OpenCV's `response`).
    pub response: f32,
    /// Octave index (OpenCV's `octave`).
    pub octave: usize,
    /// Sign of the Laplacian, +1 or −1 (OpenCV's `class_id`).
    pub laplacian: i8,
}

impl SurfKeypoint {
    /// As a generic keypoint: score = response, scale = size, angle as is.
    pub fn to_keypoint(&self) -> Keypoint {
        Keypoint {
            x: self.x,
            y: self.y,
            score: self.response,
            scale: Some(self.size),
            angle: self.angle,
        }
    }
}

/// The SURF detector and descriptor.
#[derive(Debug, Clone)]
pub struct SurfDetector {
    config: SurfConfig,
    sampler: OrientationSampler,
    describer: Describer,
}

impl SurfDetector {
    /// A detector for `config` (validated).
    pub fn new(config: SurfConfig) -> Result<Self> {
        config.check()?;
        Ok(SurfDetector {
            sampler: OrientationSampler::new(),
            describer: Describer::new(config.extended),
            config,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &SurfConfig {
        &self.config
    }

    /// Descriptor length (64, or 128 when extended).
    pub fn descriptor_dim(&self) -> usize {
        self.describer.dim()
    }

    /// Detects and describes on a row-major `height × width` 8-bit gray image, the input
    /// OpenCV's SURF works on. Keypoints come sorted by decreasing response; descriptor row
    /// `i` belongs to keypoint `i`.
    pub fn detect_u8(
        &self,
        gray: &[u8],
        width: usize,
        height: usize,
    ) -> Result<(Vec<SurfKeypoint>, Descriptors)> {
        let (keypoints, data) = self.run_u8(gray, width, height, true)?;
        Ok((keypoints, Descriptors::new(self.describer.dim(), data)?))
    }

    /// The keypoints of [`detect_u8`](Self::detect_u8) (the same ones, in the same order),
    /// without describing them: what homographic adaptation needs.
    pub fn keypoints_u8(
        &self,
        gray: &[u8],
        width: usize,
        height: usize,
    ) -> Result<Vec<SurfKeypoint>> {
        Ok(self.run_u8(gray, width, height, false)?.0)
    }

    /// Keypoints, and their descriptors' rows concatenated when `describe` is set.
    fn run_u8(
        &self,
        gray: &[u8],
        width: usize,
        height: usize,
        describe: bool,
    ) -> Result<(Vec<SurfKeypoint>, Vec<f32>)> {
        if width.checked_mul(height) != Some(gray.len()) {
            return Err(Error::SizeMismatch {
                what: format!(
                    "{width}x{height} gray image needs {} pixels, got {}",
                    width.saturating_mul(height),
                    gray.len()
                ),
            });
        }
        if width == 0 || height == 0 {
            return Ok((Vec::new(), Vec::new()));
        }
        let ii = Integral::new(gray, width, height);
        let cfg = &self.config;
        let layers = hessian::build_layers(&ii, cfg.n_octaves, cfg.n_octave_layers);
        let buf = window::padded(gray);
        let view = GrayView::new(&buf, width, height);
        let mut found = self.extract(&ii, &layers, &view, cfg.hessian_threshold, describe);
        if let Some(t) = cfg.fallback_threshold {
            if found.len() < cfg.min_keypoints {
                found = self.extract(&ii, &layers, &view, t, describe);
            }
        }
        let mut data = Vec::with_capacity(found.len() * found.first().map_or(0, |f| f.1.len()));
        let keypoints = found
            .into_iter()
            .map(|(k, d)| {
                data.extend_from_slice(&d);
                k
            })
            .collect();
        Ok((keypoints, data))
    }

    /// Keypoints found at `threshold`, strongest first, each with its descriptor (empty
    /// unless `describe`). A keypoint whose orientation cannot be sampled is dropped either way.
    fn extract(
        &self,
        ii: &Integral,
        layers: &[hessian::Layer],
        view: &GrayView<'_>,
        threshold: f64,
        describe: bool,
    ) -> Vec<(SurfKeypoint, Vec<f32>)> {
        let cfg = &self.config;
        let raw =
            extrema::find_maxima(layers, cfg.n_octaves, cfg.n_octave_layers, threshold as f32);
        let mut out: Vec<(SurfKeypoint, Vec<f32>)> = raw
            .par_iter()
            .filter_map(|k| {
                let s = k.size * 1.2 / 9.0;
                let wav = usize::try_from(2 * round_i(2.0 * s)).ok()?;
                // A wavelet larger than the image samples nothing meaningful.
                if ii.rows < wav || ii.stride < wav {
                    return None;
                }
                let angle = if cfg.upright {
                    None
                } else {
                    Some(self.sampler.orientation(ii, k.x, k.y, k.size)?)
                };
                let desc = if describe {
                    self.describer.describe(view, k.x, k.y, k.size, angle)
                } else {
                    Vec::new()
                };
                let kp = SurfKeypoint {
                    x: k.x,
                    y: k.y,
                    size: k.size,
                    angle,
                    response: k.response,
                    octave: k.octave,
                    laplacian: k.laplacian,
                };
                Some((kp, desc))
            })
            .collect();
        out.sort_by(|a, b| b.0.response.total_cmp(&a.0.response));
        out
    }
}

/// Quantises a `[0, 1]` image (gray, or RGB through [`Image::to_gray`]) to 8 bits by
/// rounding, so an image loaded from an 8-bit file gets its original pixels back exactly.
/// [`Image::to_u8_truncated`] is the reference's truncating variant.
pub fn image_to_u8(image: &Image) -> Vec<u8> {
    image
        .to_gray()
        .data()
        .iter()
        .map(|&v| (v.clamp(0.0, 1.0) * 255.0).round() as u8)
        .collect()
}

impl SurfDetector {
    /// The 8-bit input of an image, as the config asks.
    fn gray_of(&self, image: &Image) -> Result<Vec<u8>> {
        if !image.is_finite() {
            return Err(Error::NonFinite("SURF input image".into()));
        }
        Ok(if self.config.truncate_input {
            image.to_u8_truncated()
        } else {
            image_to_u8(image)
        })
    }
}

impl Detector for SurfDetector {
    fn detect(&self, image: &Image) -> Result<Features> {
        let gray = self.gray_of(image)?;
        let (kps, desc) = self.detect_u8(&gray, image.width(), image.height())?;
        Features::new(
            kps.iter().map(SurfKeypoint::to_keypoint).collect(),
            Some(desc),
        )
    }

    fn keypoints(&self, image: &Image) -> Result<Vec<Keypoint>> {
        let gray = self.gray_of(image)?;
        let kps = self.keypoints_u8(&gray, image.width(), image.height())?;
        Ok(kps.iter().map(SurfKeypoint::to_keypoint).collect())
    }

    fn detection_map(&self, image: &Image) -> Result<Option<ProbMap>> {
        if !self.config.prob_smoothing {
            return Ok(None);
        }
        let features = Features::new(self.keypoints(image)?, None)?;
        self.detection_map_of(&features, image.width(), image.height())
    }

    fn detection_map_of(
        &self,
        features: &Features,
        width: usize,
        height: usize,
    ) -> Result<Option<ProbMap>> {
        if !self.config.prob_smoothing {
            return Ok(None);
        }
        Ok(Some(ProbMap {
            width,
            height,
            data: self.config.prob_map(features, width, height),
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blank_and_tiny_images_give_nothing() {
        let det = SurfDetector::new(SurfConfig::default()).unwrap();
        let f = det.detect(&Image::filled(64, 48, 0.5).unwrap()).unwrap();
        assert!(f.is_empty());
        let f = det.detect(&Image::filled(3, 2, 0.5).unwrap()).unwrap();
        assert!(f.is_empty());
        assert_eq!(f.descriptors.map(|d| d.dim()), Some(64));
    }

    #[test]
    fn smoothing_shapes_the_detection_map() {
        // Dark squares on a light ground: blob responses at their centres and corners.
        let (w, h) = (96, 80);
        let data = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if (x / 16 + y / 16) % 2 == 0 && (8..88).contains(&x) && (8..72).contains(&y) {
                    0.1
                } else {
                    0.9
                }
            })
            .collect();
        let img = Image::from_gray(w, h, data).unwrap();
        let plain = SurfDetector::new(SurfConfig::default()).unwrap();
        assert!(plain.detection_map(&img).unwrap().is_none());
        let cfg = SurfConfig {
            prob_smoothing: true,
            ..SurfConfig::default()
        };
        let smooth = SurfDetector::new(cfg.clone()).unwrap();
        let f = smooth.detect(&img).unwrap();
        assert!(!f.is_empty());
        let map = smooth.detection_map(&img).unwrap().unwrap();
        assert_eq!((map.width, map.height), (w, h));
        assert_eq!(map.data, cfg.prob_map(&f, w, h));
        // From the features at hand: the same map, and none without smoothing.
        let of = smooth.detection_map_of(&f, w, h).unwrap().unwrap();
        assert_eq!(of.data, map.data);
        assert!(plain.detection_map_of(&f, w, h).unwrap().is_none());
        // A Gaussian spreads each spike: no pixel stays at 1, mass is kept away from borders.
        assert!(map.data.iter().all(|&v| (0.0..1.0).contains(&v)));
        assert!(map.data.iter().any(|&v| v > 0.2));
    }

    #[test]
    fn validation_names_the_key() {
        let bad = SurfConfig {
            n_octaves: 0,
            ..SurfConfig::default()
        };
        let e = SurfDetector::new(bad).unwrap_err().to_string();
        assert!(e.contains("n_octaves"), "{e}");
        let bad = SurfConfig {
            hessian_threshold: f64::NAN,
            ..SurfConfig::default()
        };
        assert!(bad
            .check()
            .unwrap_err()
            .to_string()
            .contains("hessian_threshold"));
    }
}
