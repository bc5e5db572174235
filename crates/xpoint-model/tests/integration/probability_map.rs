//! The learned detector's probability map, which homographic adaptation aggregates as a soft
//! map, is the map its keypoints are extracted from: same size as the image, values in
//! `[0, 1]`, and every keypoint sits on a pixel whose probability is its score.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;

use xpoint_core::registry::BuildContext;
use xpoint_core::traits::ProbMap;
use xpoint_core::{Detector, Image};
use xpoint_model::{ExtractConfig, LearnedDetector, ModelConfig, XPointModel};

const MODEL: &str = "
encoder: { type: cnn, channels: [1, 8, 8, 16, 16], reflection_pad: true }
heads:
  interest_point: { type: cell65, final_batch_norm: true, reflection_pad: true }
  descriptor: { type: dense, dim: 16 }
";

#[test]
fn keypoints_lie_on_the_probability_map() {
    let cfg: ModelConfig = serde_yaml_ng::from_str(MODEL).unwrap();
    let model = XPointModel::build(&cfg, &BuildContext::default()).unwrap();
    let extract = ExtractConfig {
        detection_threshold: 0.0,
        nms_size: 4,
        ..ExtractConfig::default()
    };
    let det = LearnedDetector::new(Arc::new(model), extract);
    // Not a multiple of 8, so the padded border is cut off again.
    let (w, h) = (70, 53);
    let data = (0..w * h)
        .map(|i| (((i % w) as f32 * 0.37).sin() * ((i / w) as f32 * 0.21).cos() + 1.0) / 2.0)
        .collect();
    let img = Image::from_gray(w, h, data).unwrap();
    let map = det.probability_map(&img).unwrap().unwrap();
    assert_eq!((map.width, map.height, map.data.len()), (w, h, w * h));
    assert!(map.data.iter().all(|v| (0.0..=1.0).contains(v)));
    let f = det.detect(&img).unwrap();
    assert!(!f.is_empty());
    for k in &f.keypoints {
        let (x, y) = (k.x.round() as usize, k.y.round() as usize);
        let p = map.data[y * w + x];
        assert!((p - k.score).abs() < 1e-6, "{k:?}: map {p}");
    }
    let nan = Image::from_gray(w, h, vec![f32::NAN; w * h]).unwrap();
    assert!(det.probability_map(&nan).is_err());
}

/// `detect_from_maps` extracts from maps derived from the same inference: the map itself gives
/// `detect`'s features, an emptied map none, and a map of another size is an error.
#[test]
fn features_come_from_maps_derived_from_one_inference() {
    let cfg: ModelConfig = serde_yaml_ng::from_str(MODEL).unwrap();
    let model = XPointModel::build(&cfg, &BuildContext::default()).unwrap();
    let extract = ExtractConfig {
        detection_threshold: 0.0,
        nms_size: 4,
        ..ExtractConfig::default()
    };
    let det = LearnedDetector::new(Arc::new(model), extract);
    let (w, h) = (48, 40);
    let data = (0..w * h)
        .map(|i| (((i % w) as f32 * 0.31).cos() * ((i / w) as f32 * 0.17).sin() + 1.0) / 2.0)
        .collect();
    let img = Image::from_gray(w, h, data).unwrap();
    let zeros = |p: &ProbMap| ProbMap::zeros(p.width, p.height);
    let got = det
        .detect_from_maps(&img, &|p| vec![p.clone(), zeros(p)])
        .unwrap()
        .unwrap();
    assert_eq!(got.len(), 2);
    let want = det.detect(&img).unwrap();
    assert!(!want.is_empty());
    assert_eq!(got[0], want);
    assert!(got[1].is_empty());
    let e = det
        .detect_from_maps(&img, &|_| vec![ProbMap::zeros(w, h + 1)])
        .unwrap_err();
    assert!(e.to_string().contains("48x41"), "{e}");
}
