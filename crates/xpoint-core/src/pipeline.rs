//! The registration pipeline of stage C: detect (or infer) keypoints in both images, match
//! their descriptors, reject outliers and estimate the homography from the first image to the
//! second.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::InferConfig;
use crate::registry::BuildContext;
use crate::traits::{Detector, Estimate, Matcher, Rejector};
use crate::{Error, Features, Homography, Image, Matches, Result};

/// Fewest inliers for an estimate to count as a registration. A model resting on its minimal
/// sample plus a few chance agreements is what a failed registration looks like.
pub const DEFAULT_MIN_INLIERS: usize = 8;

/// A built pipeline: detector, matcher and outlier rejector.
#[derive(Debug)]
pub struct Pipeline {
    /// Keypoints and descriptors for each image.
    pub detector: Box<dyn Detector>,
    /// Descriptor matching.
    pub matcher: Box<dyn Matcher>,
    /// Robust homography estimation.
    pub rejector: Box<dyn Rejector>,
    /// Fewest inliers for a homography to be reported.
    pub min_inliers: usize,
}

/// Wall time of each stage in milliseconds.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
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
    pub fn new(
        detector: Box<dyn Detector>,
        matcher: Box<dyn Matcher>,
        rejector: Box<dyn Rejector>,
    ) -> Self {
        Pipeline {
            detector,
            matcher,
            rejector,
            min_inliers: DEFAULT_MIN_INLIERS,
        }
    }

    /// Sets the fewest inliers for a homography to be reported (at least 4).
    pub fn with_min_inliers(mut self, min_inliers: usize) -> Self {
        self.min_inliers = min_inliers.max(4);
        self
    }

    /// Builds the detector, matcher and rejector of `infer` (each validated, then built).
    pub fn from_infer(infer: &InferConfig, ctx: &BuildContext) -> Result<Self> {
        fn at(key: &'static str) -> impl Fn(crate::Error) -> crate::Error {
            move |e| crate::config::keyed(e, key)
        }
        let pipeline = Pipeline::new(
            infer
                .detector
                .checked_build(ctx)
                .map_err(at("infer.detector"))?,
            infer
                .matcher
                .checked_build(ctx)
                .map_err(at("infer.matcher"))?,
            infer
                .rejector
                .checked_build(ctx)
                .map_err(at("infer.rejector"))?,
        );
        Ok(pipeline.with_min_inliers(infer.min_inliers))
    }

    /// Detects keypoints in both images (through the detector's [`Detector::detect_pair`]).
    pub fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        // Size-dependent state is built before the two detections race to build it twice.
        self.detector.prepare(first.width(), first.height())?;
        if (first.width(), first.height()) != (second.width(), second.height()) {
            self.detector.prepare(second.width(), second.height())?;
        }
        self.detector.detect_pair(first, second)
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
        let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
        let mut reg = self.register_features(fa, fb)?;
        reg.timings.detect_ms = detect_ms;
        Ok(reg)
    }

    /// Matches given features and estimates the homography (the stages after detection), for
    /// callers that filter keypoints first, such as the evaluation's valid masks. The
    /// detection time in the result is 0.
    pub fn register_features(&self, fa: Features, fb: Features) -> Result<Registration> {
        let t1 = Instant::now();
        let matches = self.matcher.match_features(&fa, &fb)?;
        let t2 = Instant::now();
        let (src, dst) = matches.points(&fa, &fb)?;
        let estimate = if fa.is_empty() || fb.is_empty() {
            let which = if fa.is_empty() { "first" } else { "second" };
            Estimate::none(
                src.len(),
                0,
                format!("no keypoints found in the {which} image"),
            )
        } else {
            self.rejector.estimate(&src, &dst)?
        };
        let estimate = match estimate.homography {
            Some(_) if estimate.num_inliers() < self.min_inliers => Estimate::none(
                src.len(),
                estimate.iterations,
                format!(
                    "only {} inliers among {} matches (at least {} needed)",
                    estimate.num_inliers(),
                    src.len(),
                    self.min_inliers
                ),
            ),
            _ => estimate,
        };
        let t3 = Instant::now();
        let ms = |a: Instant, b: Instant| (b - a).as_secs_f64() * 1e3;
        Ok(Registration {
            first: fa,
            second: fb,
            matches,
            estimate,
            timings: Timings {
                detect_ms: 0.0,
                match_ms: ms(t1, t2),
                estimate_ms: ms(t2, t3),
            },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{Keypoint, Match, Point};

    #[derive(Debug)]
    struct Grid;
    impl Detector for Grid {
        fn detect(&self, _image: &Image) -> Result<Features> {
            let kps = (0..10)
                .map(|i| Keypoint::new(i as f32 * 3.0, (i % 3) as f32 * 5.0, 1.0))
                .collect();
            Features::new(kps, None)
        }
    }

    #[derive(Debug)]
    struct Identity;
    impl Matcher for Identity {
        fn match_features(&self, a: &Features, _b: &Features) -> Result<Matches> {
            Ok(Matches {
                matches: (0..a.len())
                    .map(|i| Match {
                        query: i,
                        train: i,
                        distance: 0.0,
                    })
                    .collect(),
            })
        }
    }

    /// Claims the identity with the first `n` correspondences as inliers.
    #[derive(Debug)]
    struct Claims(usize);
    impl Rejector for Claims {
        fn estimate(&self, src: &[Point], _dst: &[Point]) -> Result<Estimate> {
            let inliers = (0..src.len()).map(|i| i < self.0).collect();
            Ok(Estimate {
                homography: Some(Homography::identity()),
                inliers,
                iterations: 1,
                reason: None,
            })
        }
    }

    fn run(claimed: usize) -> Registration {
        let img = Image::filled(32, 16, 0.5).unwrap();
        Pipeline::new(
            Box::new(Grid),
            Box::new(Identity),
            Box::new(Claims(claimed)),
        )
        .register(&img, &img)
        .unwrap()
    }

    #[test]
    fn too_few_inliers_is_no_registration() {
        let reg = run(5);
        assert!(reg.homography().is_none());
        let reason = reg.estimate.reason.clone().unwrap();
        assert!(
            reason.contains("only 5 inliers") && reason.contains("8"),
            "{reason}"
        );
        assert_eq!(reg.estimate.num_inliers(), 0);
    }

    #[test]
    fn enough_inliers_is_a_registration() {
        let reg = run(9);
        assert_eq!(reg.homography(), Some(&Homography::identity()));
        assert_eq!(reg.matches.len(), 10);
    }

    #[test]
    fn non_finite_images_are_rejected() {
        let mut img = Image::filled(8, 8, 0.5).unwrap();
        img.data_mut()[3] = f32::NAN;
        let p = Pipeline::new(Box::new(Grid), Box::new(Identity), Box::new(Claims(9)));
        assert!(p
            .register(&img, &img)
            .unwrap_err()
            .to_string()
            .contains("first image"));
    }
}
