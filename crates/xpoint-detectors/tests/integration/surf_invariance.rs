//! Invariance of SURF keypoints and descriptors to rotation (30°, 90°) and scale (0.7, 1.4):
//! the thermal sample (640 × 512) is warped, both images are detected, and the keypoints of
//! the original that stay well inside the warped frame are paired with warped detections at
//! the mapped position (2.5 px, times the scale when enlarging) and scale (−20 %…+25 %).
//! Checked: the repeated fraction, the fraction of pairs whose descriptors are mutual nearest
//! neighbours of each other, and the fraction whose angle turned with the image. Measured at
//! the time of writing (threshold 400): 90° 1.00/1.00/1.00 (an exact pixel permutation),
//! 30° 0.62/0.64/0.70, ×0.7 0.71/0.71/0.90, ×1.4 0.81/0.75/0.86; the bounds sit below.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::surf_common;

use xpoint_core::{Homography, Image, Point};
use xpoint_detectors::surf::{image_to_u8, SurfConfig, SurfDetector, SurfKeypoint};
use xpoint_geometry::warp::{warp_perspective, Border, Interpolation};

use surf_common::{angle_diff, fixture_dir, load_input};

struct Detected {
    kps: Vec<SurfKeypoint>,
    desc: Vec<Vec<f32>>,
}

fn detect(det: &SurfDetector, gray: &[u8], w: usize, h: usize) -> Detected {
    let (kps, d) = det.detect_u8(gray, w, h).unwrap();
    let desc = (0..d.len()).map(|i| d.row(i).to_vec()).collect();
    Detected { kps, desc }
}

fn l2(a: &[f32], b: &[f32]) -> f32 {
    a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum()
}

/// Smallest and largest keypoint size the default pyramid can report (interpolation reaches
/// about ±6 px around the searched filter sides 15 … 216); outside it nothing can repeat.
const DETECTABLE: std::ops::RangeInclusive<f64> = 13.0..=200.0;

/// Tolerance on the angle change of a repeated keypoint (SURF's orientation on resampled
/// images scatters by several degrees).
const TURN_TOL: f64 = 10.0;

/// (repeated fraction, descriptor mutual-NN fraction among pairs, fraction of pairs whose
/// angle turned by `turn` ± `TURN_TOL`).
fn evaluate(
    a: &Detected,
    b: &Detected,
    h: &Homography,
    scale: f64,
    turn: f64,
    (w, hgt): (usize, usize),
) -> (f64, f64, f64) {
    let margin = 24.0;
    let tol = 2.5 * scale.max(1.0);
    let mut visible = 0;
    let mut pairs = Vec::new();
    for (i, k) in a.kps.iter().enumerate() {
        let q = h.apply(Point::new(f64::from(k.x), f64::from(k.y)));
        let s = f64::from(k.size) * scale;
        let m = margin + s;
        if !DETECTABLE.contains(&s) || !DETECTABLE.contains(&f64::from(k.size)) {
            continue;
        }
        if q.x < m || q.y < m || q.x > w as f64 - m || q.y > hgt as f64 - m {
            continue;
        }
        visible += 1;
        let best = b
            .kps
            .iter()
            .enumerate()
            .filter(|(_, r)| {
                let ratio = f64::from(r.size) / s;
                (0.8..=1.25).contains(&ratio)
            })
            .map(|(j, r)| (Point::new(f64::from(r.x), f64::from(r.y)).distance(&q), j))
            .filter(|(d, _)| *d <= tol)
            .min_by(|x, y| x.0.total_cmp(&y.0));
        if let Some((_, j)) = best {
            pairs.push((i, j));
        }
    }
    let nn = |d: &[f32], set: &[Vec<f32>]| {
        set.iter()
            .enumerate()
            .min_by(|x, y| l2(d, x.1).total_cmp(&l2(d, y.1)))
            .map(|(j, _)| j)
    };
    let mutual = pairs
        .iter()
        .filter(|&&(i, j)| nn(&a.desc[i], &b.desc) == Some(j) && nn(&b.desc[j], &a.desc) == Some(i))
        .count();
    let turned = pairs
        .iter()
        .filter_map(|&(i, j)| Some(f64::from(b.kps[j].angle? - a.kps[i].angle?)))
        .filter(|&d| angle_diff(d, turn) <= TURN_TOL)
        .count();
    let n = pairs.len().max(1) as f64;
    (
        pairs.len() as f64 / visible.max(1) as f64,
        mutual as f64 / n,
        turned as f64 / n,
    )
}

fn warped(gray: &[u8], w: usize, h: usize, hom: &Homography, ow: usize, oh: usize) -> Vec<u8> {
    let img = Image::from_gray(w, h, gray.iter().map(|&v| f32::from(v) / 255.0).collect()).unwrap();
    let out = warp_perspective(
        &img,
        hom,
        ow,
        oh,
        Interpolation::Bilinear,
        Border::Constant(0.0),
    )
    .unwrap();
    image_to_u8(&out)
}

fn setup() -> Option<(SurfDetector, Vec<u8>, usize, usize, Detected)> {
    let dir = fixture_dir("surf_invariance")?;
    let (gray, w, h) = load_input(&dir, "thermal-optical-mp_pair1");
    let det = SurfDetector::new(SurfConfig {
        hessian_threshold: 400.0,
        ..SurfConfig::default()
    })
    .unwrap();
    let base = detect(&det, &gray, w, h);
    Some((det, gray, w, h, base))
}

fn rotation(deg: f64, w: usize, h: usize) -> Homography {
    let (c, s) = (deg.to_radians().cos(), deg.to_radians().sin());
    let (cx, cy) = ((w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    Homography::from_rows([
        [c, -s, cx - c * cx + s * cy],
        [s, c, cy - s * cx - c * cy],
        [0.0, 0.0, 1.0],
    ])
    .unwrap()
}

#[test]
fn surf_rotation_by_90_degrees() {
    let Some((det, gray, w, h, base)) = setup() else {
        return;
    };
    // (x, y) → (h − 1 − y, x): an exact pixel permutation into an h × w image.
    let mut rot = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            rot[x * h + (h - 1 - y)] = gray[y * w + x];
        }
    }
    let hom = Homography::from_rows([
        [0.0, -1.0, (h - 1) as f64],
        [1.0, 0.0, 0.0],
        [0.0, 0.0, 1.0],
    ])
    .unwrap();
    let other = detect(&det, &rot, h, w);
    let (rep, mnn, turned) = evaluate(&base, &other, &hom, 1.0, 90.0, (h, w));
    eprintln!("rot90: repeated {rep:.3}, descriptor mutual NN {mnn:.3}, angle +90° {turned:.3}");
    assert!(rep >= 0.95, "rot90 repeatability {rep}");
    assert!(mnn >= 0.95, "rot90 descriptor matching {mnn}");
    assert!(turned >= 0.95, "rot90 angles turned by 90°: {turned}");
}

#[test]
fn surf_rotation_by_30_degrees() {
    let Some((det, gray, w, h, base)) = setup() else {
        return;
    };
    let hom = rotation(30.0, w, h);
    let other = detect(&det, &warped(&gray, w, h, &hom, w, h), w, h);
    let (rep, mnn, turned) = evaluate(&base, &other, &hom, 1.0, 30.0, (w, h));
    eprintln!("rot30: repeated {rep:.3}, descriptor mutual NN {mnn:.3}, angle +30° {turned:.3}");
    assert!(rep >= 0.55, "rot30 repeatability {rep}");
    assert!(mnn >= 0.55, "rot30 descriptor matching {mnn}");
    assert!(turned >= 0.6, "rot30 angles turned by 30°: {turned}");
}

fn check_scale(scale: f64, min_rep: f64, min_mnn: f64, min_turned: f64) {
    let Some((det, gray, w, h, base)) = setup() else {
        return;
    };
    let hom =
        Homography::from_rows([[scale, 0.0, 0.0], [0.0, scale, 0.0], [0.0, 0.0, 1.0]]).unwrap();
    let (ow, oh) = ((w as f64 * scale) as usize, (h as f64 * scale) as usize);
    let other = detect(&det, &warped(&gray, w, h, &hom, ow, oh), ow, oh);
    let (rep, mnn, turned) = evaluate(&base, &other, &hom, scale, 0.0, (ow, oh));
    eprintln!(
        "scale {scale}: repeated {rep:.3}, descriptor mutual NN {mnn:.3}, angle kept {turned:.3}"
    );
    assert!(rep >= min_rep, "scale {scale} repeatability {rep}");
    assert!(mnn >= min_mnn, "scale {scale} descriptor matching {mnn}");
    assert!(turned >= min_turned, "scale {scale} angles kept: {turned}");
}

#[test]
fn surf_scale_by_0_7() {
    check_scale(0.7, 0.6, 0.6, 0.8);
}

#[test]
fn surf_scale_by_1_4() {
    check_scale(1.4, 0.7, 0.65, 0.75);
}
