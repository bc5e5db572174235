//! Images above the working size: registered shrunk with results in full-resolution pixels,
//! or refused when downscaling is off.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::cli::{h_from_json, known_warp, warped_visible};
use crate::common::{assert_clear_failure, root, s, text, xpoint};
use std::path::Path;
use std::process::Output;

use xpoint_core::Image;

/// `xpoint register A B --out OUT --max-pixels MAX` plus `extra` flags.
fn register_within(a: &Path, b: &Path, out: &Path, max: &str, extra: &[&str]) -> Output {
    let mut args = vec!["register", s(a), s(b), "--out", s(out), "--max-pixels", max];
    args.extend_from_slice(extra);
    xpoint(&args)
}

#[test]
fn register_above_the_working_size_reports_full_resolution_pixels() {
    let dir = tempfile::tempdir().unwrap();
    let truth = known_warp();
    let b = warped_visible(dir.path(), &truth, None);
    let a = root().join("data/thermal-optical/visible.png");
    let out = dir.path().join("out");
    // 640×512 images under a 200000-pixel working size: both are registered at 500×400.
    let o = register_within(&a, &b, &out, "200000", &[]);
    assert!(o.status.success(), "{}", text(&o));
    let est = h_from_json(&out.join("homography.json")).expect("a homography");
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("homography.json")).unwrap()).unwrap();
    // At 0.78× the corners lose some precision (about 5 px, against 1.4 px at full size).
    let err = est.image_corner_error(&truth, 640, 512);
    assert!(
        err < 6.0,
        "mean corner error {err:.2} px in full-resolution pixels: {v}"
    );
    assert_eq!(
        v["sizes"],
        serde_json::json!([[640, 512], [640, 512]]),
        "{v}"
    );
    assert_eq!(
        v["registered_at"],
        serde_json::json!([[500, 400], [500, 400]]),
        "{v}"
    );
    let warped = Image::load(out.join("warped.png")).unwrap();
    assert_eq!((warped.width(), warped.height()), (500, 400));

    // An image onto itself at half size is the identity in full-resolution pixels: the map
    // back keeps pixel centres (a half-pixel or scale slip would show here).
    let same = dir.path().join("same");
    let o = register_within(&a, &a, &same, "81920", &[]);
    assert!(o.status.success(), "{}", text(&o));
    let id = h_from_json(&same.join("homography.json")).expect("a homography");
    let err = id.image_corner_error(&xpoint_core::Homography::identity(), 640, 512);
    assert!(err < 1e-6, "identity off by {err} px");

    // Without downscaling the same limit refuses the first image, naming it and the limit.
    let o = register_within(&a, &b, &out, "81920", &["--no-downscale"]);
    assert_clear_failure(&o, &["visible.png", "640x512", "max-pixels"]);
}

#[test]
fn detect_above_the_working_size_reports_full_resolution_keypoints() {
    let dir = tempfile::tempdir().unwrap();
    let a = root().join("data/thermal-optical/visible.png");
    let run = |max: &str, out: &str| -> serde_json::Value {
        let out = dir.path().join(out);
        let o = xpoint(&["detect", s(&a), "--out", s(&out), "--max-pixels", max]);
        assert!(o.status.success(), "{}", text(&o));
        serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap()
    };
    let half = run("81920", "half.json");
    assert_eq!(
        (half["width"].as_u64(), half["height"].as_u64()),
        (Some(640), Some(512))
    );
    let kps = half["keypoints"].as_array().unwrap();
    assert!(!kps.is_empty());
    // Keypoints span the full frame, not the 320×256 one they were found in.
    let max_x = kps
        .iter()
        .map(|k| k["x"].as_f64().unwrap())
        .fold(0.0, f64::max);
    let max_y = kps
        .iter()
        .map(|k| k["y"].as_f64().unwrap())
        .fold(0.0, f64::max);
    assert!(
        max_x > 400.0 && max_x < 640.0 && max_y > 320.0 && max_y < 512.0,
        "{max_x} {max_y}"
    );
    let bad = xpoint(&[
        "detect",
        s(&a),
        "--out",
        s(&dir.path().join("x.json")),
        "--max-pixels",
        "10",
    ]);
    assert_clear_failure(&bad, &["max_pixels", "4096"]);
}
