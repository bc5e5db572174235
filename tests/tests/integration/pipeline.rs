//! The library's `Pipeline::register` on images above the working size: shrunk, registered,
//! and reported in the images' own pixels; refused when downscaling is off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use xpoint_core::{BuildContext, Homography, Image};
use xpoint_train::ExperimentConfig;

fn visible() -> Image {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..");
    Image::load(root.join("data/thermal-optical/visible.png")).unwrap()
}

#[test]
fn register_shrinks_large_images_and_answers_in_their_pixels() {
    let img = visible();
    let pipeline = ExperimentConfig::default_pipeline()
        .unwrap()
        .build_pipeline(&BuildContext::default())
        .unwrap()
        .with_max_pixels(81920, true);
    let reg = pipeline.register(&img, &img).unwrap();
    let h = reg.homography().expect("a homography");
    assert!(
        h.image_corner_error(&Homography::identity(), 640, 512) < 1e-6,
        "{h:?}"
    );
    // Keypoints are in the 640×512 frame, not the 320×256 one they were found in.
    let max_x = reg.first.keypoints.iter().map(|k| k.x).fold(0.0, f32::max);
    assert!(max_x > 400.0 && max_x < 640.0, "{max_x}");

    let refusing = pipeline.with_max_pixels(81920, false);
    let e = refusing.register(&img, &img).unwrap_err().to_string();
    assert!(e.contains("640x512") && e.contains("max_pixels"), "{e}");
}
