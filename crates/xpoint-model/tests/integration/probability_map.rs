//! The learned detector's probability map, which homographic adaptation aggregates as a soft
//! map, is the map its keypoints are extracted from: same size as the image, values in
//! `[0, 1]`, and every keypoint sits on a pixel whose probability is its score.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;

use xpoint_core::registry::BuildContext;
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
