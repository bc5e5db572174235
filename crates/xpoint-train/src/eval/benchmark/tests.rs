#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::cell::Cell;
use std::path::PathBuf;

use xpoint_core::pipeline::{Pipeline, Registration};
use xpoint_core::traits::{Detector, Estimate, Matcher, Rejector};
use xpoint_core::{Features, Homography, Image, Keypoint, Match, Matches, Point, Result};
use xpoint_geometry::WarpRange;

use super::*;
use crate::data::{ImagePair, PairDataset};

/// Pairs of the same smooth ramp, on which bilinear sampling is exact.
#[derive(Debug)]
struct Ramps {
    names: Vec<String>,
}

fn ramp(x: f64, y: f64) -> f64 {
    0.2 + 0.0011 * x + 0.0007 * y
}

impl PairDataset for Ramps {
    fn names(&self) -> &[String] {
        &self.names
    }
    fn modalities(&self) -> [String; 2] {
        ["vis".into(), "ir".into()]
    }
    fn load(&self, name: &str) -> Result<ImagePair> {
        let (w, h) = (120, 90);
        let data: Vec<f32> = (0..w * h)
            .map(|i| ramp((i % w) as f64, (i / w) as f64) as f32)
            .collect();
        let img = Image::from_gray(w, h, data)?;
        Ok(ImagePair {
            name: name.into(),
            first: img.clone(),
            second: img,
        })
    }
}

fn ramps(n: usize) -> Ramps {
    Ramps {
        names: (0..n).map(|i| format!("r{i:02}.jpg")).collect(),
    }
}

#[test]
fn made_pairs_follow_the_homography_convention() {
    let dir = tempfile::tempdir().unwrap();
    let opts = MakeBenchmarkOptions {
        pairs: Some(4),
        seed: 9,
        range: WarpRange {
            max_perspective: 2e-4,
            ..WarpRange::default()
        },
        exclude: vec!["r00.jpg".into()],
        split: None,
    };
    let bench = make_benchmark(&ramps(6), "ramps", dir.path(), &opts).unwrap();
    assert_eq!(bench.pairs.len(), 4);
    assert!(bench.pairs.iter().all(|p| p.name != "r00.jpg"));
    assert!(dir.path().join(SOURCE_FILE).is_file());
    // Same seed, same benchmark; pairs.json reads back as written.
    let again = make_benchmark(&ramps(6), "ramps", dir.path(), &opts).unwrap();
    assert_eq!(again, bench);
    assert_eq!(Benchmark::load(dir.path()).unwrap(), bench);
    for (i, p) in bench.pairs.iter().enumerate() {
        let h = Homography::from_rows(p.h.unwrap()).unwrap();
        let first = Image::load_gray(dir.path().join(&p.first)).unwrap();
        let second = Image::load_gray(dir.path().join(&p.second)).unwrap();
        // A pixel q of the warped image shows the ramp where the other convention says.
        let (warped, back) = if i % 2 == 0 {
            (&second, h.inverse())
        } else {
            (&first, h)
        };
        let mut checked = 0;
        for y in (5..85).step_by(7) {
            for x in (5..115).step_by(7) {
                let src = back.apply(Point::new(x as f64, y as f64));
                if src.x < 1.0 || src.y < 1.0 || src.x > 118.0 || src.y > 88.0 {
                    continue;
                }
                // PNG quantisation: half a level.
                let got = f64::from(warped.get(x, y, 0));
                assert!((got - ramp(src.x, src.y)).abs() < 0.6 / 255.0 + 1e-6);
                checked += 1;
            }
        }
        assert!(checked > 50, "{checked}");
    }
    // The held-out part of the ablation split, and nothing else.
    let split = MakeBenchmarkOptions {
        pairs: None,
        split: Some(0.25),
        exclude: Vec::new(),
        ..opts.clone()
    };
    let held = make_benchmark(&ramps(8), "ramps", dir.path(), &split).unwrap();
    let (_, test) = crate::data::split_names(&ramps(8), 0.25, opts.seed).unwrap();
    assert_eq!(held.names(), test);
    // Asking for more pairs than there are names the counts.
    let too_many = MakeBenchmarkOptions {
        pairs: Some(6),
        ..opts
    };
    let e = make_benchmark(&ramps(6), "ramps", dir.path(), &too_many).unwrap_err();
    assert!(e.to_string().contains("offers 5 pairs"), "{e}");
}

/// Ten fixed keypoints whose descriptors name them.
#[derive(Debug)]
struct Fixed;
impl Detector for Fixed {
    fn detect(&self, _: &Image) -> Result<Features> {
        let kps = (0..10)
            .map(|i| Keypoint::new(3.0 * i as f32, 2.0 * i as f32, 1.0))
            .collect();
        Features::new(kps, None)
    }
}

#[derive(Debug)]
struct InOrder;
impl Matcher for InOrder {
    fn match_features(&self, a: &Features, _: &Features) -> Result<Matches> {
        let matches = (0..a.len())
            .map(|i| Match {
                query: i,
                train: i,
                distance: 0.0,
            })
            .collect();
        Ok(Matches { matches })
    }
}

/// Claims a shift by (1, 0).
#[derive(Debug)]
struct Shift;
impl Rejector for Shift {
    fn estimate(&self, src: &[Point], _: &[Point]) -> Result<Estimate> {
        Ok(Estimate {
            homography: Some(
                Homography::from_rows([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]).unwrap(),
            ),
            inliers: vec![true; src.len()],
            iterations: 1,
            reason: None,
        })
    }
}

fn write_bench(dir: &std::path::Path, pairs: &[BenchmarkPair]) {
    for p in pairs {
        for rel in [&p.first, &p.second] {
            Image::filled(40, 30, 0.5)
                .unwrap()
                .save_png(dir.join(rel))
                .unwrap();
        }
    }
    xpoint_core::io::write_json_atomic(dir.join(PAIRS_FILE), &pairs).unwrap();
}

fn pair(name: &str) -> BenchmarkPair {
    BenchmarkPair {
        name: name.into(),
        first: PathBuf::from(format!("a/{name}.png")),
        second: PathBuf::from(format!("b/{name}.png")),
        h: None,
        first_points: None,
        second_points: None,
    }
}

#[test]
fn pairs_are_scored_by_landmarks_or_corners_and_runs_resume() {
    let dir = tempfile::tempdir().unwrap();
    let id = Homography::identity().to_rows();
    let shift3 = [[1.0, 0.0, 13.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];
    let lm: Vec<[f64; 2]> = (0..5).map(|i| [i as f64, 2.0 * i as f64]).collect();
    let partners: Vec<[f64; 2]> = lm.iter().map(|&[x, y]| [x + 4.0, y + 3.0]).collect();
    let pairs = vec![
        // Corners against the identity: the (1, 0) shift is 1 px off.
        BenchmarkPair {
            h: Some(id),
            ..pair("a")
        },
        // Corners against a 13 px shift: 12 px off, a failure at 10.
        BenchmarkPair {
            h: Some(shift3),
            ..pair("b")
        },
        // Landmarks win over H: each is off by (3, 3) after the shift, RMSE 3√2.
        BenchmarkPair {
            h: Some(shift3),
            first_points: Some(lm.clone()),
            second_points: Some(partners.clone()),
            ..pair("c")
        },
        // Too few landmarks: H decides.
        BenchmarkPair {
            h: Some(id),
            first_points: Some(lm[..2].to_vec()),
            second_points: Some(partners[..2].to_vec()),
            ..pair("d")
        },
    ];
    write_bench(dir.path(), &pairs);
    let bench = Benchmark::load(dir.path()).unwrap();
    let pipeline = Pipeline::new(Box::new(Fixed), Box::new(InOrder), Box::new(Shift));
    let cache = dir.path().join("out/report.pairs.jsonl");
    let opts = BenchmarkOptions {
        cache: Some(cache.clone()),
        config: "stub".into(),
        ..BenchmarkOptions::default()
    };
    let calls = Cell::new(0);
    let mut count = |_: usize, _: &LoadedPair, _: &Registration| {
        calls.set(calls.get() + 1);
        Ok(())
    };
    let r = evaluate_benchmark(&pipeline, &bench, &opts, &mut count).unwrap();
    let errors: Vec<f64> = r.rows.iter().map(|row| row.error.unwrap()).collect();
    let want = [1.0, 12.0, 3.0 * 2f64.sqrt(), 1.0];
    for (got, want) in errors.iter().zip(want) {
        assert!((got - want).abs() < 1e-9, "{errors:?}");
    }
    let by: Vec<&str> = r.rows.iter().map(|row| row.scored_by.as_str()).collect();
    assert_eq!(by, ["corners", "corners", "landmarks", "corners"]);
    assert_eq!((r.benchmark.pairs, r.benchmark.successes), (4, 3));
    let mean_ok = (1.0 + 3.0 * 2f64.sqrt() + 1.0) / 3.0;
    assert!((r.benchmark.mean_rmse_success.unwrap() - mean_ok).abs() < 1e-9);
    // Median of 1, 1, 4.24, 12: (1 + 4.24) / 2.
    let med = 0.5 * (1.0 + 3.0 * 2f64.sqrt());
    assert!((r.benchmark.median_rmse.unwrap() - med).abs() < 1e-9);
    assert!(r.accuracy.windows(2).all(|w| w[0].1 <= w[1].1));
    assert_eq!(r.accuracy[0], (1.0, 0.0)); // 1 px is not below 1
                                           // A rerun registers nothing; a torn last line redoes that pair only.
    let again = evaluate_benchmark(&pipeline, &bench, &opts, &mut count).unwrap();
    assert_eq!((calls.get(), &again.benchmark), (4, &r.benchmark));
    let text = std::fs::read_to_string(&cache).unwrap();
    std::fs::write(&cache, &text[..text.len() - 5]).unwrap();
    let resumed = evaluate_benchmark(&pipeline, &bench, &opts, &mut count).unwrap();
    let errs = |rep: &BenchmarkReport| rep.rows.iter().map(|row| row.error).collect::<Vec<_>>();
    assert_eq!((calls.get(), errs(&resumed)), (5, errs(&r)));
    assert_eq!(resumed.rows[..3], r.rows[..3]);
    // The report round-trips.
    let p = dir.path().join("out/report.json");
    r.save(&p).unwrap();
    assert_eq!(BenchmarkReport::load(&p).unwrap(), r);
}

#[test]
fn bad_benchmarks_give_errors_naming_the_pair() {
    let dir = tempfile::tempdir().unwrap();
    let e = Benchmark::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("pairs.json"), "{e}");
    write_bench(dir.path(), &[pair("x")]);
    // Neither H nor landmarks.
    let bench = Benchmark::load(dir.path()).unwrap();
    let pipeline = Pipeline::new(Box::new(Fixed), Box::new(InOrder), Box::new(Shift));
    let e = evaluate_benchmark(
        &pipeline,
        &bench,
        &BenchmarkOptions::default(),
        &mut |_, _, _| Ok(()),
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("pair x") && e.contains("neither H"), "{e}");
    // A missing image, an unknown key, mismatched landmark lists.
    std::fs::remove_file(dir.path().join("b/x.png")).unwrap();
    let e = Benchmark::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("b/x.png") && e.contains("does not exist"), "{e}");
    std::fs::write(
        dir.path().join(PAIRS_FILE),
        r#"[{"name": "x", "first": "a", "second": "b", "h": 1}]"#,
    )
    .unwrap();
    let e = Benchmark::load(dir.path()).unwrap_err().to_string();
    assert!(e.contains("unknown field"), "{e}");
    let bad = BenchmarkPair {
        first_points: Some(vec![[0.0, 0.0]; 5]),
        second_points: Some(vec![[0.0, 0.0]; 4]),
        ..pair("y")
    };
    let e = bad.ground_truth(5).unwrap_err().to_string();
    assert!(e.contains("pair y") && e.contains("5 first_points"), "{e}");
}
