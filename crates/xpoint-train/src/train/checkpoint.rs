//! Training checkpoints: `RUN/checkpoints/step-NNNNNNNN/` holds the model weights
//! (`weights.safetensors`), the optimiser moments (`optimizer.safetensors`) and the rest of the
//! state (`state.json`: step, data position, RNG). A checkpoint is written into a temporary
//! folder that is renamed into place, so a kill never leaves a half-written one; the newest
//! `keep` are kept. Folders ending in `.tmp` are unfinished writes or removals of a killed run
//! and are cleared by the next save.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{Device, Tensor};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Result};
use xpoint_nn::{Adam, ParamStore};

/// A ChaCha RNG's exact position.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    /// The 32-byte seed.
    pub seed: [u8; 32],
    /// The stream.
    pub stream: u64,
    /// The word position (decimal: JSON numbers cannot hold a u128 exactly).
    pub word_pos: String,
}

impl RngState {
    /// Captures `rng`.
    pub fn of(rng: &ChaCha8Rng) -> Self {
        RngState {
            seed: rng.get_seed(),
            stream: rng.get_stream(),
            word_pos: rng.get_word_pos().to_string(),
        }
    }

    /// The RNG at this position.
    pub fn restore(&self) -> Result<ChaCha8Rng> {
        use rand::SeedableRng;
        let pos: u128 = self
            .word_pos
            .parse()
            .map_err(|_| Error::invalid("rng.word_pos", &self.word_pos, "must be an integer"))?;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(pos);
        Ok(rng)
    }
}

/// Everything but tensors needed to continue a run exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainState {
    /// Optimiser steps done.
    pub step: usize,
    /// Epoch of the next batch.
    pub epoch: usize,
    /// Position of the next pair in that epoch's order.
    pub position: usize,
    /// The sample RNG.
    pub rng: RngState,
    /// Seconds of training so far.
    pub seconds: f64,
}

const STATE: &str = "state.json";
const WEIGHTS: &str = "weights.safetensors";
const OPTIM: &str = "optimizer.safetensors";

fn dir_of(run: &Path, step: usize) -> PathBuf {
    run.join("checkpoints").join(format!("step-{step:08}"))
}

/// Writes a checkpoint of `state` and prunes all but the newest `keep`. Returns its folder.
pub fn save(
    run: &Path,
    state: &TrainState,
    store: &ParamStore,
    names: &[String],
    opt: &Adam,
    keep: usize,
) -> Result<PathBuf> {
    let dir = dir_of(run, state.step);
    let tmp = dir.with_extension("tmp");
    remove_unfinished(&run.join("checkpoints"))?;
    std::fs::create_dir_all(&tmp).map_err(|e| Error::io(&tmp, e))?;
    store.save(&tmp.join(WEIGHTS))?;
    let mut map = HashMap::new();
    for (name, (m, v)) in names.iter().zip(opt.moments()) {
        map.insert(format!("m.{name}"), m.clone());
        map.insert(format!("v.{name}"), v.clone());
    }
    let path = tmp.join(OPTIM);
    candle_core::safetensors::save(&map, &path)
        .map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
    xpoint_core::io::write_json_atomic(tmp.join(STATE), state)?;
    // A checkpoint of this step (a resumed run saving its last step again) is moved aside
    // whole before it is removed, never removed in place.
    let replaced = dir.with_extension("replaced.tmp");
    let had = dir.exists();
    if had {
        std::fs::rename(&dir, &replaced).map_err(|e| Error::io(&dir, e))?;
    }
    std::fs::rename(&tmp, &dir).map_err(|e| Error::io(&dir, e))?;
    if had {
        std::fs::remove_dir_all(&replaced).map_err(|e| Error::io(&replaced, e))?;
    }
    let all = list(run)?;
    for (_, old) in all.iter().take(all.len().saturating_sub(keep.max(1))) {
        // Renamed first, so that a kill in the middle of the removal leaves a folder that the
        // next save clears rather than a complete-looking checkpoint with missing files.
        let doomed = old.with_extension("tmp");
        std::fs::rename(old, &doomed).map_err(|e| Error::io(old, e))?;
        std::fs::remove_dir_all(&doomed).map_err(|e| Error::io(&doomed, e))?;
    }
    Ok(dir)
}

/// Removes the `*.tmp` folders in `root`: checkpoints that a killed run was writing or
/// removing.
fn remove_unfinished(root: &Path) -> Result<()> {
    if !root.is_dir() {
        return Ok(());
    }
    for e in std::fs::read_dir(root).map_err(|e| Error::io(root, e))? {
        let p = e.map_err(|e| Error::io(root, e))?.path();
        if p.extension().is_some_and(|x| x == "tmp") && p.is_dir() {
            std::fs::remove_dir_all(&p).map_err(|e| Error::io(&p, e))?;
        }
    }
    Ok(())
}

/// Complete checkpoints of a run, oldest first.
pub fn list(run: &Path) -> Result<Vec<(usize, PathBuf)>> {
    let root = run.join("checkpoints");
    if !root.is_dir() {
        return Ok(Vec::new());
    }
    let mut out = Vec::new();
    for e in std::fs::read_dir(&root).map_err(|e| Error::io(&root, e))? {
        let p = e.map_err(|e| Error::io(&root, e))?.path();
        let step = p
            .file_name()
            .and_then(|n| n.to_str())
            .and_then(|n| n.strip_prefix("step-"))
            .and_then(|n| n.parse::<usize>().ok());
        if let Some(step) = step {
            if p.join(STATE).is_file() {
                out.push((step, p));
            }
        }
    }
    out.sort();
    Ok(out)
}

/// Loads the checkpoint in `dir` into the model's store and the optimiser (whose variables
/// are `names`, in order); returns its state.
pub fn load(
    dir: &Path,
    store: &ParamStore,
    names: &[String],
    opt: &mut Adam,
) -> Result<TrainState> {
    let path = dir.join(STATE);
    let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
    let state: TrainState =
        serde_json::from_str(&text).map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
    store.load(&dir.join(WEIGHTS))?;
    let path = dir.join(OPTIM);
    let t = candle_core::safetensors::load(&path, &Device::Cpu)
        .map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
    let get = |k: String| -> Result<Tensor> {
        t.get(&k)
            .cloned()
            .ok_or_else(|| Error::msg(format!("{}: no tensor `{k}`", path.display())))
    };
    let moments = names
        .iter()
        .map(|n| Ok((get(format!("m.{n}"))?, get(format!("v.{n}"))?)))
        .collect::<Result<Vec<_>>>()?;
    opt.restore(state.step, moments)?;
    Ok(state)
}
