//! Shared helpers of the integration tests: fixture loading and synthetic correspondences.
// Test helpers: each test binary uses a subset, and a bad fixture should fail the test.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Homography, Point};
use xpoint_geometry::perspective_transform;

/// The magsac fixtures copied into the workspace (`tests/fixtures/magsac`).
pub fn magsac_dir() -> PathBuf {
    xpoint_core::testutil::project_fixtures().join("magsac")
}

/// Reads a `.npy` fixture of any numeric dtype as f64.
pub fn read(path: &Path) -> Vec<f64> {
    xpoint_core::testutil::read_npy(path).data
}

pub fn points(path: &Path) -> Vec<Point> {
    read(path)
        .chunks(2)
        .map(|c| Point::new(c[0], c[1]))
        .collect()
}

pub fn homography(path: &Path) -> Homography {
    let d = read(path);
    Homography::from_rows([[d[0], d[1], d[2]], [d[3], d[4], d[5]], [d[6], d[7], d[8]]]).unwrap()
}

pub fn mask(path: &Path) -> Vec<bool> {
    read(path).into_iter().map(|v| v != 0.0).collect()
}

/// One magsac fixture set.
pub struct FixtureSet {
    pub name: String,
    pub src: Vec<Point>,
    pub dst: Vec<Point>,
    pub h_true: Homography,
    pub h_magsac: Homography,
    pub mask_true: Vec<bool>,
}

pub fn fixture_set(name: &str) -> FixtureSet {
    let d = magsac_dir().join(name);
    FixtureSet {
        name: name.to_string(),
        src: points(&d.join("src.npy")),
        dst: points(&d.join("dst.npy")),
        h_true: homography(&d.join("H_true.npy")),
        h_magsac: homography(&d.join("H_magsac.npy")),
        mask_true: mask(&d.join("inlier_mask_true.npy")),
    }
}

/// Precision of `mask` against the generated inliers.
pub fn precision(mask: &[bool], truth: &[bool]) -> f64 {
    let tp = mask.iter().zip(truth).filter(|(m, t)| **m && **t).count();
    let p = mask.iter().filter(|m| **m).count();
    if p == 0 {
        0.0
    } else {
        tp as f64 / p as f64
    }
}

/// A random homography: the 640×512 frame's corners, each moved by up to `jitter` px.
pub fn random_homography(rng: &mut ChaCha8Rng, jitter: f64) -> Homography {
    let c = xpoint_geometry::image_corners(640, 512);
    let d = c.map(|p| {
        Point::new(
            p.x + rng.random_range(-jitter..jitter),
            p.y + rng.random_range(-jitter..jitter),
        )
    });
    perspective_transform(&c, &d).unwrap()
}

/// `n` correspondences in the 640×512 frame: inliers `H(src) + N(0, σ²)`, outliers uniform.
pub fn synthetic(
    seed: u64,
    n: usize,
    outlier_ratio: f64,
    sigma: f64,
) -> (Homography, Vec<Point>, Vec<Point>, Vec<bool>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let h = random_homography(&mut rng, 80.0);
    let n_out = (n as f64 * outlier_ratio).round() as usize;
    let mut src = Vec::with_capacity(n);
    let mut dst = Vec::with_capacity(n);
    let mut inl = Vec::with_capacity(n);
    for i in 0..n {
        let s = Point::new(rng.random_range(0.0..640.0), rng.random_range(0.0..512.0));
        if i < n_out {
            dst.push(Point::new(
                rng.random_range(0.0..640.0),
                rng.random_range(0.0..512.0),
            ));
            inl.push(false);
        } else {
            let p = h.apply(s);
            dst.push(Point::new(
                p.x + gauss(&mut rng) * sigma,
                p.y + gauss(&mut rng) * sigma,
            ));
            inl.push(true);
        }
        src.push(s);
    }
    (h, src, dst, inl)
}

/// A standard normal draw.
pub fn gauss(rng: &mut ChaCha8Rng) -> f64 {
    let u: f64 = rng.random::<f64>().max(1e-300);
    let v: f64 = rng.random::<f64>();
    xpoint_kernels::box_muller(u, v)[0]
}
