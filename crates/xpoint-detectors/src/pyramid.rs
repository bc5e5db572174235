//! `pyramid`: any detector run on a few downscaled copies of the image, its keypoints mapped
//! back to full resolution and all scales' features concatenated. RIFT2 finds its corners at one
//! scale only (fixed log-Gabor wavelengths, a fixed 96-px patch), so a pair whose scales differ
//! can match between a level of one image and another level of the other.
//!
//! Levels are shrunk by pixel area ([`Image::shrunk_within`], the working-size resize of
//! `infer.max_pixels`); a keypoint at `(x_s, y_s)` of a level shrunk by `(s_x, s_y)` (the
//! actual ratio of the rounded sizes) lies at `((x_s + 0.5) / s_x − 0.5, …)` of the image, with
//! pixel centres at integers, and its characteristic scale, when it has one, grows by the same
//! factor ([`Features::to_full_resolution`]).

use std::borrow::Cow;

use serde::{Deserialize, Serialize};
use xpoint_core::config::keyed;
use xpoint_core::image::fit_within;
use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::traits::ProbMap;
use xpoint_core::{Descriptors, Detector, Error, Features, Image, Keypoint, Result, Spectrum};

use crate::rift2::Rift2Config;

/// The smallest side, in pixels, that a level below full size may have: a smaller level holds
/// too little structure to detect in, so such a scale is a config mistake.
pub const MIN_LEVEL_SIDE: usize = 32;

/// Configuration of [`PyramidDetector`].
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PyramidConfig {
    /// The detector run at every level (`{ type: rift2 }`).
    pub detector: Box<dyn DetectorConfig>,
    /// The levels' sizes relative to the image, each in `(0, 1]`, without repeats; features
    /// are concatenated in this order (`[1, 1/√2, 0.5]`: half-octave steps).
    pub scales: Vec<f32>,
}

impl Default for PyramidConfig {
    fn default() -> Self {
        PyramidConfig {
            detector: Box::new(Rift2Config::default()),
            scales: vec![1.0, std::f32::consts::FRAC_1_SQRT_2, 0.5],
        }
    }
}

/// Checks a list of pyramid scales (the `scales` key).
pub fn check_scales(scales: &[f32]) -> Result<()> {
    if scales.is_empty() {
        return Err(Error::invalid(
            "scales",
            "[]",
            "must list at least one scale",
        ));
    }
    for (i, &s) in scales.iter().enumerate() {
        xpoint_core::ensure_valid!(
            s.is_finite() && s > 0.0 && s <= 1.0,
            "scales",
            s,
            "each scale must be in (0, 1]"
        );
        xpoint_core::ensure_valid!(
            !scales[..i].contains(&s),
            "scales",
            s,
            "appears twice: each level would be detected twice"
        );
    }
    Ok(())
}

xpoint_core::component! {
    name: "pyramid",
    summary: "any detector on downscaled copies of the image (default scales 1, 1/√2, 0.5), keypoints mapped back and concatenated",
    example: "type: pyramid\ndetector: { type: rift2 }\nscales: [1.0, 0.7071, 0.5]\n",
    impl DetectorConfig for PyramidConfig {
        fn validate(&self, ctx: &BuildContext) -> Result<()> {
            check_scales(&self.scales)?;
            self.detector.validate(ctx).map_err(|e| keyed(e, "detector"))
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Detector>> {
            let inner = self
                .detector
                .checked_build(ctx)
                .map_err(|e| keyed(e, "detector"))?;
            Ok(Box::new(PyramidDetector::new(inner, self.scales.clone())?))
        }
    }
}

/// One level of an image: its scale and size.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Level {
    scale: f32,
    width: usize,
    height: usize,
    /// The pixel budget that [`Image::shrunk_within`] shrinks to this size.
    max_pixels: usize,
}

impl Level {
    /// This level of `image`: the image itself at full size, else a copy shrunk by area.
    fn of<'a>(&self, image: &'a Image) -> Cow<'a, Image> {
        if (self.width, self.height) == (image.width(), image.height()) {
            Cow::Borrowed(image)
        } else {
            Cow::Owned(image.shrunk_within(self.max_pixels))
        }
    }

    /// The level's size over the image's along x and y.
    fn factors(&self, width: usize, height: usize) -> (f64, f64) {
        (
            self.width as f64 / width as f64,
            self.height as f64 / height as f64,
        )
    }
}

/// A detector run at several scales of each image.
#[derive(Debug)]
pub struct PyramidDetector {
    inner: Box<dyn Detector>,
    scales: Vec<f32>,
}

impl PyramidDetector {
    /// `inner` at each of `scales` (checked as [`check_scales`]).
    pub fn new(inner: Box<dyn Detector>, scales: Vec<f32>) -> Result<Self> {
        check_scales(&scales)?;
        Ok(PyramidDetector { inner, scales })
    }

    /// The scales in use.
    pub fn scales(&self) -> &[f32] {
        &self.scales
    }

    /// The levels of a `width × height` image, in scale order; a level below
    /// [`MIN_LEVEL_SIDE`], or of the same size as an earlier one, is an error naming its scale.
    fn levels(&self, width: usize, height: usize) -> Result<Vec<Level>> {
        let mut levels: Vec<Level> = Vec::with_capacity(self.scales.len());
        for &scale in &self.scales {
            let s = f64::from(scale);
            let max_pixels = if scale >= 1.0 {
                width.saturating_mul(height)
            } else {
                // Flooring keeps the level within the scale; the sizes are then measured.
                (width as f64 * height as f64 * s * s).floor() as usize
            };
            let (w, h) = fit_within(width, height, max_pixels.max(1));
            let shrunk = (w, h) != (width, height);
            if shrunk && w.min(h) < MIN_LEVEL_SIDE {
                return Err(Error::invalid(
                    "scales",
                    scale,
                    format!(
                        "shrinks the {width}x{height} image to {w}x{h}, below \
                         {MIN_LEVEL_SIDE} px a side"
                    ),
                ));
            }
            if let Some(same) = levels.iter().find(|l| (l.width, l.height) == (w, h)) {
                return Err(Error::invalid(
                    "scales",
                    scale,
                    format!(
                        "gives the {width}x{height} image the same {w}x{h} level as scale {}",
                        same.scale
                    ),
                ));
            }
            levels.push(Level {
                scale,
                width: w,
                height: h,
                max_pixels,
            });
        }
        Ok(levels)
    }

    /// The features of one level mapped back to the image's pixels.
    fn lift(mut features: Features, level: &Level, image: &Image) -> Features {
        features.to_full_resolution(level.factors(image.width(), image.height()));
        features
    }
}

/// The levels' features one after the other. Descriptors must have one length at every level
/// (or be absent at every level), since they are matched against each other.
fn concat(parts: Vec<(f32, Features)>) -> Result<Features> {
    let dim_of = |f: &Features| f.descriptors.as_ref().map(Descriptors::dim);
    let dim = parts.first().and_then(|(_, f)| dim_of(f));
    let mut keypoints: Vec<Keypoint> = Vec::with_capacity(parts.iter().map(|p| p.1.len()).sum());
    let mut data = Vec::new();
    for (scale, f) in &parts {
        if dim_of(f) != dim {
            let show = |d: Option<usize>| d.map_or("none".to_string(), |d| format!("{d}-D"));
            return Err(Error::SizeMismatch {
                what: format!(
                    "pyramid level {scale} has descriptors {} where the first level has {}",
                    show(dim_of(f)),
                    show(dim)
                ),
            });
        }
        keypoints.extend_from_slice(&f.keypoints);
        if let Some(d) = &f.descriptors {
            data.extend_from_slice(d.as_slice());
        }
    }
    let descriptors = dim.map(|d| Descriptors::new(d, data)).transpose()?;
    Features::new(keypoints, descriptors)
}

impl Detector for PyramidDetector {
    /// The levels one after the other: the wrapped detector already spreads one image over
    /// every thread, and running the levels at once would hold all their buffers together.
    fn detect(&self, image: &Image) -> Result<Features> {
        let mut parts = Vec::with_capacity(self.scales.len());
        for level in self.levels(image.width(), image.height())? {
            let features = self.inner.detect(&level.of(image))?;
            parts.push((level.scale, Self::lift(features, &level, image)));
        }
        concat(parts)
    }

    fn keypoints(&self, image: &Image) -> Result<Vec<Keypoint>> {
        let mut out = Vec::new();
        for level in self.levels(image.width(), image.height())? {
            let keypoints = self.inner.keypoints(&level.of(image))?;
            let features = Features::new(keypoints, None)?;
            out.extend(Self::lift(features, &level, image).keypoints);
        }
        Ok(out)
    }

    /// The wrapped detector's own map (SURF's `prob_smoothing`) of every level's keypoints at
    /// full resolution; none, without detecting, when it draws none.
    fn detection_map(&self, image: &Image) -> Result<Option<ProbMap>> {
        let (w, h) = (image.width(), image.height());
        if self
            .inner
            .detection_map_of(&Features::default(), w, h)?
            .is_none()
        {
            return Ok(None);
        }
        self.detection_map_of(&Features::new(self.keypoints(image)?, None)?, w, h)
    }

    fn detection_map_of(
        &self,
        features: &Features,
        width: usize,
        height: usize,
    ) -> Result<Option<ProbMap>> {
        self.inner.detection_map_of(features, width, height)
    }

    /// Prepares the wrapped detector for every level's size.
    fn prepare(&self, width: usize, height: usize) -> Result<()> {
        for level in self.levels(width, height)? {
            self.inner.prepare(level.width, level.height)?;
        }
        Ok(())
    }

    fn for_spectrum(&self, spectrum: Spectrum) -> Option<Box<dyn Detector>> {
        let inner = self.inner.for_spectrum(spectrum)?;
        Some(Box::new(PyramidDetector {
            inner,
            scales: self.scales.clone(),
        }))
    }

    /// Level by level, the pair's two copies through the wrapped detector's own
    /// [`detect_pair`](Detector::detect_pair) (which binds spectra and orders its work as it
    /// likes): the same features as two [`detect`](Detector::detect) calls.
    fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        let la = self.levels(first.width(), first.height())?;
        let lb = self.levels(second.width(), second.height())?;
        let (mut pa, mut pb) = (Vec::with_capacity(la.len()), Vec::with_capacity(lb.len()));
        for (a, b) in la.iter().zip(&lb) {
            let (fa, fb) = self.inner.detect_pair(&a.of(first), &b.of(second))?;
            pa.push((a.scale, Self::lift(fa, a, first)));
            pb.push((b.scale, Self::lift(fb, b, second)));
        }
        Ok((concat(pa)?, concat(pb)?))
    }
}
