//! Tests of the MNN matcher against a naive reference.

use super::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xpoint_core::Keypoint;

fn features(rng: &mut ChaCha8Rng, n: usize, dim: usize, unit: bool) -> Features {
    let mut data: Vec<f32> = (0..n * dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    if unit {
        for r in data.chunks_exact_mut(dim) {
            let n = r.iter().map(|v| v * v).sum::<f32>().sqrt();
            r.iter_mut().for_each(|v| *v /= n);
        }
    }
    let kps = (0..n).map(|i| Keypoint::new(i as f32, 0.0, 1.0)).collect();
    Features::new(kps, Some(Descriptors::new(dim, data).unwrap())).unwrap()
}

fn naive(a: &Features, b: &Features, cfg: &MnnConfig) -> Vec<(usize, usize)> {
    let (da, db) = (
        a.descriptors.as_ref().unwrap(),
        b.descriptors.as_ref().unwrap(),
    );
    let dist = |x: &[f32], y: &[f32]| -> f64 {
        match cfg.metric {
            Metric::L2 => x
                .iter()
                .zip(y)
                .map(|(p, q)| ((p - q) as f64).powi(2))
                .sum::<f64>()
                .sqrt(),
            Metric::Cosine => {
                let d: f64 = x.iter().zip(y).map(|(p, q)| (p * q) as f64).sum();
                let nx: f64 = x.iter().map(|p| (p * p) as f64).sum::<f64>().sqrt();
                let ny: f64 = y.iter().map(|p| (p * p) as f64).sum::<f64>().sqrt();
                1.0 - d / (nx * ny)
            }
        }
    };
    let argmin =
        |n: usize, f: &dyn Fn(usize) -> f64| (0..n).min_by(|&i, &j| f(i).total_cmp(&f(j))).unwrap();
    let mut out = vec![];
    for q in 0..da.len() {
        let t = argmin(db.len(), &|t| dist(da.row(q), db.row(t)));
        if cfg.cross_check && argmin(da.len(), &|k| dist(da.row(k), db.row(t))) != q {
            continue;
        }
        out.push((q, t));
    }
    out
}

#[test]
fn agrees_with_naive_brute_force() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for (n1, n2, dim, unit) in [(50, 70, 216, true), (37, 5, 13, false), (1, 9, 8, false)] {
        let a = features(&mut rng, n1, dim, unit);
        let b = features(&mut rng, n2, dim, unit);
        for metric in [Metric::L2, Metric::Cosine] {
            for cross_check in [true, false] {
                let cfg = MnnConfig {
                    metric,
                    cross_check,
                    ..MnnConfig::default()
                };
                let m = MnnMatcher::new(cfg.clone())
                    .unwrap()
                    .match_features(&a, &b)
                    .unwrap();
                let got: Vec<_> = m.matches.iter().map(|m| (m.query, m.train)).collect();
                assert_eq!(
                    got,
                    naive(&a, &b, &cfg),
                    "{metric:?} {cross_check} {n1}x{n2}"
                );
            }
        }
    }
}

#[test]
fn distances_and_filters() {
    let kp = |n: usize| {
        (0..n)
            .map(|i| Keypoint::new(i as f32, 0.0, 1.0))
            .collect::<Vec<_>>()
    };
    let d = |rows: &[[f32; 2]]| Descriptors::new(2, rows.concat()).unwrap();
    let a = Features::new(kp(2), Some(d(&[[0.0, 0.0], [10.0, 0.0]]))).unwrap();
    let b = Features::new(kp(3), Some(d(&[[3.0, 4.0], [10.0, 1.0], [10.0, 1.5]]))).unwrap();
    let m = MnnMatcher::new(MnnConfig::default())
        .unwrap()
        .match_features(&a, &b)
        .unwrap();
    assert_eq!(m.len(), 2);
    assert_eq!((m.matches[0].train, m.matches[1].train), (0, 1));
    assert!((m.matches[0].distance - 5.0).abs() < 1e-5);
    assert!((m.matches[1].distance - 1.0).abs() < 1e-5);
    let filtered = MnnConfig {
        max_distance: Some(2.0),
        ..MnnConfig::default()
    };
    let m = MnnMatcher::new(filtered)
        .unwrap()
        .match_features(&a, &b)
        .unwrap();
    assert_eq!(m.len(), 1);
    assert_eq!(m.matches[0].query, 1);
    // Query 1: best 1.0, second 1.5 → ratio 0.67; query 0: best 5, second ~10.8.
    let ratio = MnnConfig {
        ratio: Some(0.6),
        ..MnnConfig::default()
    };
    let m = MnnMatcher::new(ratio)
        .unwrap()
        .match_features(&a, &b)
        .unwrap();
    assert_eq!(
        m.matches.iter().map(|m| m.query).collect::<Vec<_>>(),
        vec![0]
    );
}

#[test]
fn empty_missing_and_mismatched_inputs() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let a = features(&mut rng, 4, 8, true);
    let m = MnnMatcher::new(MnnConfig::default()).unwrap();
    assert!(m
        .match_features(&a, &Features::default())
        .unwrap()
        .is_empty());
    assert!(m
        .match_features(&Features::default(), &a)
        .unwrap()
        .is_empty());
    let mut bare = a.clone();
    bare.descriptors = None;
    let e = m.match_features(&a, &bare).unwrap_err().to_string();
    assert!(e.contains("second") && e.contains("no descriptors"), "{e}");
    let other = features(&mut rng, 4, 16, true);
    let e = m.match_features(&a, &other).unwrap_err().to_string();
    assert!(e.contains("8") && e.contains("16"), "{e}");
    let mut nan = a.clone();
    nan.descriptors = Some(Descriptors::new(8, vec![f32::NAN; 32]).unwrap());
    assert!(matches!(
        m.match_features(&nan, &a),
        Err(Error::NonFinite(_))
    ));
}

#[test]
fn config_validation_names_keys() {
    let bad = MnnConfig {
        ratio: Some(1.5),
        ..MnnConfig::default()
    };
    assert!(bad.check().unwrap_err().to_string().contains("ratio"));
    let bad = MnnConfig {
        max_distance: Some(-1.0),
        ..MnnConfig::default()
    };
    assert!(bad
        .check()
        .unwrap_err()
        .to_string()
        .contains("max_distance"));
    let cfg: Box<dyn MatcherConfig> =
        serde_yaml_ng::from_str("type: mnn\nmetric: cosine\ncross_check: false\n").unwrap();
    cfg.validate(&BuildContext::default()).unwrap();
    assert!(serde_yaml_ng::from_str::<Box<dyn MatcherConfig>>("type: mnn\nmetrc: l2\n").is_err());
}

#[test]
fn several_query_blocks_agree_with_naive() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let n1 = 2 * QUERY_BLOCK + 37;
    let a = features(&mut rng, n1, 24, false);
    let b = features(&mut rng, COLUMN_RUN + 45, 24, false);
    // Duplicated train rows tie for every query: the lower train index must win.
    let mut data = b.descriptors.as_ref().unwrap().as_slice().to_vec();
    data.copy_within(0..24, 7 * 24);
    let b = Features::new(
        b.keypoints.clone(),
        Some(Descriptors::new(24, data).unwrap()),
    )
    .unwrap();
    let cfg = MnnConfig::default();
    let m = MnnMatcher::new(cfg.clone())
        .unwrap()
        .match_features(&a, &b)
        .unwrap();
    let got: Vec<_> = m.matches.iter().map(|m| (m.query, m.train)).collect();
    assert_eq!(got, naive(&a, &b, &cfg));
    assert!(got.iter().all(|&(_, t)| t != 7));
}

/// The sequential best / second-best scan the vectorised reduction replaces.
fn scan(d: &[f32]) -> (f32, usize, f32) {
    let (mut best, mut index, mut second) = (f32::INFINITY, 0, f32::INFINITY);
    for (t, &v) in d.iter().enumerate() {
        if v < best {
            second = best;
            best = v;
            index = t;
        } else if v < second {
            second = v;
        }
    }
    (best, index, second)
}

#[test]
fn row_reduction_matches_the_sequential_scan() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for len in [1, 2, 15, 16, 17, 40, 333] {
        for _ in 0..50 {
            // Few distinct values: ties at the best and the second best are common.
            let d: Vec<f32> = (0..len).map(|_| rng.random_range(0..6) as f32).collect();
            let r = row_best(&d);
            assert_eq!((r.best, r.index, r.second), scan(&d), "{d:?}");
        }
    }
}

#[test]
fn column_update_keeps_the_first_strict_minimum() {
    let mut best = vec![f32::INFINITY; 3];
    let mut query = vec![u32::MAX; 3];
    columns_update(&[2.0, 1.0, 5.0], 0, &mut best, &mut query);
    columns_update(&[2.0, 0.5, 6.0], 1, &mut best, &mut query);
    columns_update(&[1.0, 0.5, 5.0], 2, &mut best, &mut query);
    assert_eq!(best, vec![1.0, 0.5, 5.0]);
    assert_eq!(query, vec![2, 1, 0]);
}
