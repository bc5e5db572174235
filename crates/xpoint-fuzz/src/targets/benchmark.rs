//! Benchmark lists (`pairs.json` of `xpoint make-benchmark`) as `xpoint eval --benchmark`
//! reads them: loaded and checked, then every pair registered and scored by the real loop,
//! with stub components (registration itself is not what is fuzzed here).

use std::path::Path;

use xpoint_core::pipeline::Pipeline;
use xpoint_core::traits::{Detector, Estimate, Matcher, Rejector};
use xpoint_core::{Features, Homography, Image, Keypoint, Match, Matches, Point, Result};
use xpoint_train::eval::benchmark::{
    evaluate_benchmark, Benchmark, BenchmarkOptions, BenchmarkReport,
};

use super::test_set::ramp;

/// The images the seed lists name: `first/{a,b}.png` and `second/{a,b}.png`.
pub(super) fn setup(dir: &Path) -> std::io::Result<()> {
    let io = |e: xpoint_core::Error| std::io::Error::other(e.to_string());
    for (k, stem) in ["a", "b"].into_iter().enumerate() {
        for (slot, shift) in [("first", 0), ("second", 1)] {
            std::fs::create_dir_all(dir.join(slot))?;
            let img = ramp(k + shift).map_err(io)?;
            img.save_png(dir.join(slot).join(format!("{stem}.png")))
                .map_err(io)?;
        }
    }
    Ok(())
}

/// Six fixed keypoints.
#[derive(Debug)]
struct Fixed;

impl Detector for Fixed {
    fn detect(&self, _: &Image) -> Result<Features> {
        let kps = (0..6)
            .map(|i| Keypoint::new(4.0 + 6.0 * i as f32, 3.0 + 5.0 * i as f32, 1.0))
            .collect();
        Features::new(kps, None)
    }
}

/// Keypoint `i` with keypoint `i`.
#[derive(Debug)]
struct InOrder;

impl Matcher for InOrder {
    fn match_features(&self, a: &Features, b: &Features) -> Result<Matches> {
        let matches = (0..a.len().min(b.len()))
            .map(|i| Match {
                query: i,
                train: i,
                distance: 0.0,
            })
            .collect();
        Ok(Matches { matches })
    }
}

/// A fixed shift, every correspondence an inlier: a homography to score.
#[derive(Debug)]
struct Shift;

impl Rejector for Shift {
    fn estimate(&self, src: &[Point], _: &[Point]) -> Result<Estimate> {
        let h = Homography::from_rows([[1.0, 0.0, 1.5], [0.0, 1.0, -0.5], [0.0, 0.0, 1.0]])?;
        Ok(Estimate {
            homography: Some(h),
            inliers: vec![true; src.len()],
            iterations: 1,
            reason: None,
        })
    }
}

pub(super) fn run(_: &[u8], path: &Path) -> bool {
    let Some(dir) = path.parent() else {
        return false;
    };
    let Ok(bench) = Benchmark::load(dir) else {
        return false;
    };
    let pipeline =
        Pipeline::new(Box::new(Fixed), Box::new(InOrder), Box::new(Shift)).with_min_inliers(0);
    let opts = BenchmarkOptions::default();
    let Ok(report) = evaluate_benchmark(&pipeline, &bench, &opts, &mut |_, _, _| Ok(())) else {
        return true;
    };
    // Reports are read back by `--compare`.
    let saved = dir.join("report.json");
    if report.save(&saved).is_ok() {
        if let Err(e) = BenchmarkReport::load(&saved) {
            panic!("a written benchmark report does not read back: {e}");
        }
    }
    true
}
