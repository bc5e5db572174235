//! RIFT2 behaviour tests: FAST on hand-made patterns, blank input, config validation, the
//! catalog example and rotation invariance of the default (MATLAB-faithful) mode.

// Helpers outside #[test] functions are test code too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::registry::{catalog, check_example, BuildContext, DetectorConfig};
use xpoint_core::testutil::shared_dir;
use xpoint_core::{Detector, Image};
use xpoint_detectors::rift2::fast::{fast_9_16, CIRCLE};
use xpoint_detectors::rift2::{Rift2Config, Rift2Detector};

fn blank(w: usize, h: usize, v: u8) -> Vec<u8> {
    vec![v; w * h]
}

#[test]
fn rift2_fast_single_bright_pixel() {
    let (w, h) = (20, 20);
    let mut m = blank(w, h, 0);
    m[10 * w + 10] = 100;
    let c = fast_9_16(&m, w, h, 1, true);
    assert_eq!(c.len(), 1);
    assert_eq!((c[0].x, c[0].y, c[0].score), (10, 10, 99));
    // A corner at threshold t needs every arc pixel darker by more than t.
    assert_eq!(fast_9_16(&m, w, h, 99, true).len(), 1);
    assert!(fast_9_16(&m, w, h, 100, true).is_empty());
}

#[test]
fn rift2_fast_needs_nine_contiguous_pixels() {
    let (w, h) = (21, 21);
    for (len, expect) in [(8, false), (9, true), (12, true)] {
        for start in [0, 5, 13] {
            let mut m = blank(w, h, 50);
            for k in 0..len {
                let (dx, dy) = CIRCLE[(start + k) % 16];
                m[((10 + dy) as usize) * w + (10 + dx) as usize] = 100;
            }
            let c = fast_9_16(&m, w, h, 1, false);
            let found = c.iter().find(|c| (c.x, c.y) == (10, 10));
            assert_eq!(found.is_some(), expect, "arc of {len} from {start}");
            if let Some(f) = found {
                assert_eq!(f.score, 49);
            }
        }
    }
}

#[test]
fn rift2_fast_single_dark_pixel() {
    let (w, h) = (15, 15);
    let mut m = blank(w, h, 200);
    m[7 * w + 7] = 20;
    let c = fast_9_16(&m, w, h, 1, true);
    assert_eq!(c.len(), 1);
    assert_eq!((c[0].x, c[0].y, c[0].score), (7, 7, 179));
}

#[test]
fn rift2_fast_darker_arc_and_nms() {
    let (w, h) = (30, 30);
    let mut m = blank(w, h, 200);
    // The corner pixel of a dark square sees a bright arc of 11 circle pixels (its diagonal
    // neighbour inside the square scores the same, so NMS keeps neither).
    for y in 10..30 {
        for x in 10..30 {
            m[y * w + x] = 20;
        }
    }
    let c = fast_9_16(&m, w, h, 1, false);
    assert!(c.iter().any(|c| (c.x, c.y) == (10, 10)), "{c:?}");
    let c = fast_9_16(&m, w, h, 1, true);
    // Row-major order and NMS: no two kept corners are 8-neighbours.
    for a in &c {
        for b in &c {
            if a != b {
                assert!(a.x.abs_diff(b.x) > 1 || a.y.abs_diff(b.y) > 1);
            }
        }
    }
    assert!(c.windows(2).all(|p| (p[0].y, p[0].x) < (p[1].y, p[1].x)));
    // Candidates stop 3 pixels from the border.
    assert!(c
        .iter()
        .all(|c| c.x >= 3 && c.y >= 3 && c.x < w - 3 && c.y < h - 3));
}

#[test]
fn rift2_blank_and_tiny_images_give_nothing() {
    for cfg in [
        Rift2Config::default(),
        Rift2Config {
            python_compat: true,
            ..Rift2Config::default()
        },
    ] {
        let det = Rift2Detector::new(cfg).unwrap();
        for (w, h) in [(0, 0), (1, 1), (3, 2), (128, 96)] {
            det.prepare(w, h).unwrap();
        }
        for img in [
            Image::filled(128, 96, 0.5).unwrap(),
            Image::filled(1, 1, 0.0).unwrap(),
            Image::from_gray(3, 2, vec![0.0, 1.0, 0.5, 0.2, 0.9, 0.1]).unwrap(),
        ] {
            let f = det.detect(&img).unwrap();
            assert!(f.is_empty());
            let d = f.descriptors.unwrap();
            assert!(d.is_empty());
            assert_eq!(d.dim(), 216);
        }
    }
}

#[test]
fn rift2_non_finite_input_is_an_error() {
    let img = Image::from_gray(2, 1, vec![f32::NAN, 0.0]).unwrap();
    let det = Rift2Detector::new(Rift2Config::default()).unwrap();
    assert!(det.detect(&img).is_err());
}

#[test]
fn rift2_config_validation_names_the_key() {
    let ctx = BuildContext::default();
    let bad = [
        (
            Rift2Config {
                nscale: 1,
                ..Default::default()
            },
            "nscale",
        ),
        (
            Rift2Config {
                mult: 0.5,
                ..Default::default()
            },
            "mult",
        ),
        (
            Rift2Config {
                sigma_onf: f64::NAN,
                ..Default::default()
            },
            "sigma_onf",
        ),
        (
            Rift2Config {
                patch_size: 95,
                ..Default::default()
            },
            "patch_size",
        ),
        (
            Rift2Config {
                nbin: 5,
                ..Default::default()
            },
            "nbin",
        ),
        (
            Rift2Config {
                ori_peak_ratio: 1.5,
                ..Default::default()
            },
            "ori_peak_ratio",
        ),
    ];
    for (cfg, key) in bad {
        let e = cfg.validate(&ctx).unwrap_err().to_string();
        assert!(e.contains(key), "{e}");
        assert!(cfg.build(&ctx).is_err());
    }
    assert!(Rift2Config::default().validate(&ctx).is_ok());
}

#[test]
fn rift2_yaml_defaults_alias_and_unknown_keys() {
    let cfg: Box<dyn DetectorConfig> =
        serde_yaml_ng::from_str("type: rift2\nno: 4\npython_compat: true\n").unwrap();
    let text = serde_yaml_ng::to_string(&cfg).unwrap();
    assert!(
        text.contains("grid: 4") && text.contains("npt: 1000"),
        "{text}"
    );
    let err = serde_yaml_ng::from_str::<Box<dyn DetectorConfig>>("type: rift2\nnpts: 3\n");
    assert!(err.is_err());
}

#[test]
fn rift2_catalog_example_round_trips() {
    let info = catalog()
        .into_iter()
        .find(|c| c.name == "rift2")
        .expect("rift2 is registered");
    check_example(info).unwrap();
}

/// Rotates a gray image by 90° counter-clockwise: `(x, y) → (y, W − 1 − x)`.
fn rotate90(img: &Image) -> Image {
    let (w, h) = (img.width(), img.height());
    let mut out = vec![0.0; w * h];
    for y in 0..h {
        for x in 0..w {
            let (nx, ny) = (y, w - 1 - x);
            out[ny * h + nx] = img.get(x, y, 0);
        }
    }
    Image::from_gray(h, w, out).unwrap()
}

#[test]
fn rift2_rotation_by_90_degrees_keeps_descriptors() {
    let Some(shared) = shared_dir("rift2_rotation") else {
        return;
    };
    let img = Image::load_gray(shared.join("data/samples/sar-optical/pair1.png")).unwrap();
    let rot = rotate90(&img);
    let det = Rift2Detector::new(Rift2Config::default()).unwrap();
    let a = det.detect(&img).unwrap();
    let b = det.detect(&rot).unwrap();
    assert!(a.len() > 100, "{} keypoints", a.len());
    let (da, db) = (
        a.descriptors.clone().unwrap(),
        b.descriptors.clone().unwrap(),
    );
    let w = img.width();
    let (mut found, mut good) = (0, 0);
    for (i, k) in a.keypoints.iter().enumerate() {
        let (nx, ny) = (k.y, (w - 1) as f32 - k.x);
        let best = b
            .keypoints
            .iter()
            .enumerate()
            .filter(|(_, q)| q.x == nx && q.y == ny)
            .map(|(j, _)| {
                da.row(i)
                    .iter()
                    .zip(db.row(j))
                    .map(|(p, q)| p * q)
                    .sum::<f32>()
            })
            .fold(None, |m: Option<f32>, c| Some(m.map_or(c, |m| m.max(c))));
        if let Some(c) = best {
            found += 1;
            good += usize::from(c >= 0.95);
        }
    }
    let n = a.len() as f64;
    println!("rotation: {found}/{n} located, {good} with cosine ≥ 0.95");
    assert!(
        found as f64 >= 0.9 * n,
        "{found} of {n} keypoints found after rotation"
    );
    assert!(
        good as f64 >= 0.9 * found as f64,
        "{good} of {found} descriptors match"
    );
}

/// The pair path (one phase congruency after the other, buffers reused) gives exactly the
/// features of two separate detections, also for images of different sizes, a blank image and
/// the compat mode.
#[test]
fn rift2_detect_pair_equals_two_detections() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let thermal = Image::load(root.join("data/thermal-optical/thermal.png")).unwrap();
    let visible = Image::load(root.join("data/thermal-optical/visible.png")).unwrap();
    let crop = Image::from_gray(
        200,
        150,
        (0..150)
            .flat_map(|y| (0..200).map(move |x| (x, y)))
            .map(|(x, y)| thermal.get(x + 100, y + 50, 0))
            .collect(),
    )
    .unwrap();
    let blank = Image::filled(64, 48, 0.5).unwrap();
    for compat in [false, true] {
        let det = Rift2Detector::new(Rift2Config {
            python_compat: compat,
            ..Rift2Config::default()
        })
        .unwrap();
        for (a, b) in [(&thermal, &visible), (&crop, &visible), (&visible, &blank)] {
            let (pa, pb) = det.detect_pair(a, b).unwrap();
            assert_eq!(pa, det.detect(a).unwrap(), "compat {compat}");
            assert_eq!(pb, det.detect(b).unwrap(), "compat {compat}");
        }
    }
    let nan = Image::from_gray(2, 1, vec![f32::NAN, 0.0]).unwrap();
    let det = Rift2Detector::new(Rift2Config::default()).unwrap();
    assert!(det.detect_pair(&thermal, &nan).is_err());
    assert!(det.detect_pair(&nan, &thermal).is_err());
}

/// `truncate_input` quantises as the reference's wrapper (`trunc(v · 255)` in f32); both modes
/// give 8-bit levels back exactly, and differ on fractional levels (16-bit or resampled input).
#[test]
fn rift2_truncated_input_follows_the_reference() {
    use xpoint_detectors::rift2::gray_levels;
    let levels: Vec<f32> = (0..=255u32).map(|k| k as f32 / 255.0).collect();
    let img = Image::from_gray(256, 1, levels.clone()).unwrap();
    let rounded = gray_levels(&img, false);
    let truncated = gray_levels(&img, true);
    assert!(rounded.iter().enumerate().all(|(k, &v)| v == k as f64));
    let expect: Vec<f64> = img.to_u8_truncated().into_iter().map(f64::from).collect();
    assert_eq!(truncated, expect);
    assert_eq!(truncated, rounded);
    let frac = Image::from_gray(3, 1, vec![0.7 / 255.0, 100.6 / 255.0, 1.0]).unwrap();
    assert_eq!(gray_levels(&frac, true), vec![0.0, 100.0, 255.0]);
    assert_eq!(gray_levels(&frac, false), vec![1.0, 101.0, 255.0]);
    // The switch reaches detection: a mid-gray ramp with fractional levels detects otherwise.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let thermal = Image::load(root.join("data/thermal-optical/thermal.png")).unwrap();
    let half = Image::from_gray(
        thermal.width(),
        thermal.height(),
        thermal
            .to_gray()
            .data()
            .iter()
            .map(|v| v * 0.5 + 0.25)
            .collect(),
    )
    .unwrap();
    let det = |t| {
        Rift2Detector::new(Rift2Config {
            truncate_input: t,
            ..Rift2Config::default()
        })
        .unwrap()
        .detect(&half)
        .unwrap()
    };
    assert_ne!(det(true), det(false));
}

/// ANMS takes a factor in (0, 1] and excludes the grid spread; errors name the key.
#[test]
fn rift2_anms_is_validated() {
    for bad in [0.0, 1.5, f64::NAN] {
        let e = Rift2Detector::new(Rift2Config {
            anms: Some(bad),
            ..Rift2Config::default()
        })
        .unwrap_err();
        assert!(e.to_string().contains("anms"), "{e}");
    }
    let e = Rift2Detector::new(Rift2Config {
        anms: Some(0.9),
        spread_cells: Some(2),
        ..Rift2Config::default()
    })
    .unwrap_err();
    assert!(e.to_string().contains("spread_cells"), "{e}");
    // With a budget below the corner count, ANMS keeps `npt` corners, not the strongest.
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let img = Image::load(root.join("data/thermal-optical/thermal.png")).unwrap();
    let det = |anms| {
        Rift2Detector::new(Rift2Config {
            anms,
            npt: 200,
            ..Rift2Config::default()
        })
        .unwrap()
        .keypoints(&img)
        .unwrap()
    };
    let (plain, spread) = (det(None), det(Some(0.9)));
    assert!(spread.len() > 100 && plain.len() > 100);
    assert_ne!(plain, spread);
}
