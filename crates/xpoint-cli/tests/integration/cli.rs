//! The `xpoint` binary end to end: help and version, the catalog, config validation, and
//! `register` on the shipped thermal/visible pair, including bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{assert_clear_failure, root, s, text, xpoint};

use std::path::{Path, PathBuf};
use std::process::Output;

use xpoint_core::{Homography, Image};
use xpoint_geometry::warp::{warp_perspective, Border, Interpolation};

#[test]
fn version_and_help_on_every_command() {
    let v = xpoint(&["--version"]);
    assert!(v.status.success() && text(&v).contains(env!("CARGO_PKG_VERSION")));
    // Every command the top-level help lists, so a new command is covered by itself.
    let top = xpoint(&["--help"]);
    let top = text(&top);
    let commands: Vec<&str> = top
        .lines()
        .skip_while(|l| !l.starts_with("Commands:"))
        .skip(1)
        .take_while(|l| l.starts_with("  "))
        .filter_map(|l| l.split_whitespace().next())
        .filter(|c| *c != "help")
        .collect();
    for cmd in [
        "register", "detect", "label", "train", "eval", "ablate", "convert",
    ] {
        assert!(commands.contains(&cmd), "{cmd} missing from --help:\n{top}");
    }
    for cmd in commands {
        let o = xpoint(&[cmd, "--help"]);
        assert!(o.status.success(), "{cmd} --help failed: {}", text(&o));
        assert!(text(&o).contains("Usage"), "{cmd}: {}", text(&o));
    }
}

#[test]
fn list_groups_components_by_kind() {
    let o = xpoint(&["list"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for needle in [
        "detector:",
        "rift2",
        "matcher:",
        "mnn",
        "outlier rejector:",
        "magsac",
        "ransac",
    ] {
        assert!(t.contains(needle), "missing {needle} in:\n{t}");
    }
}

#[test]
fn validate_config_exit_codes() {
    let good = root().join("configs/default.yaml");
    let o = xpoint(&["validate-config", s(&good)]);
    assert!(o.status.success(), "{}", text(&o));
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("bad.yaml");
    std::fs::write(&bad, "infer:\n  matcher: { type: nope }\n").unwrap();
    let o = xpoint(&["validate-config", s(&bad)]);
    assert_clear_failure(&o, &["bad.yaml", "infer.matcher", "mnn"]);
}

fn read_h(path: &Path) -> Homography {
    let txt = std::fs::read_to_string(path).unwrap();
    let v: Vec<f64> = txt.split_whitespace().map(|s| s.parse().unwrap()).collect();
    Homography::from_rows([[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]]).unwrap()
}

pub(crate) fn h_from_json(path: &Path) -> Option<Homography> {
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap();
    let rows: Option<[[f64; 3]; 3]> = serde_json::from_value(v["H"].clone()).unwrap();
    rows.map(|r| Homography::from_rows(r).unwrap())
}

/// A rotation of 8°, a scale of 0.95, a shift and a mild perspective about the image centre.
pub(crate) fn known_warp() -> Homography {
    Homography::from_rows([
        [9.52587801e-01, -1.43097379e-01, 7.05276104e+01],
        [1.40989363e-01, 9.33214956e-01, -3.94708324e+01],
        [3.37012806e-05, -3.35485751e-05, 1.0],
    ])
    .unwrap()
}

/// Writes `visible.png` warped by `h` into `dir`, optionally cropped at its origin (a crop at
/// the origin leaves the homography unchanged).
pub(crate) fn warped_visible(dir: &Path, h: &Homography, crop: Option<(usize, usize)>) -> PathBuf {
    let src = Image::load(root().join("data/thermal-optical/visible.png")).unwrap();
    let (w, hgt) = crop.unwrap_or((src.width(), src.height()));
    let warped = warp_perspective(
        &src,
        h,
        w,
        hgt,
        Interpolation::Bilinear,
        Border::Constant(0.0),
    )
    .unwrap();
    let p = dir.join("warped.png");
    warped.save_png(&p).unwrap();
    p
}

fn register_ok(a: &Path, b: &Path, out: &Path) -> Homography {
    let o = xpoint(&["register", s(a), s(b), "--out", s(out)]);
    assert!(o.status.success(), "{}", text(&o));
    for f in [
        "homography.json",
        "matches.png",
        "warped.png",
        "checkerboard.png",
        "config.yaml",
    ] {
        assert!(out.join(f).is_file(), "missing {f}");
    }
    h_from_json(&out.join("homography.json")).expect("a homography")
}

#[test]
fn register_recovers_a_known_warp_of_the_aligned_sample() {
    let dir = tempfile::tempdir().unwrap();
    let truth = known_warp();
    let b = warped_visible(dir.path(), &truth, None);
    let est = register_ok(
        &root().join("data/thermal-optical/visible.png"),
        &b,
        &dir.path().join("out"),
    );
    let err = est.image_corner_error(&truth, 640, 512);
    assert!(err < 3.0, "mean corner error {err:.2} px");
}

#[test]
fn register_accepts_images_of_different_sizes() {
    let dir = tempfile::tempdir().unwrap();
    let truth = known_warp();
    let b = warped_visible(dir.path(), &truth, Some((560, 448)));
    let out = dir.path().join("out");
    let est = register_ok(&root().join("data/thermal-optical/visible.png"), &b, &out);
    let err = est.image_corner_error(&truth, 640, 512);
    assert!(err < 5.0, "mean corner error {err:.2} px");
    let warped = Image::load(out.join("warped.png")).unwrap();
    assert_eq!((warped.width(), warped.height()), (560, 448));
}

#[test]
fn register_the_infrared_optical_pair() {
    let data = root().join("data/infrared-optical");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let h = register_ok(&data.join("infrared.jpg"), &data.join("optical.jpg"), &out);
    // The two images are about 180° apart: the linear part is close to −I.
    let r = h.to_rows();
    assert!(
        r[0][0] < -0.9 && r[1][1] < -0.9 && r[0][1].abs() < 0.1 && r[1][0].abs() < 0.1,
        "{r:?}"
    );
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("homography.json")).unwrap()).unwrap();
    assert!(v["inliers"].as_u64().unwrap() >= 50, "{v}");
}

/// `xpoint register` of the shipped thermal image onto `second` of the same folder: the
/// output, the output folder, and the temporary folder that holds it.
fn register_thermal_onto(second: &str) -> (Output, PathBuf, tempfile::TempDir) {
    let data = root().join("data/thermal-optical");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    let o = xpoint(&[
        "register",
        s(&data.join("thermal.png")),
        s(&data.join(second)),
        "--out",
        s(&out),
    ]);
    (o, out, dir)
}

/// The default pipeline registers the thermal image onto its co-registered visible image
/// (aligned within about 1 px), and the estimate is bounded against that truth by the
/// benchmarks' success line, 10 px (it measures about 6.6 px: RIFT2 across this gap is
/// coarse, as the paper's RIFT2 row says).
#[test]
fn register_crosses_the_thermal_visible_gap_within_bounds() {
    let (o, out, _dir) = register_thermal_onto("visible.png");
    assert!(o.status.success(), "{}", text(&o));
    let h = h_from_json(&out.join("homography.json")).expect("a homography");
    let err = h.image_corner_error(&Homography::identity(), 640, 512);
    eprintln!("thermal -> visible: mean corner error {err:.2} px");
    assert!(
        err < 10.0,
        "mean corner error {err:.2} px against the aligned truth"
    );
}

/// On the warped pair the classical pipeline finds no model (the paper's RIFT2 row): the
/// report must still be complete and consistent, and any estimate is checked against the
/// true homography.
#[test]
fn register_reports_consistently_on_the_warped_thermal_visible_pair() {
    let (o, out, _dir) = register_thermal_onto("visible_warped.png");
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("homography.json")).unwrap()).unwrap();
    let (m, i) = (
        v["matches"].as_u64().unwrap(),
        v["inliers"].as_u64().unwrap(),
    );
    assert!(m > 0 && i <= m, "{v}");
    assert_eq!(o.status.success(), !v["H"].is_null(), "{v}");
    if let Some(h) = h_from_json(&out.join("homography.json")) {
        let truth = read_h(&root().join("data/thermal-optical/H_thermal_to_visible_warped.txt"));
        let err = h.image_corner_error(&truth, 640, 512);
        assert!(
            err < 10.0,
            "thermal -> visible_warped: mean corner error {err:.2} px"
        );
    }
}

/// PNG's chunk checksum (CRC-32, polynomial 0xEDB88320).
fn crc32(data: &[u8]) -> u32 {
    let mut c = !0u32;
    for &b in data {
        c ^= u32::from(b);
        for _ in 0..8 {
            c = if c & 1 != 0 {
                0xEDB8_8320 ^ (c >> 1)
            } else {
                c >> 1
            };
        }
    }
    !c
}

#[test]
fn bad_inputs_give_clear_errors_without_panics() {
    let data = root().join("data/thermal-optical");
    let good = data.join("thermal.png");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    // Missing file.
    let o = xpoint(&["register", "no/such/image.png", s(&good), "--out", s(&out)]);
    assert_clear_failure(&o, &["no/such/image.png"]);
    // Corrupt file.
    let corrupt = dir.path().join("corrupt.png");
    std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\n garbage").unwrap();
    let o = xpoint(&["register", s(&corrupt), s(&good), "--out", s(&out)]);
    assert_clear_failure(&o, &["corrupt.png"]);
    // A valid header that claims 60000×60000 pixels, then nothing: a clear error, and no
    // size-dependent state built for the claimed size.
    let huge = dir.path().join("huge.png");
    let chunk = |kind: &[u8], data: &[u8]| {
        let body = [kind, data].concat();
        let len = (data.len() as u32).to_be_bytes();
        [&len[..], &body, &crc32(&body).to_be_bytes()].concat()
    };
    let side = 60000u32.to_be_bytes();
    let bytes = [
        &b"\x89PNG\r\n\x1a\n"[..],
        &chunk(b"IHDR", &[&side[..], &side, &[8, 0, 0, 0, 0]].concat()),
        &chunk(b"IDAT", &[0x78, 0x9c, 0x63, 0x60]),
    ]
    .concat();
    std::fs::write(&huge, &bytes).unwrap();
    assert_eq!(Image::dimensions(&huge).unwrap(), (60000, 60000));
    let o = xpoint(&["register", s(&huge), s(&good), "--out", s(&out)]);
    assert_clear_failure(&o, &["huge.png", "60000x60000", "decoder's limit"]);
    // Blank image: no keypoints, so no homography; the JSON still says why.
    let blank = dir.path().join("blank.png");
    Image::filled(320, 256, 0.5)
        .unwrap()
        .save_png(&blank)
        .unwrap();
    let o = xpoint(&["register", s(&blank), s(&good), "--out", s(&out)]);
    assert!(!o.status.success(), "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("homography.json")).unwrap()).unwrap();
    assert!(v["H"].is_null());
    assert!(v["reason"].as_str().is_some_and(|r| !r.is_empty()), "{v}");
}

#[test]
fn detect_writes_features_json() {
    let data = root().join("data/thermal-optical");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.json");
    let o = xpoint(&["detect", s(&data.join("thermal.png")), "--out", s(&out)]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let kps = v["keypoints"].as_array().unwrap();
    assert!(kps.len() > 100, "{} keypoints", kps.len());
    assert!(kps[0]["x"].is_number() && kps[0]["score"].is_number());
    assert_eq!(v["descriptor_dim"], 216);
    assert_eq!(v["descriptors"].as_array().unwrap().len(), kps.len());
}

#[test]
fn detect_with_a_surf_config() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("surf.json");
    let cfg = root().join("configs/surf-magsac.yaml");
    let img = root().join("data/thermal-optical/thermal.png");
    let o = xpoint(&["detect", s(&img), "--out", s(&out), "--config", s(&cfg)]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    let kps = v["keypoints"].as_array().unwrap();
    assert!(kps.len() > 100, "{} keypoints", kps.len());
    assert!(
        kps[0]["scale"].is_number() && kps[0]["angle"].is_number(),
        "{}",
        kps[0]
    );
    assert_eq!(v["descriptor_dim"], 64);
}
