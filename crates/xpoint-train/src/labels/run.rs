//! `xpoint label`: homographic adaptation over a whole dataset, in parallel, resumable and
//! deterministic for a seed whatever the thread count.

use std::path::Path;
use std::sync::Mutex;

use crate::config::LabelsConfig;
use indicatif::{ProgressBar, ProgressStyle};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use xpoint_core::{Error, Result};

use super::adaptation::HomographicAdaptation;
use super::labelset::LabelHeader;
use super::output::LabelOutput;
use crate::data::PairDataset;

/// The random stream of one pair: derived from the run's seed and the pair's name only, so
/// that a pair gets the same homographies whichever thread runs it and whatever ran before.
pub fn pair_rng(seed: u64, name: &str) -> ChaCha8Rng {
    // FNV-1a: a fixed, documented hash (std's hasher may change between Rust releases).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in name.as_bytes() {
        h ^= u64::from(*b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    let mut bytes = [0u8; 32];
    bytes[..8].copy_from_slice(&seed.to_le_bytes());
    bytes[8..16].copy_from_slice(&h.to_le_bytes());
    bytes[16..24].copy_from_slice(&(name.len() as u64).to_le_bytes());
    ChaCha8Rng::from_seed(bytes)
}

/// The header a run of `cfg` on `dataset` writes (and a resumed run must find).
pub fn header_for(cfg: &LabelsConfig, dataset: &dyn PairDataset) -> Result<LabelHeader> {
    let config = serde_json::to_value(cfg)
        .map_err(|e| Error::msg(format!("cannot encode the labels config: {e}")))?;
    Ok(LabelHeader::new(dataset.modalities(), config))
}

/// What a run did.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LabelRunSummary {
    /// Pairs in the dataset.
    pub total: usize,
    /// Pairs already in the file, skipped.
    pub skipped: usize,
    /// Pairs labelled by this run.
    pub labelled: usize,
}

/// Pairs in flight per worker thread: two keep every thread busy while the last pairs of a
/// chunk finish, and bound memory.
pub const PAIRS_PER_THREAD: usize = 2;

/// Pairs that [`label_dataset`] holds at once on the current rayon pool:
/// [`PAIRS_PER_THREAD`] × threads.
pub fn pairs_in_flight() -> usize {
    PAIRS_PER_THREAD * rayon::current_num_threads().max(1)
}

/// Labels every pair of `dataset` not yet in `out`, appending one line per pair as each
/// finishes (see [`super::labelset`] for the format; an `.h5`/`.hdf5` `out` is the
/// reference's layout, written as [`super::output`] describes). Runs on the current rayon pool; shows a
/// progress bar on a terminal when `progress` is set. The first failing pair stops the run
/// (pairs finished before stay in the file) and the error names it.
///
/// Memory is bounded by the pairs in flight, not by the dataset: pairs are taken a chunk of
/// [`pairs_in_flight`] at a time, each written out and dropped as it finishes, and a resumed
/// run reads only the names already in the file.
pub fn label_dataset(
    dataset: &dyn PairDataset,
    adaptation: &HomographicAdaptation,
    header: &LabelHeader,
    seed: u64,
    out: &Path,
    progress: bool,
) -> Result<LabelRunSummary> {
    let output = LabelOutput::new(out);
    let (writer, existing) = output.open(header)?;
    let todo: Vec<&String> = dataset
        .names()
        .iter()
        .filter(|n| !existing.contains(n.as_str()))
        .collect();
    let total = dataset.names().len();
    let skipped = total - todo.len();
    let bar = if progress {
        ProgressBar::new(total as u64)
    } else {
        ProgressBar::hidden()
    };
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} pairs, {per_sec}, eta {eta} {msg}")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    bar.set_position(skipped as u64);
    let writer = Mutex::new(writer);
    // A chunk at a time: within one, a worker waiting on a pair's views may start another
    // pair of the chunk (rayon's work stealing), but never one beyond it.
    let result = todo.chunks(pairs_in_flight()).try_for_each(|chunk| {
        chunk.par_iter().try_for_each(|name| {
            let pair = dataset.load(name)?;
            let mut rng = pair_rng(seed, name);
            let labels = adaptation
                .label(name, &pair.first, &pair.second, &mut rng)
                .map_err(|e| Error::msg(format!("pair {name}: {e}")))?;
            writer
                .lock()
                .map_err(|_| Error::msg("label writer poisoned by an earlier failure"))?
                .append(&labels)?;
            bar.inc(1);
            Ok::<(), Error>(())
        })
    });
    bar.finish_and_clear();
    drop(writer);
    output.finish(header, result)?;
    Ok(LabelRunSummary {
        total,
        skipped,
        labelled: todo.len(),
    })
}
