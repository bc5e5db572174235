//! Shared helpers of the SURF integration tests: fixture loading and set matching against
//! OpenCV 4.10's keypoints (`../shared/fixtures/surf`, see its README for the conventions).
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use xpoint_detectors::surf::{SurfConfig, SurfDetector, SurfKeypoint};

/// The six fixture images.
pub const IMAGES: [&str; 6] = [
    "graffiti_graf1",
    "graffiti_graf3",
    "thermal-optical-mp_pair1",
    "thermal-optical-mp_pair2",
    "vis_FLIR_00006",
    "ir_FLIR_00006",
];

/// The fixture's config names and our equivalent settings.
pub fn fixture_configs() -> Vec<(&'static str, SurfConfig)> {
    vec![
        ("opencv_default", SurfConfig::default()),
        (
            "reference_primary",
            SurfConfig {
                hessian_threshold: 1500.0,
                ..SurfConfig::default()
            },
        ),
        (
            "extended_upright",
            SurfConfig {
                hessian_threshold: 400.0,
                extended: true,
                upright: true,
                ..SurfConfig::default()
            },
        ),
    ]
}

/// A keypoint as OpenCV reported it.
#[derive(Clone, Copy, Debug)]
pub struct RefKeypoint {
    pub x: f64,
    pub y: f64,
    pub size: f64,
    pub angle: f64,
    pub response: f64,
    pub octave: f64,
    pub class_id: f64,
}

/// The gray input of a fixture image: (pixels, width, height).
pub fn load_input(dir: &Path, image: &str) -> (Vec<u8>, usize, usize) {
    let a = read_npy(dir.join(format!("{image}.input_u8.npy")));
    assert_eq!(a.shape.len(), 2);
    let (h, w) = (a.shape[0], a.shape[1]);
    (a.data.iter().map(|&v| v as u8).collect(), w, h)
}

/// OpenCV's keypoints and descriptors (rows) of one image under one config.
pub fn load_reference(dir: &Path, image: &str, config: &str) -> (Vec<RefKeypoint>, Vec<Vec<f32>>) {
    let k = read_npy(dir.join(format!("{image}.{config}.keypoints.npy")));
    let d = read_npy(dir.join(format!("{image}.{config}.descriptors.npy")));
    assert_eq!(k.shape[1], 7);
    let kps = k
        .data
        .chunks_exact(7)
        .map(|r| RefKeypoint {
            x: r[0],
            y: r[1],
            size: r[2],
            angle: r[3],
            response: r[4],
            octave: r[5],
            class_id: r[6],
        })
        .collect();
    let dim = d.shape.get(1).copied().unwrap_or(64);
    let descs = d
        .data
        .chunks_exact(dim)
        .map(|r| r.iter().map(|&v| v as f32).collect())
        .collect();
    (kps, descs)
}

pub use xpoint_core::testutil::read_npy;

/// The fixture folder, or `None` (with a printed reason) when `../shared` is absent.
pub fn fixture_dir(test: &str) -> Option<PathBuf> {
    xpoint_core::testutil::shared_dir(test).map(|d| d.join("fixtures").join("surf"))
}

/// Circular difference of two angles in degrees.
pub fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(360.0);
    d.min(360.0 - d)
}

/// Result of comparing our detections with OpenCV's as sets.
#[derive(Clone, Debug)]
pub struct Parity {
    pub ours: usize,
    pub reference: usize,
    /// One-to-one pairs `(ours, reference)` within the position/size/angle tolerances.
    pub pairs: Vec<(usize, usize)>,
    /// Fraction of pairs whose descriptors have cosine similarity ≥ 0.99.
    pub desc_ok: f64,
}

impl Parity {
    /// Relative keypoint-count difference.
    pub fn count_err(&self) -> f64 {
        (self.ours as f64 - self.reference as f64).abs() / (self.reference.max(1) as f64)
    }

    /// Matched fraction of the larger of the two sets.
    pub fn matched(&self) -> f64 {
        self.pairs.len() as f64 / self.ours.max(self.reference).max(1) as f64
    }
}

fn cosine(a: &[f32], b: &[f32]) -> f64 {
    let dot: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| f64::from(*x) * f64::from(*y))
        .sum();
    let na: f64 = a.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    let nb: f64 = b.iter().map(|x| f64::from(*x).powi(2)).sum::<f64>().sqrt();
    dot / (na * nb).max(1e-12)
}

/// Greedy one-to-one matching: |dx|, |dy| ≤ 0.5 px, size within 2 %, angle within 2°
/// (skipped when ours is upright), closest pairs first.
pub fn compare(
    ours: &[SurfKeypoint],
    our_desc: &[Vec<f32>],
    reference: &[RefKeypoint],
    ref_desc: &[Vec<f32>],
) -> Parity {
    let mut order: Vec<usize> = (0..reference.len()).collect();
    order.sort_by(|&a, &b| reference[a].x.total_cmp(&reference[b].x));
    let xs: Vec<f64> = order.iter().map(|&i| reference[i].x).collect();
    let mut cands = Vec::new();
    for (i, k) in ours.iter().enumerate() {
        let (x, y) = (f64::from(k.x), f64::from(k.y));
        let lo = xs.partition_point(|&v| v < x - 0.5);
        for &j in &order[lo..] {
            let r = &reference[j];
            if r.x > x + 0.5 {
                break;
            }
            if (r.y - y).abs() > 0.5 || (f64::from(k.size) - r.size).abs() > 0.02 * r.size {
                continue;
            }
            if let Some(a) = k.angle {
                if angle_diff(f64::from(a), r.angle) > 2.0 {
                    continue;
                }
            }
            let cost = (r.x - x).hypot(r.y - y) + (f64::from(k.size) - r.size).abs() / r.size;
            cands.push((cost, i, j));
        }
    }
    cands.sort_by(|a, b| a.0.total_cmp(&b.0));
    let mut used_a = vec![false; ours.len()];
    let mut used_b = vec![false; reference.len()];
    let mut pairs = Vec::new();
    for (_, i, j) in cands {
        if !used_a[i] && !used_b[j] {
            used_a[i] = true;
            used_b[j] = true;
            pairs.push((i, j));
        }
    }
    let good = pairs
        .iter()
        .filter(|&&(i, j)| cosine(&our_desc[i], &ref_desc[j]) >= 0.99)
        .count();
    Parity {
        ours: ours.len(),
        reference: reference.len(),
        desc_ok: good as f64 / pairs.len().max(1) as f64,
        pairs,
    }
}

/// Runs our SURF on a fixture input and compares with OpenCV's output for `config`.
pub fn run_parity(dir: &Path, image: &str, name: &str, cfg: &SurfConfig) -> Parity {
    let (gray, w, h) = load_input(dir, image);
    let det = SurfDetector::new(cfg.clone()).unwrap();
    let (kps, desc) = det.detect_u8(&gray, w, h).unwrap();
    let rows: Vec<Vec<f32>> = (0..desc.len()).map(|i| desc.row(i).to_vec()).collect();
    let (rk, rd) = load_reference(dir, image, name);
    compare(&kps, &rows, &rk, &rd)
}
