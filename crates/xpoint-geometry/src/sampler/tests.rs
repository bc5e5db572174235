//! Tests of `sampler`.

use super::*;
use proptest::prelude::*;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const EPS: f64 = 1e-9;

fn check_steps(p: &HomographyParams, trace: &[Step]) {
    for s in trace {
        match *s {
            Step::Perspective { dy, left, right } => {
                assert!(dy.abs() <= p.perspective_amplitude_y + EPS);
                assert!(left.abs() <= p.perspective_amplitude_x + EPS);
                assert!(right.abs() <= p.perspective_amplitude_x + EPS);
            }
            Step::Scale(s) => assert!((s - 1.0).abs() <= p.scaling_amplitude + EPS),
            Step::Rotation(t) => assert!(t.abs() <= p.max_angle + EPS),
            Step::Translation(_, _, [x0, y0, x1, y1]) => {
                // A patch that fits ends up inside the square widened by the overflow.
                let o = if p.allow_artifacts {
                    p.translation_overflow
                } else {
                    0.0
                };
                for (lo, hi) in [(x0, x1), (y0, y1)] {
                    if hi - lo <= 1.0 + 2.0 * o {
                        assert!(lo >= -o - EPS && hi <= 1.0 + o + EPS, "{s:?}");
                    }
                }
            }
            Step::Skipped => assert!(!p.allow_artifacts),
        }
    }
}

fn params(artifacts: bool, scale: f64, persp: f64, angle: f64) -> HomographyParams {
    HomographyParams {
        allow_artifacts: artifacts,
        scaling_amplitude: scale,
        perspective_amplitude_x: persp,
        perspective_amplitude_y: persp,
        max_angle: angle,
        ..HomographyParams::default()
    }
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(96))]

    #[test]
    fn respects_ranges(seed: u64, artifacts: bool, scale in 0.0..0.5f64,
                       persp in 0.0..0.3f64, angle in 0.0..3.0f64) {
        let p = params(artifacts, scale, persp, angle);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut trace = Vec::new();
        let pts = sample_patch(&p, &mut rng, &mut trace);
        check_steps(&p, &trace);
        prop_assert_eq!(trace.len(), 4);
        if !artifacts {
            prop_assert!(pts.iter().all(|q| q.x >= -EPS && q.x <= 1.0 + EPS
                && q.y >= -EPS && q.y <= 1.0 + EPS), "{:?}", pts);
        }
    }

    #[test]
    fn no_artifacts_keeps_patch_in_image(seed: u64, w in 16usize..400, h in 16usize..400,
                                         scale in 0.0..0.5f64, persp in 0.0..0.4f64) {
        let p = params(false, scale, persp, 3.0);
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let hom = sample_homography(w, h, &p, &mut rng).unwrap();
        let (wf, hf) = (w as f64, h as f64);
        for c in [(0.0, 0.0), (wf, 0.0), (wf, hf), (0.0, hf)] {
            let q = hom.apply(Point::new(c.0, c.1));
            let tol = 1e-6 * wf.max(hf);
            prop_assert!(q.x >= -tol && q.x <= wf + tol && q.y >= -tol && q.y <= hf + tol,
                "corner {:?} -> {:?}", c, q);
        }
    }
}

#[test]
fn maps_image_corners_to_patch() {
    let p = HomographyParams {
        perspective: false,
        scaling: false,
        rotation: false,
        translation: false,
        ..HomographyParams::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let h = sample_homography(200, 100, &p, &mut rng).unwrap();
    let q = h.apply(Point::new(200.0, 100.0));
    assert!(
        (q.x - 180.0).abs() < 1e-9 && (q.y - 90.0).abs() < 1e-9,
        "{q:?}"
    );
    let q = h.apply(Point::new(0.0, 0.0));
    assert!(
        (q.x - 20.0).abs() < 1e-9 && (q.y - 10.0).abs() < 1e-9,
        "{q:?}"
    );
}

#[test]
fn full_patch_without_artifacts_skips_instead_of_crashing() {
    // Without scaling nothing can shrink the full-image patch, so no rotation fits.
    let p = HomographyParams {
        patch_ratio: 1.0,
        allow_artifacts: false,
        scaling: false,
        ..HomographyParams::default()
    };
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..20 {
        let mut trace = Vec::new();
        sample_patch(&p, &mut rng, &mut trace);
        assert!(trace.contains(&Step::Skipped));
    }
    assert!(sample_homography(64, 64, &p, &mut rng).is_ok());
}

#[test]
fn zero_amplitudes_are_fine() {
    let p = params(true, 0.0, 0.0, 0.0);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    assert!(sample_homography(32, 32, &p, &mut rng).is_ok());
}

#[test]
fn corner_variant_returns_inverse_of_patch_perturbation() {
    let c = CornerHomographyParams {
        patch_size: 16,
        rho: 4,
    };
    let p = HomographyParams {
        corner_homography: Some(c.clone()),
        ..HomographyParams::default()
    };
    for seed in 0..50 {
        let (src, dst) = corner_points(40, 30, &c, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
        assert!(src[0].x >= 4.0 && src[0].x <= 20.0 && src[0].y >= 4.0 && src[0].y <= 10.0);
        assert_eq!(src[2].x - src[0].x, 16.0);
        for (s, d) in src.iter().zip(&dst) {
            assert!((s.x - d.x).abs() <= 4.0 && (s.y - d.y).abs() <= 4.0);
        }
        let h = sample_homography(40, 30, &p, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            assert!(h.apply(*d).distance(s) < 1e-6);
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let e = sample_homography(20, 30, &p, &mut rng).unwrap_err();
    assert!(e.to_string().contains("image size"), "{e}");
}

#[test]
fn invalid_params_are_errors() {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let p = HomographyParams {
        patch_ratio: 2.0,
        ..HomographyParams::default()
    };
    assert!(sample_homography(10, 10, &p, &mut rng).is_err());
    let e = sample_homography(0, 10, &HomographyParams::default(), &mut rng).unwrap_err();
    assert!(e.to_string().contains("0x10"), "{e}");
}
