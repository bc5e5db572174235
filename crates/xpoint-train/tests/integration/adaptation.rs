//! Homographic adaptation end to end with a synthetic detector on synthetic blobs: the views
//! are warped, detected and brought back consistently, with both warpers.

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::registry::{AcceptanceConfig, BuildContext};
use xpoint_core::{Detector, Features, Image, Keypoint, Result};
use xpoint_train::labels::{
    AdaptationSettings, GaussianProductConfig, HomographicAdaptation, PairLabels,
    ProposedWindowConfig, WindowConfig,
};

/// Local maxima above 0.5 in a 3×3 neighbourhood, at the intensity centroid.
#[derive(Debug)]
struct BlobDetector;

impl Detector for BlobDetector {
    fn detect(&self, img: &Image) -> Result<Features> {
        let (w, h) = (img.width(), img.height());
        let v = |x: usize, y: usize| img.get(x, y, 0);
        let mut kps = Vec::new();
        for y in 1..h - 1 {
            for x in 1..w - 1 {
                let c = v(x, y);
                let is_max = c > 0.5
                    && (0..3)
                        .all(|j| (0..3).all(|i| (i, j) == (1, 1) || v(x + i - 1, y + j - 1) < c));
                if is_max {
                    kps.push(Keypoint::new(x as f32, y as f32, c));
                }
            }
        }
        Features::new(kps, None)
    }
}

const BLOBS: [(f64, f64); 4] = [(60.0, 50.0), (100.0, 70.0), (80.0, 110.0), (130.0, 100.0)];

fn blob_image(w: usize, h: usize) -> Image {
    let mut data = vec![0.0f32; w * h];
    for (y, row) in data.chunks_mut(w).enumerate() {
        for (x, v) in row.iter_mut().enumerate() {
            let s: f64 = BLOBS
                .iter()
                .map(|&(bx, by)| {
                    (-((x as f64 - bx).powi(2) + (y as f64 - by).powi(2)) / 18.0).exp()
                })
                .sum();
            *v = s.min(1.0) as f32;
        }
    }
    Image::from_gray(w, h, data).unwrap()
}

fn settings(reference_compat: bool) -> AdaptationSettings {
    AdaptationSettings {
        num_homographies: 6,
        homographies: xpoint_geometry::HomographyParams {
            perspective_amplitude_x: 0.1,
            perspective_amplitude_y: 0.1,
            max_angle: 0.5,
            ..Default::default()
        },
        erosion_radius: 3,
        mask_border: true,
        min_count: 3,
        detection_threshold: 0.015,
        nms_size: 8,
        top_k: 0,
        reference_compat,
        soft_maps: true,
    }
}

#[test]
fn labels_land_on_the_blobs_for_every_rule_and_warper() {
    let img = blob_image(190, 160);
    let ctx = BuildContext::default();
    let rules: Vec<Box<dyn AcceptanceConfig>> = vec![
        Box::new(GaussianProductConfig::default()),
        Box::new(WindowConfig::default()),
        Box::new(ProposedWindowConfig::default()),
    ];
    for compat in [false, true] {
        for rule in &rules {
            let ha = HomographicAdaptation::new(
                Box::new(BlobDetector),
                rule.build(&ctx).unwrap(),
                settings(compat),
            )
            .unwrap();
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            let l = ha.label("blobs", &img, &img, &mut rng).unwrap();
            for pts in [&l.first, &l.second] {
                assert_eq!(pts.len(), BLOBS.len(), "{rule:?} compat {compat}: {pts:?}");
                for &(bx, by) in &BLOBS {
                    let d = pts
                        .iter()
                        .map(|&[x, y]| {
                            ((f64::from(x) - bx).powi(2) + (f64::from(y) - by).powi(2)).sqrt()
                        })
                        .fold(f64::INFINITY, f64::min);
                    assert!(
                        d <= 1.5,
                        "{rule:?} compat {compat}: blob ({bx},{by}) nearest label {d}"
                    );
                }
            }
            // Same seed, same labels.
            let mut rng = ChaCha8Rng::seed_from_u64(7);
            assert_eq!(ha.label("blobs", &img, &img, &mut rng).unwrap(), l);
        }
    }
}

#[test]
fn pair_size_mismatch_and_bad_settings_are_errors() {
    let ctx = BuildContext::default();
    let rule = || WindowConfig::default().build(&ctx).unwrap();
    let ha = HomographicAdaptation::new(Box::new(BlobDetector), rule(), settings(true)).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let a = Image::filled(40, 30, 0.0).unwrap();
    let b = Image::filled(41, 30, 0.0).unwrap();
    assert!(ha
        .label("p", &a, &b, &mut rng)
        .unwrap_err()
        .to_string()
        .contains("41x30"));
    let mut s = settings(true);
    s.num_homographies = 0;
    assert!(HomographicAdaptation::new(Box::new(BlobDetector), rule(), s).is_err());
}

/// A detector whose probability map is the image to the 16th power (peaks as sharp as a
/// network's) and whose thresholded detections are empty: labels can only come from the soft
/// maps.
#[derive(Debug)]
struct SoftOnly;

impl Detector for SoftOnly {
    fn detect(&self, _: &Image) -> Result<Features> {
        Features::new(Vec::new(), None)
    }

    fn probability_map(&self, img: &Image) -> Result<Option<xpoint_core::traits::ProbMap>> {
        Ok(Some(xpoint_core::traits::ProbMap {
            width: img.width(),
            height: img.height(),
            data: img.data().iter().map(|v| v.powi(16)).collect(),
        }))
    }
}

/// Labels of the blob image (as both spectra) from `detector` under the proposed window,
/// with `soft_maps` as given.
fn blob_labels(detector: Box<dyn Detector>, soft: bool) -> PairLabels {
    let img = blob_image(190, 160);
    let mut s = settings(false);
    s.soft_maps = soft;
    let rule = ProposedWindowConfig::default()
        .build(&BuildContext::default())
        .unwrap();
    let ha = HomographicAdaptation::new(detector, rule, s).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    ha.label("blobs", &img, &img, &mut rng).unwrap()
}

#[test]
fn soft_maps_are_aggregated_when_the_detector_has_them() {
    for soft in [true, false] {
        let l = blob_labels(Box::new(SoftOnly), soft);
        if !soft {
            assert!(l.first.is_empty() && l.second.is_empty(), "{l:?}");
            continue;
        }
        assert_eq!(l.first.len(), BLOBS.len(), "{:?}", l.first);
        for &(bx, by) in &BLOBS {
            let near = l.first.iter().any(|&[x, y]| {
                (f64::from(x) - bx).abs() <= 1.0 && (f64::from(y) - by).abs() <= 1.0
            });
            assert!(near, "blob ({bx},{by}): {:?}", l.first);
        }
    }
}

/// A classical detector that finds nothing itself but shapes its detection map (as SURF's
/// `prob_smoothing` does): label export must aggregate that map, whatever `soft_maps` says.
#[derive(Debug)]
struct ShapedMap;

impl Detector for ShapedMap {
    fn detect(&self, _: &Image) -> Result<Features> {
        Features::new(Vec::new(), None)
    }

    fn detection_map(&self, img: &Image) -> Result<Option<xpoint_core::traits::ProbMap>> {
        SoftOnly.probability_map(img)
    }
}

#[test]
fn a_detectors_own_detection_map_is_aggregated() {
    for soft in [true, false] {
        let l = blob_labels(Box::new(ShapedMap), soft);
        assert_eq!(l.first.len(), BLOBS.len(), "soft {soft}: {:?}", l.first);
    }
}
