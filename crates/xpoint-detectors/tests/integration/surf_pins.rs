//! Exact pins, so that silent behaviour changes fail: keypoint counts on a fixture image, the
//! catalog entry, the YAML config surface and the probability-map conversion.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::surf_common;

use xpoint_core::registry::{catalog, check_example, BuildContext, ComponentKind, DetectorConfig};
use xpoint_core::{Detector, Image};
use xpoint_detectors::surf::{detections_to_prob_map, SurfConfig, SurfDetector};

use surf_common::{fixture_configs, fixture_dir, load_input};

/// Our keypoint counts on `thermal-optical-mp_pair1` per fixture config (OpenCV 4.10 finds
/// 2991, 652 and 1906: one default-config keypoint sits on an interpolation boundary).
const PINNED: [(&str, usize); 3] = [
    ("opencv_default", 2990),
    ("reference_primary", 652),
    ("extended_upright", 1906),
];

#[test]
fn surf_keypoint_counts_are_pinned() {
    let Some(dir) = fixture_dir("surf_pins") else {
        return;
    };
    let (gray, w, h) = load_input(&dir, "thermal-optical-mp_pair1");
    for ((name, cfg), (pin_name, pin)) in fixture_configs().into_iter().zip(PINNED) {
        assert_eq!(name, pin_name);
        let det = SurfDetector::new(cfg).unwrap();
        let (kps, desc) = det.detect_u8(&gray, w, h).unwrap();
        assert_eq!(desc.len(), kps.len());
        eprintln!("{name}: {}", kps.len());
        assert_eq!(kps.len(), pin, "{name}: keypoint count changed");
    }
}

#[test]
fn surf_reference_fallback_retries_at_the_lower_threshold() {
    let Some(dir) = fixture_dir("surf_pins") else {
        return;
    };
    // The visible FLIR image yields 33 keypoints at 1500 in OpenCV: below 100, so the
    // reference's detector retries at 300.
    let (gray, w, h) = load_input(&dir, "vis_FLIR_00006");
    let primary = SurfDetector::new(SurfConfig {
        hessian_threshold: 1500.0,
        ..SurfConfig::default()
    })
    .unwrap();
    let at_300 = SurfDetector::new(SurfConfig {
        hessian_threshold: 300.0,
        ..SurfConfig::default()
    })
    .unwrap();
    let reference = SurfDetector::new(SurfConfig::reference()).unwrap();
    let n1500 = primary.detect_u8(&gray, w, h).unwrap().0.len();
    let n300 = at_300.detect_u8(&gray, w, h).unwrap().0.len();
    let nref = reference.detect_u8(&gray, w, h).unwrap().0.len();
    assert!(n1500 < 100, "{n1500}");
    assert_eq!(nref, n300);
}

#[test]
fn surf_catalog_entry_round_trips() {
    let entry = catalog()
        .into_iter()
        .find(|c| c.kind == ComponentKind::Detector && c.name == "surf")
        .expect("surf is registered");
    check_example(entry).unwrap();
}

#[test]
fn surf_yaml_defaults_and_errors() {
    let cfg: Box<dyn DetectorConfig> = serde_yaml_ng::from_str("type: surf\n").unwrap();
    cfg.validate(&BuildContext::default()).unwrap();
    let det = cfg.build(&BuildContext::default()).unwrap();
    assert!(det
        .detect(&Image::filled(32, 32, 0.0).unwrap())
        .unwrap()
        .is_empty());
    let text = serde_yaml_ng::to_string(&SurfConfig::default()).unwrap();
    for key in [
        "hessian_threshold: 100.0",
        "n_octaves: 4",
        "n_octave_layers: 3",
        "extended: false",
        "upright: false",
    ] {
        assert!(text.contains(key), "{text}");
    }
    let unknown = serde_yaml_ng::from_str::<Box<dyn DetectorConfig>>("type: surf\nhessian: 3\n");
    assert!(unknown.unwrap_err().to_string().contains("hessian"));
    let bad: Box<dyn DetectorConfig> =
        serde_yaml_ng::from_str("type: surf\nsmoothing_kernel_size: 4\n").unwrap();
    let e = bad
        .validate(&BuildContext::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("smoothing_kernel_size"), "{e}");
}

#[test]
fn surf_rgb_input_and_prob_map() {
    let Some(dir) = fixture_dir("surf_pins") else {
        return;
    };
    let (gray, w, h) = load_input(&dir, "vis_FLIR_00006");
    let rgb: Vec<f32> = gray
        .iter()
        .flat_map(|&v| [f32::from(v) / 255.0; 3])
        .collect();
    let img = Image::new(w, h, 3, rgb).unwrap();
    let det = SurfDetector::new(SurfConfig {
        truncate_input: false,
        ..SurfConfig::reference()
    })
    .unwrap();
    let f = det.detect(&img).unwrap();
    let truncating = SurfDetector::new(SurfConfig::reference()).unwrap();
    assert!(!truncating.detect(&img).unwrap().is_empty());
    assert_eq!(f.len(), det.detect_u8(&gray, w, h).unwrap().0.len());
    assert!(f
        .keypoints
        .iter()
        .all(|k| k.scale.is_some() && k.angle.is_some()));
    let map = detections_to_prob_map(&f, w, h, false, 3);
    let ones = map.iter().filter(|&&v| v == 1.0).count();
    assert!(ones <= f.len() && ones + 10 >= f.len());
    let smooth = SurfConfig {
        prob_smoothing: true,
        ..SurfConfig::reference()
    }
    .prob_map(&f, w, h);
    assert!(smooth.iter().all(|&v| (0.0..=1.0).contains(&v)));
    let total: f32 = smooth.iter().sum();
    assert!(total <= ones as f32 + 1e-3);
}
