//! The registration pipeline of stage C: detect (or infer) keypoints in both images, match
//! their descriptors, reject outliers and estimate the homography from the first image to the
//! second.

use std::time::Instant;

use serde::Serialize;

use crate::config::ExperimentConfig;
use crate::registry::BuildContext;
use crate::traits::{BaseDetector, Estimate, Matcher, OutlierRejector};
use crate::{Error, Features, Homography, Image, Matches, Result};

/// A built pipeline: detector, matcher and outlier rejector.
#[derive(Debug)]
pub struct Pipeline {
    /// Keypoints and descriptors for each image.
    pub detector: Box<dyn BaseDetector>,
    /// Descriptor matching.
    pub matcher: Box<dyn Matcher>,
    /// Robust homography estimation.
    pub rejector: Box<dyn OutlierRejector>,
}

/// Wall time of each stage in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct Timings {
    /// Detection and description of both images.
    pub detect_ms: f64,
    /// Matching.
    pub match_ms: f64,
    /// Outlier rejection.
    pub estimate_ms: f64,
}

/// Everything one registration produced.
#[derive(Clone, Debug)]
pub struct Registration {
    /// Features of the first image.
    pub first: Features,
    /// Features of the second image.
    pub second: Features,
    /// Putative matches.
    pub matches: Matches,
    /// The robust estimate (`homography` maps first → second when found).
    pub estimate: Estimate,
    /// Stage timings.
    pub timings: Timings,
}

impl Registration {
    /// The homography from the first image to the second, when one was found.
    pub fn homography(&self) -> Option<&Homography> {
        self.estimate.homography.as_ref()
    }
}

impl Pipeline {
    /// Composes a pipeline from built components (library use, no YAML).
    pub fn new(detector: Box<dyn BaseDetector>, matcher: Box<dyn Matcher>, rejector: Box<dyn OutlierRejector>) -> Self {
        Pipeline { detector, matcher, rejector }
    }

    /// Builds the pipeline described by the `infer` section of `config`.
    pub fn from_config(config: &ExperimentConfig, ctx: &BuildContext) -> Result<Self> {
        let infer = &config.infer;
        let detector = match &infer.detector {
            Some(d) => d.build(ctx)?,
            None => {
                return Err(Error::Config {
                    file: ctx.base_dir.clone().unwrap_or_default(),
                    key: "infer.detector".into(),
                    reason: "this build runs classical pipelines only; name a detector (for example `type: rift2`)".into(),
                })
            }
        };
        Ok(Pipeline { detector, matcher: infer.matcher.build(ctx)?, rejector: infer.rejector.build(ctx)? })
    }

    /// Detects keypoints in both images (in parallel).
    pub fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        let (a, b) = rayon::join(|| self.detector.detect(first), || self.detector.detect(second));
        Ok((a?, b?))
    }

    /// Registers `first` onto `second`. Images may differ in size. "No homography" is a value
    /// in the returned estimate, with its reason.
    pub fn register(&self, first: &Image, second: &Image) -> Result<Registration> {
        for (name, img) in [("first", first), ("second", second)] {
            if !img.is_finite() {
                return Err(Error::NonFinite(format!("{name} image")));
            }
        }
        let t0 = Instant::now();
        let (fa, fb) = self.detect_pair(first, second)?;
        let t1 = Instant::now();
        let matches = self.matcher.match_features(&fa, &fb)?;
        let t2 = Instant::now();
        let (src, dst) = matches.points(&fa, &fb)?;
        let estimate = if fa.is_empty() || fb.is_empty() {
            let which = if fa.is_empty() { "first" } else { "second" };
            Estimate::none(src.len(), 0, format!("no keypoints found in the {which} image"))
        } else {
            self.rejector.estimate(&src, &dst)?
        };
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        Ok(Registration {
            first: fa,
            second: fb,
            matches,
            estimate,
            timings: Timings { detect_ms: ms(t0, t1), match_ms: ms(t1, t2), estimate_ms: ms(t2, t3) },
        })
    }
}
