//! The benchmark folder: `pairs.json`, a list of pairs with paths relative to the folder, a
//! true homography and/or corresponding landmarks.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Homography, Point, Result};

/// The file that lists a benchmark's pairs.
pub const PAIRS_FILE: &str = "pairs.json";

/// One pair of a benchmark.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BenchmarkPair {
    /// A name unique in the benchmark (for made benchmarks, the source pair's name).
    pub name: String,
    /// The first image, relative to the benchmark folder.
    pub first: PathBuf,
    /// The second image, relative to the benchmark folder.
    pub second: PathBuf,
    /// The true homography, pixels of `first` → pixels of `second`, row-major.
    #[serde(rename = "H", default, skip_serializing_if = "Option::is_none")]
    pub h: Option<[[f64; 3]; 3]>,
    /// Landmarks in `first`, `(x, y)` pixels.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub first_points: Option<Vec<[f64; 2]>>,
    /// Their partners in `second`, in the same order.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub second_points: Option<Vec<[f64; 2]>>,
}

/// What a pair is scored against.
#[derive(Clone, Debug, PartialEq)]
pub enum GroundTruth {
    /// RMSE of `H_est(first)` against `second` (the ReDFeat protocol).
    Landmarks {
        /// Landmarks in the first image.
        first: Vec<Point>,
        /// Their partners in the second image.
        second: Vec<Point>,
    },
    /// Mean distance of `H_est` against `H` at the first image's corners.
    Homography(Homography),
}

impl BenchmarkPair {
    /// The ground truth: landmarks when there are at least `min_landmarks`, else `H`. Errors
    /// name the pair when neither is usable or the lists are malformed.
    pub fn ground_truth(&self, min_landmarks: usize) -> Result<GroundTruth> {
        let err = |what: String| Error::msg(format!("pair {}: {what}", self.name));
        let pts = |v: &[[f64; 2]]| v.iter().map(|&[x, y]| Point::new(x, y)).collect::<Vec<_>>();
        match (&self.first_points, &self.second_points) {
            (Some(a), Some(b)) if a.len() != b.len() => {
                return Err(err(format!(
                    "{} first_points but {} second_points",
                    a.len(),
                    b.len()
                )))
            }
            (Some(a), Some(b)) => {
                let (a, b) = (pts(a), pts(b));
                if !a.iter().chain(&b).all(Point::is_finite) {
                    return Err(err("non-finite landmark coordinates".into()));
                }
                if a.len() >= min_landmarks.max(1) {
                    return Ok(GroundTruth::Landmarks {
                        first: a,
                        second: b,
                    });
                }
            }
            (None, None) => {}
            _ => {
                return Err(err(
                    "first_points and second_points come together or not at all".into(),
                ))
            }
        }
        match self.h {
            Some(rows) => Homography::from_rows(rows)
                .map(GroundTruth::Homography)
                .map_err(|e| err(format!("H: {e}"))),
            None => Err(err(format!(
                "has neither H nor {} landmarks",
                min_landmarks.max(1)
            ))),
        }
    }
}

/// A benchmark read from its folder.
#[derive(Clone, Debug, PartialEq)]
pub struct Benchmark {
    /// The folder the paths are relative to.
    pub dir: PathBuf,
    /// The pairs, in file order.
    pub pairs: Vec<BenchmarkPair>,
}

impl Benchmark {
    /// Reads `DIR/pairs.json` and checks it: at least one pair, unique names, relative paths
    /// to files that exist. Errors name the file and the pair.
    pub fn load(dir: impl AsRef<Path>) -> Result<Benchmark> {
        let dir = dir.as_ref().to_path_buf();
        let file = dir.join(PAIRS_FILE);
        let text = std::fs::read_to_string(&file).map_err(|e| Error::io(&file, e))?;
        let pairs: Vec<BenchmarkPair> = serde_json::from_str(&text).map_err(|e| {
            Error::msg(format!(
                "{}: not a benchmark pair list: {e}",
                file.display()
            ))
        })?;
        let bench = Benchmark { dir, pairs };
        bench
            .validate()
            .map_err(|e| Error::msg(format!("{}: {e}", file.display())))?;
        Ok(bench)
    }

    /// The checks of [`Benchmark::load`].
    pub fn validate(&self) -> Result<()> {
        if self.pairs.is_empty() {
            return Err(Error::msg("the benchmark has no pairs"));
        }
        let mut seen = BTreeSet::new();
        for p in &self.pairs {
            if !seen.insert(p.name.as_str()) {
                return Err(Error::msg(format!("pair {} appears twice", p.name)));
            }
            for rel in [&p.first, &p.second] {
                if rel.is_absolute() {
                    return Err(Error::msg(format!(
                        "pair {}: {} must be relative to the benchmark folder",
                        p.name,
                        rel.display()
                    )));
                }
                let path = self.dir.join(rel);
                if !path.is_file() {
                    return Err(Error::msg(format!(
                        "pair {}: {} does not exist",
                        p.name,
                        path.display()
                    )));
                }
            }
        }
        Ok(())
    }

    /// The names of the benchmark's pairs (for keeping them out of training).
    pub fn names(&self) -> Vec<String> {
        self.pairs.iter().map(|p| p.name.clone()).collect()
    }
}
