//! MAGSAC++ (and RANSAC, for information) on the OpenCV fixtures of `tests/fixtures/magsac`,
//! with the tolerances of its README.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{fixture_set, precision};
use xpoint_core::Rejector;
use xpoint_matchers::ransac::{MagsacConfig, MagsacRejector, RansacConfig, RansacRejector};

/// Set name, σ, and OpenCV USAC_MAGSAC's corner error (README table).
const SETS: [(&str, f64, f64); 6] = [
    ("N100_s0.5_o0.3", 0.5, 0.291),
    ("N100_s1.5_o0.5", 1.5, 1.817),
    ("N1000_s0.5_o0.5", 0.5, 0.124),
    ("N1000_s1.5_o0.8", 1.5, 0.334),
    ("N3000_s0.5_o0.8", 0.5, 0.114),
    ("N3000_s1.5_o0.9", 1.5, 0.507),
];

#[test]
fn magsac_meets_fixture_tolerances() {
    let magsac = MagsacRejector::new(MagsacConfig {
        threshold: 2.0,
        confidence: 0.999,
        ..MagsacConfig::default()
    })
    .unwrap();
    let mut failures = vec![];
    for (name, sigma, opencv) in SETS {
        let set = fixture_set(name);
        let est = magsac.estimate(&set.src, &set.dst).unwrap();
        let h = est.homography.expect("a model");
        let err = h.image_corner_error(&set.h_true, 640, 512);
        let vs_opencv = h.image_corner_error(&set.h_magsac, 640, 512);
        let p = precision(&est.inliers, &set.mask_true);
        println!(
            "{name}: corner err {err:.3} px (OpenCV {opencv:.3}), vs OpenCV H {vs_opencv:.3} px, \
             {} inliers, precision {p:.3}, {} iterations",
            est.num_inliers(),
            est.iterations
        );
        let limit = if sigma < 1.0 { 1.5 } else { 3.0 };
        if err > (2.0 * opencv).max(1.0) || p < 0.95 || vs_opencv > limit {
            failures.push(name);
        }
    }
    assert!(failures.is_empty(), "out of tolerance: {failures:?}");
}

#[test]
fn ransac_on_fixtures_for_reference() {
    let ransac = RansacRejector::new(RansacConfig {
        threshold: 2.0,
        confidence: 0.999,
        ..RansacConfig::default()
    })
    .unwrap();
    for (name, _, _) in SETS {
        let set = fixture_set(name);
        let est = ransac.estimate(&set.src, &set.dst).unwrap();
        let h = est.homography.expect("a model");
        let err = h.image_corner_error(&set.h_true, 640, 512);
        let p = precision(&est.inliers, &set.mask_true);
        println!(
            "ransac {name}: corner err {err:.3} px, {} inliers, precision {p:.3}, {} iterations",
            est.num_inliers(),
            est.iterations
        );
        // RANSAC is a baseline only; the 90 % outlier set may defeat it, as it does OpenCV's.
        if !name.ends_with("o0.9") {
            assert!(err < 3.0 && p >= 0.95, "{name}: {err}");
        }
    }
}
