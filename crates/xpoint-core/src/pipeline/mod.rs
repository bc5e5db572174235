//! The registration pipeline of stage C: detect (or infer) keypoints in both images, match
//! their descriptors, reject outliers and estimate the homography from the first image to the
//! second.

use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::config::InferConfig;
use crate::guided::{guided_matches, GuidedConfig};

mod pool;
mod scale;

use crate::registry::BuildContext;
use crate::traits::{Detector, Estimate, Matcher, Rejector};
use crate::{Error, Features, Homography, Image, Matches, Result};
pub use pool::Branch;
use pool::{pooled_points, Part};

/// Fewest inliers for an estimate to count as a registration. A model resting on its minimal
/// sample plus a few chance agreements is what a failed registration looks like.
pub const DEFAULT_MIN_INLIERS: usize = 8;

/// Working size of registration in pixels (4 Mpx, 2000×2000). Above it detection gains little
/// precision and costs memory in proportion: the default pipeline peaks at about 350 bytes a
/// pixel, 1.4 GB here (docs/performance.md).
pub const DEFAULT_MAX_PIXELS: usize = 4_000_000;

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
    /// Guided matching after the first estimate, when set.
    pub guided: Option<GuidedConfig>,
    /// Extra detector/matcher branches whose matches are pooled with the main one's.
    pub pool: Vec<(Box<dyn Detector>, Box<dyn Matcher>)>,
    /// Working size: larger images are shrunk (or refused, see `downscale`).
    pub max_pixels: usize,
    /// Whether images above `max_pixels` are shrunk (true) or refused.
    pub downscale: bool,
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
            guided: None,
            pool: Vec::new(),
            max_pixels: DEFAULT_MAX_PIXELS,
            downscale: true,
        }
    }

    /// Sets the working size and whether larger images are shrunk or refused.
    pub fn with_max_pixels(mut self, max_pixels: usize, downscale: bool) -> Self {
        self.max_pixels = max_pixels;
        self.downscale = downscale;
        self
    }

    /// Adds a branch whose matches are pooled with the main branch's before estimation.
    pub fn with_branch(mut self, detector: Box<dyn Detector>, matcher: Box<dyn Matcher>) -> Self {
        self.pool.push((detector, matcher));
        self
    }

    /// Turns on guided matching (see [`crate::guided`]).
    pub fn with_guided(mut self, guided: Option<GuidedConfig>) -> Self {
        self.guided = guided;
        self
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
        let mut pipeline = Pipeline::new(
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
        for (i, b) in infer.pool.iter().enumerate() {
            let key = |slot: &str| format!("infer.pool.{i}.{slot}");
            let detector = b
                .detector
                .checked_build(ctx)
                .map_err(|e| crate::config::keyed(e, &key("detector")))?;
            let matcher = b
                .matcher
                .checked_build(ctx)
                .map_err(|e| crate::config::keyed(e, &key("matcher")))?;
            pipeline = pipeline.with_branch(detector, matcher);
        }
        Ok(pipeline
            .with_min_inliers(infer.min_inliers)
            .with_guided(infer.guided.clone())
            .with_max_pixels(infer.max_pixels, infer.downscale))
    }

    /// Detects keypoints in both images (through the detector's [`Detector::detect_pair`]).
    pub fn detect_pair(&self, first: &Image, second: &Image) -> Result<(Features, Features)> {
        detect_prepared(self.detector.as_ref(), first, second)
    }

    /// Registers `first` onto `second`. Images may differ in size. "No homography" is a value
    /// in the returned estimate, with its reason. Images above the working size are
    /// registered shrunk (see [`Pipeline::max_pixels`]); the result is in their own pixels.
    pub fn register(&self, first: &Image, second: &Image) -> Result<Registration> {
        for (name, img) in [("first", first), ("second", second)] {
            if !img.is_finite() {
                return Err(Error::NonFinite(format!("{name} image")));
            }
        }
        let fits = |img: &Image| img.width().saturating_mul(img.height()) <= self.max_pixels;
        if fits(first) && fits(second) {
            return self.register_fitting(first, second);
        }
        self.register_shrunk(first, second)
    }

    /// [`Pipeline::register`] for images within the working size.
    fn register_fitting(&self, first: &Image, second: &Image) -> Result<Registration> {
        let t0 = Instant::now();
        let (fa, fb) = self.detect_pair(first, second)?;
        if self.pool.is_empty() {
            let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
            let mut reg = self.register_features(fa, fb)?;
            reg.timings.detect_ms = detect_ms;
            return Ok(reg);
        }
        let mut found = vec![(fa, fb)];
        for (detector, _) in &self.pool {
            found.push(detect_prepared(detector.as_ref(), first, second)?);
        }
        let detect_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let matchers = std::iter::once(&self.matcher).chain(self.pool.iter().map(|(_, m)| m));
        let mut parts = found
            .into_iter()
            .zip(matchers)
            .map(|((fa, fb), m)| {
                let matches = m.match_features(&fa, &fb)?;
                Ok(Part { fa, fb, matches })
            })
            .collect::<Result<Vec<_>>>()?;
        let match_ms = t1.elapsed().as_secs_f64() * 1e3;
        let (estimate, estimate_ms) = self.estimate_parts(&mut parts)?;
        let (first, second, matches) = pool::join(parts)?;
        Ok(Registration {
            first,
            second,
            matches,
            estimate,
            timings: Timings {
                detect_ms,
                match_ms,
                estimate_ms,
            },
        })
    }

    /// Matches given features and estimates the homography (the stages after detection), for
    /// callers that filter keypoints first, such as the evaluation's valid masks. The
    /// detection time in the result is 0. Pooled branches are not run here.
    pub fn register_features(&self, fa: Features, fb: Features) -> Result<Registration> {
        let t1 = Instant::now();
        let matches = self.matcher.match_features(&fa, &fb)?;
        let match_ms = t1.elapsed().as_secs_f64() * 1e3;
        let mut parts = vec![Part { fa, fb, matches }];
        let (estimate, estimate_ms) = self.estimate_parts(&mut parts)?;
        let Some(Part { fa, fb, matches }) = parts.pop() else {
            return Err(Error::msg("registration lost its features"));
        };
        Ok(Registration {
            first: fa,
            second: fb,
            matches,
            estimate,
            timings: Timings {
                detect_ms: 0.0,
                match_ms,
                estimate_ms,
            },
        })
    }

    /// The estimate from every part's matches pooled, refined by guided matching, then held
    /// to `min_inliers`; the parts' matches are replaced by those the estimate rests on.
    fn estimate_parts(&self, parts: &mut [Part]) -> Result<(Estimate, f64)> {
        let t0 = Instant::now();
        let current: Vec<&Matches> = parts.iter().map(|p| &p.matches).collect();
        let (src, dst) = pooled_points(parts, &current)?;
        let mut estimate = if parts.iter().all(|p| p.fa.is_empty() || p.fb.is_empty()) {
            let which = if parts.iter().all(|p| p.fa.is_empty()) {
                "first"
            } else {
                "second"
            };
            Estimate::none(
                src.len(),
                0,
                format!("no keypoints found in the {which} image"),
            )
        } else {
            self.rejector.estimate(&src, &dst)?
        };
        if let Some(g) = &self.guided {
            for _ in 0..g.rounds {
                let Some(h) = estimate.homography else {
                    break;
                };
                let guided = parts
                    .iter()
                    .map(|p| match (&p.fa.descriptors, &p.fb.descriptors) {
                        (Some(_), Some(_)) => guided_matches(&p.fa, &p.fb, &h, g.radius_px),
                        _ => Ok(p.matches.clone()),
                    })
                    .collect::<Result<Vec<_>>>()?;
                let (src, dst) = pooled_points(parts, &guided.iter().collect::<Vec<_>>())?;
                if src.len() < 4 {
                    break;
                }
                let e = self.rejector.estimate(&src, &dst)?;
                if e.homography.is_none() || e.num_inliers() < estimate.num_inliers() {
                    break;
                }
                for (p, m) in parts.iter_mut().zip(guided) {
                    p.matches = m;
                }
                estimate = e;
            }
        }
        let n: usize = parts.iter().map(|p| p.matches.len()).sum();
        let estimate = match estimate.homography {
            Some(_) if estimate.num_inliers() < self.min_inliers => Estimate::none(
                n,
                estimate.iterations,
                format!(
                    "only {} inliers among {} matches (at least {} needed)",
                    estimate.num_inliers(),
                    n,
                    self.min_inliers
                ),
            ),
            _ => estimate,
        };
        Ok((estimate, t0.elapsed().as_secs_f64() * 1e3))
    }
}

/// Both images' features from `detector`, its size-dependent state built first so that the
/// two detections do not race to build it twice.
fn detect_prepared(
    detector: &dyn Detector,
    first: &Image,
    second: &Image,
) -> Result<(Features, Features)> {
    detector.prepare(first.width(), first.height())?;
    if (first.width(), first.height()) != (second.width(), second.height()) {
        detector.prepare(second.width(), second.height())?;
    }
    detector.detect_pair(first, second)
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

    /// Ten keypoints with descriptors naming them.
    #[derive(Debug)]
    struct Named;
    impl Detector for Named {
        fn detect(&self, _image: &Image) -> Result<Features> {
            let kps = (0..10)
                .map(|i| Keypoint::new(i as f32 * 10.0, 3.0, 1.0))
                .collect();
            let d = crate::Descriptors::new(1, (0..10).map(|i| i as f32).collect())?;
            Features::new(kps, Some(d))
        }
    }

    /// Every match wrong: keypoint i to i + 1.
    #[derive(Debug)]
    struct OffByOne;
    impl Matcher for OffByOne {
        fn match_features(&self, a: &Features, b: &Features) -> Result<Matches> {
            let matches = (0..a.len().min(b.len()) - 1)
                .map(|i| Match {
                    query: i,
                    train: i + 1,
                    distance: 1.0,
                })
                .collect();
            Ok(Matches { matches })
        }
    }

    /// The identity, with the correspondences it moves by under a pixel as inliers.
    #[derive(Debug)]
    struct NearIdentity;
    impl Rejector for NearIdentity {
        fn estimate(&self, src: &[Point], dst: &[Point]) -> Result<Estimate> {
            Ok(Estimate {
                homography: Some(Homography::identity()),
                inliers: src
                    .iter()
                    .zip(dst)
                    .map(|(a, b)| a.distance(b) < 1.0)
                    .collect(),
                iterations: 1,
                reason: None,
            })
        }
    }

    #[test]
    fn guided_matching_recovers_what_descriptors_missed() {
        let img = Image::filled(100, 16, 0.5).unwrap();
        let plain = Pipeline::new(Box::new(Named), Box::new(OffByOne), Box::new(NearIdentity));
        let reg = plain.register(&img, &img).unwrap();
        assert!(reg.homography().is_none(), "{:?}", reg.estimate);
        let guided = Pipeline::new(Box::new(Named), Box::new(OffByOne), Box::new(NearIdentity))
            .with_guided(Some(GuidedConfig::default()));
        let reg = guided.register(&img, &img).unwrap();
        assert_eq!(reg.estimate.num_inliers(), 10);
        assert!(reg.matches.matches.iter().all(|m| m.query == m.train));
    }

    #[test]
    fn pooled_branches_join_their_matches_before_the_estimate() {
        let img = Image::filled(100, 16, 0.5).unwrap();
        // Alone, OffByOne's matches give no inliers; Grid's ten identity matches, pooled, give
        // ten.
        let alone = Pipeline::new(Box::new(Named), Box::new(OffByOne), Box::new(NearIdentity));
        assert!(alone.register(&img, &img).unwrap().homography().is_none());
        let pooled = Pipeline::new(Box::new(Named), Box::new(OffByOne), Box::new(NearIdentity))
            .with_branch(Box::new(Grid), Box::new(Identity));
        let reg = pooled.register(&img, &img).unwrap();
        assert!(reg.homography().is_some());
        assert_eq!((reg.first.len(), reg.matches.len()), (20, 19));
        assert_eq!(reg.estimate.num_inliers(), 10);
        // The branch's matches follow the main branch's, their indices shifted by its 10.
        let m = reg.matches.matches[9];
        assert_eq!((m.query, m.train), (10, 10));
        // Descriptors of one branch only: the joined sets carry none.
        assert!(reg.first.descriptors.is_none());
        let (src, dst) = reg.matches.points(&reg.first, &reg.second).unwrap();
        let inl = reg.estimate.inliers.iter().filter(|&&k| k).count();
        assert_eq!((src.len(), dst.len(), inl), (19, 19, 10));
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
