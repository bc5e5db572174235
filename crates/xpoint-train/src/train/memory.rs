//! The memory check before the first training step: the peak memory of a step estimated from
//! the config and compared with the memory the machine has available, so that a batch or crop
//! too big for it is refused with the numbers instead of the process being killed.
//!
//! The estimate, in bytes (all tensors `f32`):
//!
//! ```text
//! peak = BASE + 4·P·STATE_FLOATS + max(activations, 4·P·CHECKPOINT_FLOATS)
//! activations = 4·MARGIN·(2·B·H·W·(encoder + heads) + 3·B·n² + 3·B·m²)
//! ```
//!
//! with `P` trainable parameters, `B` the batch, `H×W` the crop, `encoder` and `heads` the
//! floats each keeps for the backward pass per input pixel (from their widths, depths and
//! strides: [`encoder_floats_per_pixel`], [`heads_floats_per_pixel`]), `n = H/8·W/8` the
//! descriptor cells (the dense hinge loss holds `B×n×n` products and their gradient) and `m`
//! the homography head's pooled cells (its cost volume). The per-encoder factors were
//! calibrated on the peak RSS of real runs of the CNN, SwinV2-T and VMamba-T at batches 1–8
//! and crops 64²–256² (docs/performance.md, "Memory bounds"; the runs are a test below):
//! every estimate is above its run, by 9–14 % where the activations dominate and by up to
//! 80 % for small steps of large models, where a checkpoint's copies are counted in full.

use serde_json::Value;
use xpoint_core::{Error, Result};
use xpoint_model::ModelConfig;

use crate::config::TrainConfig;

/// The process before training: binary, thread pools, data loading.
const BASE: f64 = 64e6;
/// Floats per trainable parameter during a step: the value, its gradient, Adam's two moments
/// and the update's temporaries.
const STATE_FLOATS: f64 = 6.0;
/// Floats per parameter that writing a checkpoint adds (copies and encoded files), at a
/// moment when the step's activations are freed.
const CHECKPOINT_FLOATS: f64 = 11.0;
/// Headroom on the activations over the calibration runs.
const MARGIN: f64 = 1.2;
/// Floats per pixel of an encoder type this module does not know (a plugin): the largest of
/// the built-in encoders at their defaults.
const UNKNOWN_ENCODER: f64 = 1200.0;

/// A training step's estimated peak memory.
#[derive(Clone, Debug, PartialEq)]
pub struct MemoryEstimate {
    /// Trainable parameters.
    pub parameters: usize,
    /// Bytes of parameters, gradients and optimiser state.
    pub state_bytes: f64,
    /// Bytes of one forward and backward pass's activations.
    pub activation_bytes: f64,
    /// The estimated peak in bytes.
    pub total_bytes: f64,
}

impl MemoryEstimate {
    /// The estimate for `model` with `parameters` trainable parameters, trained with `cfg` on
    /// crops of `crop = (height, width)` (as floored to the encoder's input multiple).
    pub fn of(
        model: &ModelConfig,
        parameters: usize,
        cfg: &TrainConfig,
        crop: (usize, usize),
    ) -> Result<Self> {
        let encoder = serde_json::to_value(&model.encoder)
            .map_err(|e| Error::msg(format!("cannot encode the encoder config: {e}")))?;
        let heads = serde_json::to_value(&model.heads)
            .map_err(|e| Error::msg(format!("cannot encode the heads config: {e}")))?;
        let (h, w) = (crop.0 as f64, crop.1 as f64);
        let b = cfg.batch_size as f64;
        let per_pixel = encoder_floats_per_pixel(&encoder) + heads_floats_per_pixel(&heads);
        let cells = (h / 8.0) * (w / 8.0);
        let pooled = if heads.get("homography").is_some_and(|v| !v.is_null()) {
            (h / 16.0) * (w / 16.0)
        } else {
            0.0
        };
        let floats = 2.0 * b * h * w * per_pixel + 3.0 * b * (cells * cells + pooled * pooled);
        let activation_bytes = 4.0 * MARGIN * floats;
        let p = parameters as f64;
        // Gradient accumulation keeps one more gradient set between passes.
        let extra = if cfg.accumulate > 1 { 1.0 } else { 0.0 };
        let state_bytes = 4.0 * p * (STATE_FLOATS + extra);
        let total_bytes = BASE + state_bytes + activation_bytes.max(4.0 * p * CHECKPOINT_FLOATS);
        Ok(MemoryEstimate {
            parameters,
            state_bytes,
            activation_bytes,
            total_bytes,
        })
    }

    /// Errors when the estimate exceeds `available` bytes, naming the batch, the crop, both
    /// amounts and the ways out; passes when `available` is unknown.
    pub fn check(
        &self,
        cfg: &TrainConfig,
        crop: (usize, usize),
        available: Option<u64>,
    ) -> Result<()> {
        let Some(available) = available else {
            return Ok(());
        };
        if self.total_bytes <= available as f64 {
            return Ok(());
        }
        let gb = |b: f64| b / 1e9;
        let smaller = (cfg.batch_size / 2).max(1);
        Err(Error::msg(format!(
            "train.batch_size {} with train.crop [{}, {}] needs about {:.1} GB per training step \
             ({} parameters with gradients and Adam state: {:.1} GB; activations: {:.1} GB), \
             but this machine has {:.1} GB available; use a smaller train.batch_size or \
             train.crop, or keep the effective batch with train.accumulate (batch_size: \
             {smaller}, accumulate: {}), or set train.memory_check: false to start anyway",
            cfg.batch_size,
            crop.0,
            crop.1,
            gb(self.total_bytes),
            self.parameters,
            gb(self.state_bytes),
            gb(self.activation_bytes),
            gb(available as f64),
            cfg.accumulate * cfg.batch_size.div_ceil(smaller),
        )))
    }
}

/// The check as a run makes it before its first step: the estimate, refused when it exceeds
/// `available` bytes (see [`MemoryEstimate::check`]); skipped, `None`, with
/// `train.memory_check: false`.
pub fn check_training_memory(
    model: &ModelConfig,
    parameters: usize,
    cfg: &TrainConfig,
    crop: (usize, usize),
    available: Option<u64>,
) -> Result<Option<MemoryEstimate>> {
    if !cfg.memory_check {
        return Ok(None);
    }
    let estimate = MemoryEstimate::of(model, parameters, cfg, crop)?;
    estimate.check(cfg, crop, available)?;
    Ok(Some(estimate))
}

/// The memory the machine can give a new process without swapping: `MemAvailable` of
/// `/proc/meminfo` (Linux), in bytes; `None` where it cannot be read.
pub fn available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    parse_mem_available(&text)
}

fn parse_mem_available(meminfo: &str) -> Option<u64> {
    let line = meminfo.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kb: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    Some(kb * 1024)
}

fn num(v: &Value, key: &str, default: f64) -> f64 {
    v.get(key).and_then(Value::as_f64).unwrap_or(default)
}

fn list(v: &Value, key: &str, default: &[f64]) -> Vec<f64> {
    v.get(key)
        .and_then(Value::as_array)
        .map(|a| a.iter().filter_map(Value::as_f64).collect())
        .unwrap_or_else(|| default.to_vec())
}

/// Floats an encoder keeps per input pixel of one image for the backward pass, calibrated:
/// the sum over its layers of width × blocks ÷ the stage's area reduction, times the type's
/// factor (from the calibration runs).
pub fn encoder_floats_per_pixel(encoder: &Value) -> f64 {
    let ty = encoder.get("type").and_then(Value::as_str).unwrap_or("");
    match ty {
        // Two conv units per stage, a 2×2 pool between stages.
        "cnn" => {
            let c = list(encoder, "channels", &[1.0, 64.0, 64.0, 128.0, 128.0]);
            let widths: f64 = c
                .iter()
                .skip(1)
                .enumerate()
                .map(|(s, &ch)| 2.0 * ch / 4f64.powi(s as i32))
                .sum();
            2.47 * widths
        }
        // Tokens at 1/patch², stage i at width D·2^i: per block the norms, projections and
        // MLP (about (6 + 2·mlp_ratio)·C) and the window attention maps (3·heads·window²).
        "swin" | "swin_v2" => {
            let p = num(encoder, "patch_size", 4.0);
            let d = num(encoder, "embed_dim", 96.0);
            let r = num(encoder, "mlp_ratio", 4.0);
            let ws = num(encoder, "window_size", 8.0);
            let depths = list(encoder, "depths", &[2.0, 2.0, 6.0, 2.0]);
            let heads = list(encoder, "num_heads", &[3.0, 6.0, 12.0, 24.0]);
            let widths: f64 = depths
                .iter()
                .enumerate()
                .map(|(i, &n)| {
                    let c = d * 2f64.powi(i as i32);
                    let h = heads.get(i).copied().unwrap_or(1.0);
                    n * ((6.0 + 2.0 * r) * c + 3.0 * h * ws * ws) / (p * p * 4f64.powi(i as i32))
                })
                .sum();
            0.94 * widths
        }
        // Tokens at 1/16, stage i at width D·2^i: norms, projections and MLP, and the four
        // scan directions over the inner width with their states.
        "vmamba" => {
            let d = num(encoder, "embed_dim", 96.0);
            let r = num(encoder, "mlp_ratio", 4.0);
            let e = num(encoder, "ssm_ratio", 1.0);
            let n = num(encoder, "d_state", 1.0);
            let depths = list(encoder, "depths", &[2.0, 2.0, 2.0, 2.0]);
            let widths: f64 = depths
                .iter()
                .enumerate()
                .map(|(i, &k)| {
                    let c = d * 2f64.powi(i as i32);
                    k * (6.0 + 2.0 * r + 4.0 * e * (2.0 + n)) * c / (16.0 * 4f64.powi(i as i32))
                })
                .sum();
            1.85 * widths
        }
        _ => UNKNOWN_ENCODER,
    }
}

/// Floats the heads keep per input pixel of one image: their layers at the 8×8 cells.
pub fn heads_floats_per_pixel(heads: &Value) -> f64 {
    let ip = heads.get("interest_point").unwrap_or(&Value::Null);
    let desc = heads.get("descriptor").unwrap_or(&Value::Null);
    let mut cell = 2.0 * num(ip, "hidden", 256.0) + 3.0 * 65.0;
    cell += 2.0 * num(desc, "hidden", 256.0) + 3.0 * num(desc, "dim", 256.0);
    if let Some(hom) = heads.get("homography").filter(|v| !v.is_null()) {
        cell += 3.0 * list(hom, "channels", &[96.0, 192.0]).iter().sum::<f64>();
    }
    cell / 64.0
}

#[cfg(test)]
mod tests;
