//! RIFT2's vector rows (FAST scores, phase-congruency combination and pixels, the descriptor
//! histograms) give the scalar rows' features on a real thermal image. A process of its own:
//! the vector switch of `xpoint_kernels::simd` is process-wide.
#![allow(clippy::unwrap_used)]

use std::path::Path;

use xpoint_core::{Detector, Features, Image};
use xpoint_detectors::rift2::{Rift2Config, Rift2Detector};
use xpoint_kernels::simd;

fn features() -> Features {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/thermal-optical/thermal.png");
    let image = Image::load(path).unwrap();
    Rift2Detector::new(Rift2Config::default())
        .unwrap()
        .detect(&image)
        .unwrap()
}

#[test]
fn vector_and_scalar_rows_give_the_same_features() {
    simd::set_enabled(false);
    let scalar = features();
    simd::set_enabled(true);
    let vector = features();
    assert!(scalar.len() > 500, "{} keypoints", scalar.len());
    assert_eq!(scalar.len(), vector.len());
    for (a, b) in scalar.keypoints.iter().zip(&vector.keypoints) {
        assert_eq!((a.x, a.y), (b.x, b.y));
        assert!(
            (a.score - b.score).abs() <= 1e-6 * (1.0 + a.score.abs()),
            "{a:?} {b:?}"
        );
    }
    let (da, db) = (scalar.descriptors.unwrap(), vector.descriptors.unwrap());
    let worst = da
        .as_slice()
        .iter()
        .zip(db.as_slice())
        .map(|(x, y)| (x - y).abs())
        .fold(0f32, f32::max);
    assert!(worst <= 1e-5, "descriptors differ by {worst:e}");
}
