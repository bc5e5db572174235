#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::cell::Cell;

use rand::{Rng, SeedableRng};
use xpoint_core::pipeline::Pipeline;
use xpoint_core::traits::{Detector, Estimate, Matcher, Rejector};
use xpoint_core::{
    Descriptors, Features, Homography, Image, Keypoint, Match, Matches, Point, Result,
};

use super::*;
use crate::data::{ImagePair, PairDataset};

/// Pairs of random-noise images held in memory.
#[derive(Debug)]
struct Mem {
    names: Vec<String>,
    size: (usize, usize),
}

impl Mem {
    fn new(n: usize, size: (usize, usize)) -> Self {
        Mem {
            names: (0..n).map(|i| format!("p{i:02}.png")).collect(),
            size,
        }
    }
}

impl PairDataset for Mem {
    fn names(&self) -> &[String] {
        &self.names
    }
    fn modalities(&self) -> [String; 2] {
        ["vis".into(), "ir".into()]
    }
    fn load(&self, name: &str) -> Result<ImagePair> {
        let seed = self.names.iter().position(|n| n == name).unwrap() as u64;
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let (w, h) = self.size;
        let mut img = || Image::from_gray(w, h, (0..w * h).map(|_| rng.random::<f32>()).collect());
        Ok(ImagePair {
            name: name.into(),
            first: img()?,
            second: img()?,
        })
    }
}

fn opts(count: usize, seed: u64) -> TestSetOptions {
    TestSetOptions {
        count: Some(count),
        crop: (64, 48),
        seed,
        ..TestSetOptions::default()
    }
}

#[test]
fn generation_is_deterministic_and_follows_the_protocol() {
    let ds = Mem::new(10, (100, 80));
    let a = TestSet::generate(&ds, "mem", &opts(6, 7)).unwrap();
    let b = TestSet::generate(&ds, "mem", &opts(6, 7)).unwrap();
    assert_eq!(a, b);
    let c = TestSet::generate(&ds, "mem", &opts(6, 8)).unwrap();
    assert_ne!(a.pairs, c.pairs);
    assert_eq!(a.pairs.len(), 6);
    assert_eq!(a.modalities, ["vis", "ir"]);
    assert_eq!(a.homography, test_homography_params());
    assert_eq!(a.valid_border_margin, 4);
    for p in &a.pairs {
        assert!(p.crop.x <= 100 - 64 && p.crop.y <= 80 - 48);
    }
    // Names stay in dataset order and unique.
    let names: Vec<&str> = a.pairs.iter().map(|p| p.name.as_str()).collect();
    let mut sorted = names.clone();
    sorted.sort_unstable();
    sorted.dedup();
    assert_eq!(names, sorted);
    // Both slots get warped somewhere in a larger set.
    let all = TestSet::generate(
        &ds,
        "mem",
        &TestSetOptions {
            count: None,
            ..opts(0, 1)
        },
    )
    .unwrap();
    assert!(all.pairs.iter().any(|p| p.warped == Slot::First));
    assert!(all.pairs.iter().any(|p| p.warped == Slot::Second));
}

#[test]
fn written_and_read_back_gives_identical_pairs() {
    let ds = Mem::new(5, (90, 70));
    let set = TestSet::generate(&ds, "mem", &opts(3, 11)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("set.json");
    set.save(&path).unwrap();
    let back = TestSet::load(&path).unwrap();
    assert_eq!(back, set);
    for i in 0..set.pairs.len() {
        let (x, y) = (
            set.materialise(i, &ds).unwrap(),
            back.materialise(i, &ds).unwrap(),
        );
        assert_eq!(x.first.data(), y.first.data());
        assert_eq!(x.second.data(), y.second.data());
        assert_eq!(x.h_gt.to_rows(), y.h_gt.to_rows());
        assert_eq!(x.masks, y.masks);
        // The unwarped slot is the plain crop with a full mask; the warped one is eroded.
        let (plain, warped) = match set.pairs[i].warped {
            Slot::First => (1, 0),
            Slot::Second => (0, 1),
        };
        assert_eq!(x.masks[plain].count(), 64 * 48);
        assert!(x.masks[warped].count() < 48 * 48);
        assert_eq!(x.slots[plain], Homography::identity());
    }
}

#[test]
fn pairs_smaller_than_the_crop_are_an_error_naming_the_pair() {
    let ds = Mem::new(2, (60, 60));
    let e = TestSet::generate(&ds, "mem", &opts(2, 0))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("pair p0") && e.contains("60x60") && e.contains("64x48"),
        "{e}"
    );
    let e = TestSet::generate(&Mem::new(2, (100, 100)), "mem", &opts(3, 0)).unwrap_err();
    assert!(e.to_string().contains("only 2 pairs"), "{e}");
    // With skip_small the small pairs are left out, and too few left is an error.
    #[derive(Debug)]
    struct Mixed(Mem);
    impl PairDataset for Mixed {
        fn names(&self) -> &[String] {
            self.0.names()
        }
        fn modalities(&self) -> [String; 2] {
            self.0.modalities()
        }
        fn load(&self, name: &str) -> Result<ImagePair> {
            // Every odd pair is too small.
            let i: usize = name[1..3].parse().unwrap();
            let size = if i % 2 == 1 { (30, 30) } else { (80, 60) };
            Mem {
                names: self.0.names.clone(),
                size,
            }
            .load(name)
        }
    }
    let ds = Mixed(Mem::new(8, (0, 0)));
    let skip = TestSetOptions {
        skip_small: true,
        ..opts(4, 2)
    };
    let set = TestSet::generate(&ds, "mem", &skip).unwrap();
    let names: Vec<&str> = set.pairs.iter().map(|p| p.name.as_str()).collect();
    assert_eq!(names, ["p00.png", "p02.png", "p04.png", "p06.png"]);
    let too_many = TestSetOptions {
        skip_small: true,
        ..opts(5, 2)
    };
    let e = TestSet::generate(&ds, "mem", &too_many)
        .unwrap_err()
        .to_string();
    assert!(e.contains("only 4 pairs fit"), "{e}");
    assert!(TestSet::generate(&ds, "mem", &opts(4, 2)).is_err());
    let every = TestSetOptions {
        count: None,
        ..skip
    };
    let set = TestSet::generate(&ds, "mem", &every).unwrap();
    assert_eq!(set.pairs.len(), 4);
}

#[test]
fn bad_files_give_clear_errors() {
    let ds = Mem::new(3, (90, 70));
    let set = TestSet::generate(&ds, "mem", &opts(2, 1)).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let write = |name: &str, text: String| {
        let p = dir.path().join(name);
        std::fs::write(&p, text).unwrap();
        p
    };
    let json = serde_json::to_string(&set).unwrap();
    let cases = [
        ("missing.json", None, "missing.json"),
        (
            "garbage.json",
            Some("{not json".to_string()),
            "not a valid test set",
        ),
        (
            "format.json",
            Some(json.replace(TEST_SET_FORMAT, "other")),
            "format",
        ),
        (
            "version.json",
            Some(json.replace("\"version\":1", "\"version\":9")),
            "version",
        ),
        (
            "unknown.json",
            Some(json.replacen("\"seed\"", "\"sed\":0,\"seed\"", 1)),
            "unknown field",
        ),
        (
            "dup.json",
            Some(
                json.replace("p01.png", "p00.png")
                    .replace("p02.png", "p00.png"),
            ),
            "twice",
        ),
    ];
    for (name, text, needle) in cases {
        let p = match text {
            Some(t) => write(name, t),
            None => dir.path().join(name),
        };
        let e = TestSet::load(&p).unwrap_err().to_string();
        assert!(e.contains(needle) && e.contains(name), "{name}: {e}");
    }
    let mut singular = set.clone();
    singular.pairs[0].h = [[0.0; 3]; 3];
    let e = TestSet::load(write(
        "singular.json",
        serde_json::to_string(&singular).unwrap(),
    ))
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("singular.json") && e.contains(&set.pairs[0].name),
        "{e}"
    );
}

/// A 6×5 grid of keypoints with descriptors naming their grid index.
#[derive(Debug)]
struct Grid;
impl Detector for Grid {
    fn detect(&self, _: &Image) -> Result<Features> {
        let mut kps = Vec::new();
        let mut d = Descriptors::empty(1);
        for i in 0..30 {
            kps.push(Keypoint::new(
                5.0 + 10.0 * (i % 6) as f32,
                4.0 + 9.0 * (i / 6) as f32,
                1.0,
            ));
            d.push(&[i as f32])?;
        }
        Features::new(kps, Some(d))
    }
}

/// Matches equal descriptors.
#[derive(Debug)]
struct SameId;
impl Matcher for SameId {
    fn match_features(&self, a: &Features, b: &Features) -> Result<Matches> {
        let (da, db) = (
            a.descriptors.as_ref().unwrap(),
            b.descriptors.as_ref().unwrap(),
        );
        let matches = (0..da.len())
            .filter_map(|i| {
                (0..db.len())
                    .find(|&j| db.row(j) == da.row(i))
                    .map(|j| Match {
                        query: i,
                        train: j,
                        distance: 0.0,
                    })
            })
            .collect();
        Ok(Matches { matches })
    }
}

/// Claims the identity with every match an inlier.
#[derive(Debug)]
struct Ident;
impl Rejector for Ident {
    fn estimate(&self, src: &[Point], _: &[Point]) -> Result<Estimate> {
        Ok(Estimate {
            homography: Some(Homography::identity()),
            inliers: vec![true; src.len()],
            iterations: 1,
            reason: None,
        })
    }
}

#[test]
fn evaluation_resumes_from_its_cache() {
    let ds = Mem::new(4, (90, 70));
    let set = TestSet::generate(&ds, "mem", &opts(4, 3)).unwrap();
    let pipeline =
        Pipeline::new(Box::new(Grid), Box::new(SameId), Box::new(Ident)).with_min_inliers(4);
    let dir = tempfile::tempdir().unwrap();
    let cache = dir.path().join("report.pairs.jsonl");
    let o = EvalOptions {
        thresholds: (1..=10).map(f64::from).collect(),
        reference_compat: false,
        protocol: EvalProtocol::Native,
        classical: ClassicalExtract::default(),
        cache: Some(cache.clone()),
        progress: false,
        meta: ReportMeta {
            label: "grid".into(),
            config: "stub".into(),
            ..ReportMeta::default()
        },
    };
    let calls = Cell::new(0);
    let mut count = |_: usize, _: &MaterialisedPair, _: &xpoint_core::pipeline::Registration| {
        calls.set(calls.get() + 1);
        Ok(())
    };
    let first = evaluate(&pipeline, &ds, &set, &o, &mut count).unwrap();
    assert_eq!((calls.get(), first.pairs), (4, 4));
    for row in &first.table {
        for v in [
            row.repeatability,
            row.matching_score,
            row.homography_accuracy,
            row.nn_map,
            row.precision,
            row.recall,
        ]
        .into_iter()
        .flatten()
        {
            assert!((0.0..=1.0).contains(&v), "{row:?}");
        }
    }
    // Descriptor metrics are measured; the share of correct matches can only grow with the
    // threshold (NN-mAP and recall need not: n_gt grows too).
    let precision: Vec<f64> = first.table.iter().map(|r| r.precision.unwrap()).collect();
    assert!(precision.windows(2).all(|w| w[0] <= w[1]), "{precision:?}");
    assert!(first.table.iter().all(|r| r.nn_map.is_some()));
    assert!(first.table[9].nn_map.unwrap() > 0.0);
    // The accuracy can only grow with the threshold.
    let acc = first.accuracy_curve();
    assert_eq!(acc.len(), 10);
    assert!(acc.windows(2).all(|w| w[0].1 <= w[1].1));
    // A rerun evaluates nothing and reports the same.
    let again = evaluate(&pipeline, &ds, &set, &o, &mut count).unwrap();
    assert_eq!((calls.get(), &again), (4, &first));
    // Kill mid-write: drop the last line's tail; only that pair is redone.
    let text = std::fs::read_to_string(&cache).unwrap();
    std::fs::write(&cache, &text[..text.len() - 10]).unwrap();
    let resumed = evaluate(&pipeline, &ds, &set, &o, &mut count).unwrap();
    assert_eq!(calls.get(), 5);
    assert_eq!(resumed.table, first.table);
    assert_eq!(std::fs::read_to_string(&cache).unwrap().lines().count(), 5);
    // Other settings refuse the cache instead of mixing results.
    let other = EvalOptions {
        thresholds: vec![5.0],
        ..o.clone()
    };
    let e = evaluate(&pipeline, &ds, &set, &other, &mut count).unwrap_err();
    assert!(e.to_string().contains("another config"), "{e}");
    // So does the other protocol.
    let reference = EvalOptions {
        protocol: EvalProtocol::Reference,
        ..o.clone()
    };
    let e = evaluate(&pipeline, &ds, &set, &reference, &mut count).unwrap_err();
    assert!(e.to_string().contains("another config"), "{e}");
    // The report round-trips through its file.
    let p = dir.path().join("report.json");
    first.save(&p).unwrap();
    assert_eq!(Report::load(&p).unwrap(), first);
}

#[test]
fn small_pairs_are_upscaled_before_the_crop_when_asked() {
    // 60x40 pairs cannot hold a 64x48 crop; upscaled to a short side of 48 they are 72x48.
    let ds = Mem::new(2, (60, 40));
    assert!(TestSet::generate(&ds, "mem", &opts(2, 0)).is_err());
    let o = TestSetOptions {
        upscale_to: 48,
        ..opts(2, 0)
    };
    let set = TestSet::generate(&ds, "mem", &o).unwrap();
    assert_eq!(set.upscale_to, 48);
    for p in &set.pairs {
        assert!(p.crop.x + p.crop.width <= 72 && p.crop.y + p.crop.height <= 48);
    }
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("set.json");
    set.save(&path).unwrap();
    let back = TestSet::load(&path).unwrap();
    assert_eq!(back, set);
    let pair = back.materialise(0, &ds).unwrap();
    assert_eq!((pair.first.width(), pair.first.height()), (64, 48));
    // The crop is taken from the upscaled image: its pixels are the resized ones.
    let loaded = ds.load(&set.pairs[0].name).unwrap();
    let (plain, image) = match set.pairs[0].warped {
        Slot::First => (&loaded.second, &pair.second),
        Slot::Second => (&loaded.first, &pair.first),
    };
    let full = crate::train::upscale::resize_bilinear(plain, 72, 48).unwrap();
    let c = &set.pairs[0].crop;
    for (x, y) in [(0, 0), (3, 5), (63, 47)] {
        assert_eq!(image.get(x, y, 0), full.get(c.x + x, c.y + y, 0));
    }
    // Sets written without the key read as "off".
    let text = std::fs::read_to_string(&path)
        .unwrap()
        .replace("\"upscale_to\": 48,", "");
    std::fs::write(&path, text).unwrap();
    assert_eq!(TestSet::load(&path).unwrap().upscale_to, 0);
}
