//! Repeatability of SURF on the Oxford graffiti pair 1 → 3 with its true homography
//! (`../shared/fixtures/graffiti`), against OpenCV 4.10's keypoints on the same input.
//!
//! Repeatability: the fraction of keypoints that, mapped into the other image by the true
//! homography (and visible there), land within 3 px of a keypoint of the other image; both
//! directions pooled.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::surf_common;

use xpoint_core::{Homography, Point};
use xpoint_detectors::surf::{SurfConfig, SurfDetector};

use surf_common::{fixture_dir, load_input, load_reference};

const EPS_PX: f64 = 3.0;

fn visible_hits(a: &[Point], b: &[Point], h: &Homography, w: usize, hgt: usize) -> (usize, usize) {
    let (mut vis, mut hits) = (0, 0);
    for p in a {
        let Some(q) = h.try_apply(*p) else { continue };
        if q.x < 0.0 || q.y < 0.0 || q.x > (w - 1) as f64 || q.y > (hgt - 1) as f64 {
            continue;
        }
        vis += 1;
        if b.iter().any(|r| r.distance(&q) <= EPS_PX) {
            hits += 1;
        }
    }
    (vis, hits)
}

fn repeatability(a: &[Point], b: &[Point], h: &Homography, w: usize, hgt: usize) -> f64 {
    let (va, ha) = visible_hits(a, b, h, w, hgt);
    let (vb, hb) = visible_hits(b, a, &h.inverse(), w, hgt);
    (ha + hb) as f64 / (va + vb).max(1) as f64
}

fn load_h(dir: &std::path::Path) -> Homography {
    let text = std::fs::read_to_string(dir.join("H1to3.json")).unwrap();
    let v: serde_yaml_ng::Value = serde_yaml_ng::from_str(&text).unwrap();
    let rows = v.get("H_1_to_3").and_then(|r| r.as_sequence()).unwrap();
    let mut m = [[0.0; 3]; 3];
    for (r, row) in rows.iter().enumerate() {
        for (c, x) in row.as_sequence().unwrap().iter().enumerate() {
            m[r][c] = x.as_f64().unwrap();
        }
    }
    Homography::from_rows(m).unwrap()
}

#[test]
fn surf_graffiti_repeatability_matches_opencv() {
    let Some(shared) = xpoint_core::testutil::shared_dir("graffiti_repeatability") else {
        return;
    };
    let surf_dir = fixture_dir("graffiti_repeatability").unwrap();
    let h = load_h(&shared.join("fixtures").join("graffiti"));
    for (name, cfg) in [
        ("opencv_default", SurfConfig::default()),
        (
            "reference_primary",
            SurfConfig {
                hessian_threshold: 1500.0,
                ..SurfConfig::default()
            },
        ),
    ] {
        let det = SurfDetector::new(cfg).unwrap();
        let mut ours = Vec::new();
        let mut theirs = Vec::new();
        let mut size = (0, 0);
        for image in ["graffiti_graf1", "graffiti_graf3"] {
            let (gray, w, hgt) = load_input(&surf_dir, image);
            size = (w, hgt);
            let (kps, _) = det.detect_u8(&gray, w, hgt).unwrap();
            ours.push(
                kps.iter()
                    .map(|k| k.to_keypoint().point())
                    .collect::<Vec<_>>(),
            );
            let (rk, _) = load_reference(&surf_dir, image, name);
            theirs.push(rk.iter().map(|k| Point::new(k.x, k.y)).collect::<Vec<_>>());
        }
        let r_ours = repeatability(&ours[0], &ours[1], &h, size.0, size.1);
        let r_cv = repeatability(&theirs[0], &theirs[1], &h, size.0, size.1);
        eprintln!("{name}: repeatability ours {r_ours:.4}, OpenCV {r_cv:.4}");
        assert!(
            (r_ours - r_cv).abs() <= 0.02,
            "{name}: repeatability {r_ours:.4} vs OpenCV {r_cv:.4}"
        );
    }
}
