//! The `pyramid` wrapper: positions found on a shrunk level come back to the full image's pixel
//! (centres at integers), every level's features are concatenated in scale order, and bad
//! scales or keys are errors that name them.

// Helpers outside #[test] functions are test code too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::f32::consts::FRAC_1_SQRT_2;

use xpoint_core::registry::{catalog, check_example, BuildContext, DetectorConfig};
use xpoint_core::{Descriptors, Detector, Features, Image, Keypoint, Result};
use xpoint_detectors::pyramid::{PyramidConfig, PyramidDetector};
use xpoint_detectors::rift2::{Rift2Config, Rift2Detector};

use crate::samples::crop;
use xpoint_detectors::surf::{SurfConfig, SurfDetector};

/// One keypoint at the intensity centroid of the image (characteristic scale 3 px), with the
/// level's size as its 2-D descriptor: a detector whose answer is known at every scale.
#[derive(Debug)]
struct Centroid;

impl Detector for Centroid {
    fn detect(&self, image: &Image) -> Result<Features> {
        let (mut sum, mut sx, mut sy) = (0.0f64, 0.0f64, 0.0f64);
        for y in 0..image.height() {
            for x in 0..image.width() {
                let v = f64::from(image.get(x, y, 0));
                sum += v;
                sx += v * x as f64;
                sy += v * y as f64;
            }
        }
        let mut kp = Keypoint::new((sx / sum) as f32, (sy / sum) as f32, 1.0);
        kp.scale = Some(3.0);
        let desc = Descriptors::new(2, vec![image.width() as f32, image.height() as f32])?;
        Features::new(vec![kp], Some(desc))
    }
}

/// One keypoint per 16 pixels of width, without descriptors.
#[derive(Debug)]
struct PerWidth;

impl Detector for PerWidth {
    fn detect(&self, image: &Image) -> Result<Features> {
        let kps = (0..image.width() / 16)
            .map(|i| Keypoint::new(i as f32 * 16.0, 0.0, 1.0))
            .collect();
        Features::new(kps, None)
    }
}

/// A Gaussian blob (σ = 5 px) centred at a fractional position of a dark 240 × 180 image.
fn blob(cx: f64, cy: f64) -> Image {
    let (w, h) = (240, 180);
    let data = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f64 - cx, (i / w) as f64 - cy);
            (-(x * x + y * y) / (2.0 * 25.0)).exp() as f32
        })
        .collect();
    Image::from_gray(w, h, data).unwrap()
}

fn parse(yaml: &str) -> Box<dyn DetectorConfig> {
    serde_yaml_ng::from_str(yaml).unwrap()
}

#[test]
fn levels_map_back_to_full_resolution_pixels() {
    let (cx, cy) = (101.3, 77.6);
    let det = PyramidDetector::new(Box::new(Centroid), vec![1.0, FRAC_1_SQRT_2, 0.5, 0.3]).unwrap();
    let f = det.detect(&blob(cx, cy)).unwrap();
    assert_eq!(f.len(), 4);
    let d = f.descriptors.as_ref().unwrap();
    // Level widths: the image's, then shrunk ones (each side rounded down).
    assert_eq!(d.row(0)[0], 240.0);
    assert_eq!(d.row(3)[0], 72.0);
    for (i, k) in f.keypoints.iter().enumerate() {
        // Without the half-pixel shift a halved level would be off by half a pixel.
        let err = (f64::from(k.x) - cx).hypot(f64::from(k.y) - cy);
        assert!(err < 0.05, "level {i}: ({}, {}) is {err} px off", k.x, k.y);
        // The characteristic scale grows by the mean of the two axes' factors.
        let (sx, sy) = (
            f64::from(d.row(i)[0]) / 240.0,
            f64::from(d.row(i)[1]) / 180.0,
        );
        let want = 3.0 / (sx * sy).sqrt();
        assert!(
            (f64::from(k.scale.unwrap()) - want).abs() < 1e-3,
            "level {i}: scale {:?}, want {want}",
            k.scale
        );
    }
}

#[test]
fn features_of_all_levels_are_concatenated() {
    let img = Image::filled(200, 150, 0.5).unwrap();
    let det = PyramidDetector::new(Box::new(PerWidth), vec![1.0, 0.5, 0.25]).unwrap();
    let f = det.detect(&img).unwrap();
    // Widths 200, 100, 50: 12 + 6 + 3 keypoints, no descriptors.
    assert_eq!(f.len(), 12 + 6 + 3);
    assert!(f.descriptors.is_none());
    assert_eq!(det.keypoints(&img).unwrap(), f.keypoints);
    // Level 0.5's second keypoint: x = 16 there, (16 + 0.5) / 0.5 − 0.5 = 32.5 here.
    assert_eq!(f.keypoints[13].x, 32.5);
}

#[test]
fn rift2_levels_concatenate_with_one_descriptor_length() {
    let img = crop("data/thermal-optical/thermal.png", 100, 50, 240, 180);
    let rift2 = Rift2Detector::new(Rift2Config::default()).unwrap();
    let det = PyramidDetector::new(Box::new(rift2.clone()), vec![1.0, FRAC_1_SQRT_2]).unwrap();
    det.prepare(img.width(), img.height()).unwrap();
    let f = det.detect(&img).unwrap();
    let full = rift2.detect(&img).unwrap();
    assert!(
        f.len() > full.len() && !full.is_empty(),
        "{} vs {}",
        f.len(),
        full.len()
    );
    // The first level is the image itself, unchanged.
    assert_eq!(f.keypoints[..full.len()], full.keypoints[..]);
    let d = f.descriptors.as_ref().unwrap();
    assert_eq!((d.dim(), d.len()), (216, f.len()));
    // The keypoint-only path and the pair path find the same.
    assert_eq!(det.keypoints(&img).unwrap(), f.keypoints);
    let other = crop("data/thermal-optical/visible.png", 0, 0, 200, 160);
    let (a, b) = det.detect_pair(&img, &other).unwrap();
    assert_eq!(a, f);
    assert_eq!(b, det.detect(&other).unwrap());
}

#[test]
fn surf_smoothing_maps_every_levels_keypoints_and_rift2_draws_none() {
    let img = crop("data/thermal-optical/thermal.png", 100, 50, 240, 180);
    let cfg = SurfConfig {
        prob_smoothing: true,
        ..SurfConfig::default()
    };
    let surf = SurfDetector::new(cfg.clone()).unwrap();
    let det = PyramidDetector::new(Box::new(surf), vec![1.0, FRAC_1_SQRT_2]).unwrap();
    let kps = Features::new(det.keypoints(&img).unwrap(), None).unwrap();
    assert!(!kps.is_empty());
    let map = det.detection_map(&img).unwrap().unwrap();
    assert_eq!((map.width, map.height), (img.width(), img.height()));
    assert_eq!(map.data, cfg.prob_map(&kps, img.width(), img.height()));
    let rift2 = Rift2Detector::new(Rift2Config::default()).unwrap();
    let det = PyramidDetector::new(Box::new(rift2), vec![1.0, FRAC_1_SQRT_2]).unwrap();
    assert!(det.detection_map(&img).unwrap().is_none());
}

#[test]
fn bad_scales_are_errors_naming_the_key() {
    let ctx = BuildContext::default();
    for (scales, value) in [
        ("[]", "[]"),
        ("[1.0, 0.0]", "0"),
        ("[1.0, -0.5]", "-0.5"),
        ("[1.5]", "1.5"),
        ("[1.0, .nan]", "NaN"),
        ("[1.0, 0.5, 0.5]", "0.5"),
    ] {
        let cfg = parse(&format!("type: pyramid\nscales: {scales}\n"));
        let e = cfg.validate(&ctx).unwrap_err().to_string();
        assert!(e.contains("`scales`") && e.contains(value), "{scales}: {e}");
        assert!(cfg.checked_build(&ctx).is_err());
    }
    // The wrapped detector's own errors come under `detector`.
    let e = parse("type: pyramid\ndetector: { type: rift2, npt: 0 }\n")
        .validate(&ctx)
        .unwrap_err()
        .to_string();
    assert!(e.contains("detector") && e.contains("npt"), "{e}");
}

#[test]
fn levels_too_small_or_repeated_are_errors_at_detection() {
    let img = Image::filled(200, 150, 0.5).unwrap();
    let small = PyramidDetector::new(Box::new(PerWidth), vec![1.0, 0.1]).unwrap();
    for e in [
        small.detect(&img).unwrap_err().to_string(),
        small.keypoints(&img).unwrap_err().to_string(),
        small.prepare(200, 150).unwrap_err().to_string(),
    ] {
        assert!(
            e.contains("`scales`") && e.contains("0.1") && e.contains("20x15"),
            "{e}"
        );
    }
    // Scales this close give one size after rounding.
    let same = PyramidDetector::new(Box::new(PerWidth), vec![0.5, 0.50001]).unwrap();
    let e = same.detect(&img).unwrap_err().to_string();
    assert!(e.contains("0.50001") && e.contains("100x75"), "{e}");
    // An image smaller than the minimum is still detected at its own size.
    let tiny = Image::filled(20, 10, 0.5).unwrap();
    let one = PyramidDetector::new(Box::new(PerWidth), vec![1.0]).unwrap();
    assert_eq!(one.detect(&tiny).unwrap().len(), 1);
}

#[test]
fn mixed_descriptor_lengths_are_an_error() {
    /// Descriptors only at full size.
    #[derive(Debug)]
    struct FullOnly;
    impl Detector for FullOnly {
        fn detect(&self, image: &Image) -> Result<Features> {
            let desc = (image.width() == 200).then(|| Descriptors::empty(4));
            Features::new(Vec::new(), desc)
        }
    }
    let det = PyramidDetector::new(Box::new(FullOnly), vec![1.0, 0.5]).unwrap();
    let e = det
        .detect(&Image::filled(200, 150, 0.5).unwrap())
        .unwrap_err()
        .to_string();
    assert!(e.contains("0.5") && e.contains("4-D"), "{e}");
}

#[test]
fn unknown_keys_are_errors_naming_them() {
    for (yaml, key) in [
        ("type: pyramid\nscale: [1.0]\n", "scale"),
        (
            "type: pyramid\ndetector: { type: rift2, npts: 3 }\n",
            "npts",
        ),
        ("type: pyramid\ndetector: { type: nope }\n", "nope"),
    ] {
        let e = serde_yaml_ng::from_str::<Box<dyn DetectorConfig>>(yaml).unwrap_err();
        assert!(e.to_string().contains(key), "{yaml}: {e}");
    }
}

#[test]
fn yaml_round_trips_with_defaults_filled_in() {
    let text = serde_yaml_ng::to_string(&parse("type: pyramid\n")).unwrap();
    assert!(
        text.contains("type: rift2") && text.contains("0.7071") && text.contains("npt: 1000"),
        "{text}"
    );
    let cfg = parse("type: pyramid\ndetector: { type: surf }\nscales: [1.0, 0.84]\n");
    let text = serde_yaml_ng::to_string(&cfg).unwrap();
    assert!(
        text.contains("type: surf") && text.contains("0.84"),
        "{text}"
    );
    assert_eq!(serde_yaml_ng::to_string(&parse(&text)).unwrap(), text);
    let d = PyramidConfig::default();
    assert_eq!(d.scales, vec![1.0, FRAC_1_SQRT_2, 0.5]);
    cfg.checked_build(&BuildContext::default()).unwrap();
}

#[test]
fn pyramid_catalog_example_round_trips() {
    let info = catalog()
        .into_iter()
        .find(|c| c.name == "pyramid")
        .expect("pyramid is registered");
    check_example(info).unwrap();
}
