//! `make-benchmark`: whole-image registration pairs from aligned pairs, one image of each
//! warped by a seeded homography of the range real registration meets.

use std::path::{Path, PathBuf};

use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Homography, Result};
use xpoint_geometry::warp::{warp_perspective, Border, Interpolation};
use xpoint_geometry::{sample_centred_homography, WarpRange};

use super::spec::{Benchmark, BenchmarkPair, PAIRS_FILE};
use crate::data::{split_names, PairDataset};

/// The record of how a benchmark was made, written beside `pairs.json`.
pub const SOURCE_FILE: &str = "source.json";

/// How [`make_benchmark`] draws a benchmark.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MakeBenchmarkOptions {
    /// Number of pairs, a seeded random subset kept in dataset order (`None`: every pair).
    pub pairs: Option<usize>,
    /// Seed of the one stream the subset and the warps are drawn from.
    pub seed: u64,
    /// The warp range.
    pub range: WarpRange,
    /// Pair names never to take (for example the pairs a model trains on).
    pub exclude: Vec<String>,
    /// Take only the test part of the seeded train/test split with this test fraction (the
    /// split `xpoint ablate` makes with the same seed), so a model trained on the other
    /// part is measured on pairs it never saw.
    pub split: Option<f64>,
}

#[derive(Serialize)]
struct Source<'a> {
    dataset: &'a str,
    modalities: [String; 2],
    options: &'a MakeBenchmarkOptions,
}

/// Writes `out/first/NAME.png`, `out/second/NAME.png`, `out/pairs.json` and
/// `out/source.json`. Pairs alternate, in dataset order, between a warped second image
/// (`H = G`) and a warped first image (`H = G⁻¹`), where `G` is drawn for that image's size;
/// warps are bilinear with a zero border, at full resolution. One ChaCha8 stream seeded by
/// `opts.seed` draws the subset order, then each chosen pair's `G` in dataset order (the
/// split, when asked for, has its own stream from the same seed).
pub fn make_benchmark(
    dataset: &dyn PairDataset,
    dataset_path: &str,
    out: &Path,
    opts: &MakeBenchmarkOptions,
) -> Result<Benchmark> {
    opts.range.validate()?;
    let held_out = match opts.split {
        Some(f) => split_names(dataset, f, opts.seed)?.1,
        None => dataset.names().to_vec(),
    };
    let mut names: Vec<&String> = held_out
        .iter()
        .filter(|n| !opts.exclude.contains(n))
        .collect();
    let want = opts.pairs.unwrap_or(names.len());
    if want == 0 || want > names.len() {
        return Err(Error::invalid(
            "pairs",
            want,
            format!(
                "{dataset_path} offers {} pairs (after {} excluded)",
                names.len(),
                held_out.len() - names.len()
            ),
        ));
    }
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed);
    if opts.pairs.is_some() {
        names.shuffle(&mut rng);
        names.truncate(want);
        names.sort();
    }
    let mut pairs = Vec::with_capacity(names.len());
    for (i, name) in names.into_iter().enumerate() {
        let pair = dataset.load(name)?;
        let (w, h) = (pair.first.width(), pair.first.height());
        let g = sample_centred_homography(w, h, &opts.range, &mut rng)
            .map_err(|e| Error::msg(format!("pair {name}: {e}")))?;
        let warp = |img| {
            warp_perspective(
                img,
                &g,
                w,
                h,
                Interpolation::Bilinear,
                Border::Constant(0.0),
            )
        };
        let (first, second, truth) = if i % 2 == 0 {
            (pair.first, warp(&pair.second)?, g)
        } else {
            (warp(&pair.first)?, pair.second, g.inverse())
        };
        let stem = Path::new(name)
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| name.clone());
        let rel = |slot: &str| PathBuf::from(slot).join(format!("{stem}.png"));
        first.save_png(out.join(rel("first")))?;
        second.save_png(out.join(rel("second")))?;
        pairs.push(BenchmarkPair {
            name: name.clone(),
            first: rel("first"),
            second: rel("second"),
            h: Some(normalised(&truth).to_rows()),
            first_points: None,
            second_points: None,
        });
    }
    let source = Source {
        dataset: dataset_path,
        modalities: dataset.modalities(),
        options: opts,
    };
    xpoint_core::io::write_json_atomic(out.join(SOURCE_FILE), &source)?;
    xpoint_core::io::write_json_atomic(out.join(PAIRS_FILE), &pairs)?;
    Benchmark::load(out)
}

/// `h` scaled so that its last entry is 1 (it is near 1 for this range).
fn normalised(h: &Homography) -> Homography {
    let m = h.matrix();
    Homography::checked(m / m[(2, 2)]).unwrap_or(*h)
}
