//! Seeded statistical and edge-case tests of both rejectors on synthetic data.
#![allow(clippy::unwrap_used)]

use crate::common;

use common::synthetic;
use xpoint_core::{Error, Point, Rejector};
use xpoint_matchers::ransac::{
    MagsacConfig, MagsacRejector, RansacConfig, RansacRejector, REASON_TOO_FEW,
};

fn rejectors() -> Vec<(&'static str, Box<dyn Rejector>)> {
    vec![
        (
            "ransac",
            Box::new(RansacRejector::new(RansacConfig::default()).unwrap()),
        ),
        (
            "magsac",
            Box::new(MagsacRejector::new(MagsacConfig::default()).unwrap()),
        ),
    ]
}

#[test]
fn success_rate_over_random_sets() {
    for (name, r) in rejectors() {
        let mut ok = 0;
        let trials = 50;
        for t in 0..trials {
            let outliers = 0.3 + 0.4 * t as f64 / (trials - 1) as f64;
            let (h, src, dst, truth) = synthetic(1000 + t, 200, outliers, 0.5);
            let est = r.estimate(&src, &dst).unwrap();
            let Some(e) = est.homography else { continue };
            let err = e.image_corner_error(&h, 640, 512);
            let p = common::precision(&est.inliers, &truth);
            if err < 1.5 && p >= 0.95 {
                ok += 1;
            }
        }
        println!("{name}: {ok}/{trials} successes");
        assert!(ok >= 48, "{name}: only {ok}/{trials} successes");
    }
}

#[test]
fn deterministic_for_a_seed() {
    let (_, src, dst, _) = synthetic(5, 300, 0.6, 1.0);
    for (_, r) in rejectors() {
        assert_eq!(
            r.estimate(&src, &dst).unwrap(),
            r.estimate(&src, &dst).unwrap()
        );
    }
}

#[test]
fn degenerate_input_gives_no_model() {
    let line_src: Vec<Point> = (0..40)
        .map(|i| Point::new(10.0 + 7.0 * i as f64, 20.0 + 3.0 * i as f64))
        .collect();
    let line_dst: Vec<Point> = line_src
        .iter()
        .map(|p| Point::new(0.9 * p.x + 5.0, 1.1 * p.y - 2.0))
        .collect();
    let same = vec![Point::new(3.0, 4.0); 40];
    for (name, r) in rejectors() {
        for (src, dst) in [(&line_src, &line_dst), (&same, &same), (&line_src, &same)] {
            let est = r.estimate(src, dst).unwrap();
            assert!(est.homography.is_none(), "{name}: {est:?}");
            assert!(est.reason.is_some() && est.num_inliers() == 0);
            assert_eq!(est.inliers.len(), src.len());
        }
    }
}

#[test]
fn too_few_and_invalid_input() {
    let p = [
        Point::new(0.0, 0.0),
        Point::new(5.0, 0.0),
        Point::new(5.0, 5.0),
        Point::new(0.0, 5.0),
    ];
    for (name, r) in rejectors() {
        let est = r.estimate(&p[..3], &p[..3]).unwrap();
        assert!(est.homography.is_none(), "{name}");
        assert_eq!(est.reason.as_deref(), Some(REASON_TOO_FEW));
        assert!(r.estimate(&[], &[]).unwrap().homography.is_none());
        assert!(matches!(
            r.estimate(&p, &p[..3]),
            Err(Error::SizeMismatch { .. })
        ));
        let mut bad = p;
        bad[1].y = f64::NAN;
        assert!(matches!(r.estimate(&p, &bad), Err(Error::NonFinite(_))));
        // Exactly four good points: the exact homography.
        let est = r.estimate(&p, &p).unwrap();
        assert_eq!(est.num_inliers(), 4, "{name}");
    }
}

#[test]
fn config_validation_names_keys() {
    use xpoint_core::registry::{BuildContext, RejectorConfig};
    let cfg: Box<dyn RejectorConfig> =
        serde_yaml_ng::from_str("type: magsac\nthreshold: -1.0\n").unwrap();
    let e = cfg
        .validate(&BuildContext::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("threshold"), "{e}");
    let cfg: Box<dyn RejectorConfig> =
        serde_yaml_ng::from_str("type: ransac\nconfidence: 1.0\n").unwrap();
    let e = cfg
        .validate(&BuildContext::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("confidence"), "{e}");
    assert!(
        serde_yaml_ng::from_str::<Box<dyn RejectorConfig>>("type: ransac\nthreshhold: 2\n")
            .is_err()
    );
}
