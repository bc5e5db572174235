//! Parity of our SURF with OpenCV 4.10's on the six fixture images under three configs, at
//! the fixture README's tolerances: count within ±2 %, ≥ 97 % of keypoints matched one-to-one
//! (0.5 px, size 2 %, angle 2°), ≥ 97 % of matched descriptors with cosine ≥ 0.99.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::surf_common;

use surf_common::{fixture_configs, fixture_dir, run_parity, IMAGES};

fn check_config(name: &str) {
    let Some(dir) = fixture_dir("surf_parity") else {
        return;
    };
    let cfg = fixture_configs()
        .into_iter()
        .find(|c| c.0 == name)
        .map(|c| c.1)
        .unwrap();
    let mut failures = Vec::new();
    for image in IMAGES {
        let p = run_parity(&dir, image, name, &cfg);
        eprintln!(
            "{name:18} {image:26} ours {:5} ref {:5} count_err {:.4} matched {:.4} desc_ok {:.4}",
            p.ours,
            p.reference,
            p.count_err(),
            p.matched(),
            p.desc_ok
        );
        if p.count_err() > 0.02 || p.matched() < 0.97 || p.desc_ok < 0.97 {
            failures.push(image);
        }
    }
    assert!(failures.is_empty(), "{name}: parity fails on {failures:?}");
}

#[test]
fn surf_parity_opencv_default() {
    check_config("opencv_default");
}

#[test]
fn surf_parity_reference_primary() {
    check_config("reference_primary");
}

#[test]
fn surf_parity_extended_upright() {
    check_config("extended_upright");
}
