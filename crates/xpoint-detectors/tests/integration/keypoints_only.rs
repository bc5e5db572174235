//! The keypoint-only path of homographic adaptation (`Detector::keypoints`) finds exactly the
//! keypoints of a full detection, in the same order, for every setting that changes which
//! keypoints survive description (orientation, border fit, sub-pixel offsets, fallbacks).

// Helpers outside #[test] functions are test code too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::{Detector, Image};
use xpoint_detectors::rift2::{Rift2Config, Rift2Detector};

use crate::samples::crop;
use xpoint_detectors::surf::{SurfConfig, SurfDetector};

fn images() -> Vec<Image> {
    vec![
        crop("data/thermal-optical/thermal.png", 100, 50, 240, 180),
        crop("data/thermal-optical/visible.png", 0, 0, 200, 160),
        crop("data/infrared-optical/infrared.jpg", 150, 200, 220, 200),
        Image::filled(64, 48, 0.5).unwrap(),
    ]
}

fn assert_same(det: &dyn Detector, what: &str) {
    for (i, img) in images().iter().enumerate() {
        let full = det.detect(img).unwrap().keypoints;
        let only = det.keypoints(img).unwrap();
        assert_eq!(only, full, "{what}, image {i}");
    }
}

#[test]
fn rift2_keypoints_equal_detection() {
    let settings = [
        ("default", Rift2Config::default()),
        (
            "python_compat",
            Rift2Config {
                python_compat: true,
                ..Rift2Config::default()
            },
        ),
        (
            "subpixel, no orientation",
            Rift2Config {
                subpixel: true,
                orientation: false,
                ..Rift2Config::default()
            },
        ),
        (
            "spread, npt 300",
            Rift2Config {
                spread_cells: Some(4),
                npt: 300,
                ..Rift2Config::default()
            },
        ),
        (
            "anms, npt 300",
            Rift2Config {
                anms: Some(0.9),
                npt: 300,
                ..Rift2Config::default()
            },
        ),
    ];
    let mut some = 0;
    for (what, cfg) in settings {
        let det = Rift2Detector::new(cfg).unwrap();
        assert_same(&det, what);
        some += det.keypoints(&images()[0]).unwrap().len();
    }
    assert!(some > 100, "the crops must have keypoints to compare");
}

#[test]
fn surf_keypoints_equal_detection() {
    let settings = [
        ("default", SurfConfig::default()),
        ("reference", SurfConfig::reference()),
        (
            "upright, extended",
            SurfConfig {
                upright: true,
                extended: true,
                ..SurfConfig::default()
            },
        ),
        (
            "fallback",
            SurfConfig {
                hessian_threshold: 5000.0,
                fallback_threshold: Some(100.0),
                min_keypoints: 50,
                ..SurfConfig::default()
            },
        ),
    ];
    let mut some = 0;
    for (what, cfg) in settings {
        let det = SurfDetector::new(cfg).unwrap();
        assert_same(&det, what);
        some += det.keypoints(&images()[0]).unwrap().len();
    }
    assert!(some > 50, "the crops must have keypoints to compare");
}
