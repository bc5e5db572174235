//! Parity of RIFT2 in `python_compat` mode with the reference Python port's outputs
//! (`<shared>/fixtures/rift2`, tolerances from its README).

// Helpers outside #[test] functions are test code too.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::Path;

use xpoint_core::testutil::shared_dir;
use xpoint_core::Image;
use xpoint_detectors::rift2::{compute_maps, Rift2Config, Rift2Detector};

use xpoint_core::testutil::read_npy;

struct Stats {
    u8_equal: f64,
    u8_max_diff: i32,
    n_ref: usize,
    n_ours: usize,
    within_1px: f64,
    angle_ok: f64,
    cos_ok: f64,
    exact_rows: f64,
    pcmax_max_abs: Option<f64>,
}

fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

fn normalise(v: &[f64]) -> Vec<f64> {
    let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
    v.iter()
        .map(|x| if n > 0.0 { x / n } else { 0.0 })
        .collect()
}

fn compare(shared: &Path, folder: &str, image: &Path, pair: &str) -> Stats {
    let fix = shared.join("fixtures/rift2").join(folder);
    let img = Image::load(image).unwrap();
    let cfg = Rift2Config {
        python_compat: true,
        ..Rift2Config::default()
    };
    let maps = compute_maps(&img, &cfg).expect("non-constant image");
    let ref_u8 = read_npy(fix.join(format!("{pair}_pcmax_u8.npy")));
    assert_eq!(ref_u8.shape, vec![maps.height, maps.width]);
    let mut equal = 0usize;
    let mut max_diff = 0i32;
    for (&a, &b) in maps.pc_u8.iter().zip(&ref_u8.data) {
        let d = (i32::from(a) - b as i32).abs();
        equal += usize::from(d == 0);
        max_diff = max_diff.max(d);
    }
    let f32_path = fix.join(format!("{pair}_pcmax_f32.npy"));
    let pcmax_max_abs = f32_path.exists().then(|| {
        let r = read_npy(&f32_path);
        maps.pc_max
            .iter()
            .zip(&r.data)
            .map(|(a, b)| (a - b).abs())
            .fold(0.0, f64::max)
    });

    let det = Rift2Detector::new(cfg.clone()).unwrap();
    let feats = det.describe_maps(&maps).unwrap();
    let desc = feats.descriptors.as_ref().unwrap();
    let xy = read_npy(fix.join(format!("{pair}_kp_xy.npy")));
    let ang = read_npy(fix.join(format!("{pair}_kp_angle_deg.npy")));
    let counts = read_npy(fix.join(format!("{pair}_desc_counts.npy")));
    let n_ref = xy.shape[0];
    let dim = counts.shape[1];
    let mut at: HashMap<(i64, i64), Vec<usize>> = HashMap::new();
    for (i, k) in feats.keypoints.iter().enumerate() {
        at.entry((k.x as i64, k.y as i64)).or_default().push(i);
    }
    let (mut within, mut angle_ok, mut cos_ok, mut exact) = (0, 0, 0, 0);
    for i in 0..n_ref {
        let (x, y) = (xy.data[2 * i] as i64, xy.data[2 * i + 1] as i64);
        let mut cands = Vec::new();
        for (dx, dy) in [(0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)] {
            if let Some(v) = at.get(&(x + dx, y + dy)) {
                cands.extend(v.iter().copied());
            }
        }
        if cands.is_empty() {
            continue;
        }
        within += 1;
        let a_ref = ang.data[i];
        let best = cands
            .iter()
            .copied()
            .min_by(|&p, &q| {
                let dp = angle_diff(f64::from(feats.keypoints[p].angle.unwrap()), a_ref);
                let dq = angle_diff(f64::from(feats.keypoints[q].angle.unwrap()), a_ref);
                dp.total_cmp(&dq)
            })
            .unwrap();
        if angle_diff(f64::from(feats.keypoints[best].angle.unwrap()), a_ref) <= 1.0 {
            angle_ok += 1;
        }
        let r = normalise(&counts.data[i * dim..(i + 1) * dim]);
        let ours: Vec<f64> = desc.row(best).iter().map(|&v| f64::from(v)).collect();
        let cos: f64 = r.iter().zip(&ours).map(|(a, b)| a * b).sum();
        if cos >= 0.99 {
            cos_ok += 1;
        }
        if cos >= 1.0 - 1e-6 {
            exact += 1;
        }
    }
    let n = (maps.width * maps.height) as f64;
    Stats {
        u8_equal: equal as f64 / n,
        u8_max_diff: max_diff,
        n_ref,
        n_ours: feats.len(),
        within_1px: within as f64 / n_ref as f64,
        angle_ok: angle_ok as f64 / within.max(1) as f64,
        cos_ok: cos_ok as f64 / within.max(1) as f64,
        exact_rows: exact as f64 / within.max(1) as f64,
        pcmax_max_abs,
    }
}

/// The parity tolerances of the fixture README.
fn assert_tolerances(name: &str, s: &Stats) {
    assert!(s.u8_equal >= 0.995, "{name}: u8 map equal {}", s.u8_equal);
    assert!(s.u8_max_diff <= 1, "{name}: u8 off by {}", s.u8_max_diff);
    let dn = (s.n_ours as f64 - s.n_ref as f64).abs() / s.n_ref as f64;
    assert!(dn <= 0.01, "{name}: {} keypoints vs {}", s.n_ours, s.n_ref);
    assert!(s.within_1px >= 0.99, "{name}: within 1 px {}", s.within_1px);
    assert!(s.angle_ok >= 0.99, "{name}: angles {}", s.angle_ok);
    assert!(s.cos_ok >= 0.99, "{name}: descriptors {}", s.cos_ok);
    if let Some(d) = s.pcmax_max_abs {
        assert!(d <= 1e-3, "{name}: pcmax max abs diff {d}");
    }
}

fn print_stats(name: &str, s: &Stats) {
    println!(
        "{name}: u8 equal {:.5} (max diff {}), kp {} vs ref {}, within 1 px {:.4}, \
         angle ≤ 1° {:.4}, cos ≥ 0.99 {:.4}, exact rows {:.4}, pcmax max abs {:?}",
        s.u8_equal,
        s.u8_max_diff,
        s.n_ours,
        s.n_ref,
        s.within_1px,
        s.angle_ok,
        s.cos_ok,
        s.exact_rows,
        s.pcmax_max_abs
    );
}

fn check_pair(folder: &str, images: [&str; 2]) {
    let Some(shared) = shared_dir("rift2_parity") else {
        return;
    };
    for (pair, image) in ["pair1", "pair2"].into_iter().zip(images) {
        let s = compare(
            &shared,
            folder,
            &shared.join("data/samples").join(image),
            pair,
        );
        let name = format!("{folder}/{pair}");
        print_stats(&name, &s);
        assert_tolerances(&name, &s);
    }
}

#[test]
fn rift2_parity_sar_optical_png() {
    check_pair(
        "sar-optical-png",
        ["sar-optical/pair1.png", "sar-optical/pair2.png"],
    );
}

#[test]
fn rift2_parity_thermal_optical_mp() {
    check_pair(
        "thermal-optical-mp",
        [
            "thermal-optical-mp/pair1.png",
            "thermal-optical-mp/pair2.png",
        ],
    );
}

/// The infrared-optical samples are JPEGs: the `image` crate's decoder differs from
/// libjpeg-turbo's (OpenCV's) integer IDCT by ±1 gray level on part of the pixels, far beyond
/// the ±1e-3 perturbation the tolerances were set for. Exact parity is checked on the
/// libjpeg-turbo decodes kept in `tests/fixtures/rift2/` (see SOURCE.md there); the image
/// crate's decode only has to stay close.
#[test]
fn rift2_parity_infrared_optical() {
    let Some(shared) = shared_dir("rift2_parity") else {
        return;
    };
    let folder = "infrared-optical";
    let local = xpoint_core::testutil::project_fixtures()
        .join("rift2")
        .join(folder);
    for pair in ["pair1", "pair2"] {
        let decoded = local.join(format!("{pair}_djpeg.png"));
        if decoded.exists() {
            let s = compare(&shared, folder, &decoded, pair);
            let name = format!("{folder}/{pair} (libjpeg-turbo decode)");
            print_stats(&name, &s);
            assert_tolerances(&name, &s);
        }
        let jpeg = shared
            .join("data/samples")
            .join(folder)
            .join(format!("{pair}.jpg"));
        let s = compare(&shared, folder, &jpeg, pair);
        let name = format!("{folder}/{pair} (image-crate decode)");
        print_stats(&name, &s);
        assert!(s.u8_equal >= 0.9, "{name}: u8 map equal {}", s.u8_equal);
        assert!(s.within_1px >= 0.95, "{name}: within 1 px {}", s.within_1px);
        assert!(s.cos_ok >= 0.9, "{name}: descriptors {}", s.cos_ok);
    }
}
