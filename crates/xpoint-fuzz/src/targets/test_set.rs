//! Test sets (`xpoint make-test-set` output) as `xpoint eval --test-set` reads them: loaded,
//! then each pair rebuilt (cropped, warped, masked) from the dataset.

use std::path::Path;

use xpoint_core::{Image, Result};
use xpoint_train::data::{ImagePair, PairDataset};
use xpoint_train::eval::TestSet;

/// Pairs rebuilt per file (each costs a warp).
const MATERIALISED_PAIRS: usize = 4;

/// The dataset the seed test sets were drawn from: two 48×40 pairs of smooth ramps.
#[derive(Debug)]
pub struct Ramps {
    names: Vec<String>,
}

impl Ramps {
    /// The two pairs, `a.png` and `b.png`.
    pub fn new() -> Self {
        Ramps {
            names: vec!["a.png".into(), "b.png".into()],
        }
    }
}

impl Default for Ramps {
    fn default() -> Self {
        Self::new()
    }
}

/// A 48×40 gray ramp; `k` varies it between the pair's images.
pub fn ramp(k: usize) -> Result<Image> {
    let (w, h) = (48, 40);
    let data = (0..w * h)
        .map(|i| ((i % w) * (3 + k) + (i / w) * 2) as f32 / 400.0)
        .collect();
    Image::from_gray(w, h, data)
}

impl PairDataset for Ramps {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn modalities(&self) -> [String; 2] {
        ["vis".into(), "ir".into()]
    }

    fn load(&self, name: &str) -> Result<ImagePair> {
        let k = self
            .names
            .iter()
            .position(|n| n == name)
            .ok_or_else(|| xpoint_core::Error::msg(format!("no pair {name}")))?;
        Ok(ImagePair {
            name: name.into(),
            first: ramp(k)?,
            second: ramp(k + 1)?,
        })
    }
}

pub(super) fn run(_: &[u8], path: &Path) -> bool {
    let Ok(set) = TestSet::load(path) else {
        return false;
    };
    let data = Ramps::new();
    for i in 0..set.pairs.len().min(MATERIALISED_PAIRS) {
        let _ = set.materialise(i, &data);
    }
    true
}
