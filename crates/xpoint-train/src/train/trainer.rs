//! The training loop (fidelity §6.3): batches of augmented pairs, the XPoint loss (fidelity §5:
//! `L = L_det(1) + L_det(2) + λ·L_desc + γ·L_hom`), Adam/AdamW with a schedule and gradient
//! accumulation, a seeded validation split, checkpoints with exact resumption, a metrics log
//! and plot, and a stop file (`RUN/STOP`) that checkpoints and ends the run.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use crate::config::{LrScheduleConfig, TrainConfig};
use candle_core::backprop::GradStore;
use candle_core::{Tensor, Var};
use indicatif::{ProgressBar, ProgressStyle};
use rand::seq::SliceRandom;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;
use xpoint_core::{Error, Result};
use xpoint_model::{PairOutputs, XPointModel};
use xpoint_nn::Mode;
use xpoint_nn::{Adam, AdamConfig, LrSchedule};

use super::checkpoint::{self, RngState, TrainState};
use super::metrics::{MetricsLog, MetricsRecord};
use super::sample::{collate, Batch, SampleBuilder};
use crate::data::PairDataset;
use crate::labels::LabelSet;

/// How a run is driven (beside its config).
#[derive(Clone, Debug, Default)]
pub struct TrainOptions {
    /// The run folder (checkpoints, metrics, plot, final weights).
    pub out: PathBuf,
    /// Continue from the newest checkpoint in `out`.
    pub resume: bool,
    /// Show a progress bar.
    pub progress: bool,
    /// Set (by a Ctrl-C handler) to checkpoint and stop after the step in flight, as the stop
    /// file does.
    pub interrupt: Option<Arc<AtomicBool>>,
}

/// What a run did.
#[derive(Clone, Debug, PartialEq)]
pub struct TrainSummary {
    /// Optimiser steps done in total.
    pub steps: usize,
    /// The step the run started from (0, or the checkpoint's).
    pub resumed_from: usize,
    /// Whether it ended on the stop file before its last step.
    pub stopped: bool,
    /// Total loss of the last step.
    pub last_loss: Option<f64>,
}

/// The loss and its parts for one batch.
struct Losses {
    total: Tensor,
    parts: [f64; 6],
    hom: Option<f64>,
}

/// A training run over a model, a dataset and its labels.
pub struct Trainer<'a> {
    model: &'a XPointModel,
    cfg: TrainConfig,
    data: &'a dyn PairDataset,
    labels: &'a LabelSet,
    builder: SampleBuilder,
    train: Vec<String>,
    val: Vec<String>,
    names: Vec<String>,
    vars: Vec<Var>,
    opt: Adam,
}

impl<'a> Trainer<'a> {
    /// Prepares a run; every training pair must have labels.
    pub fn new(
        model: &'a XPointModel,
        cfg: &TrainConfig,
        data: &'a dyn PairDataset,
        labels: &'a LabelSet,
    ) -> Result<Self> {
        let builder = SampleBuilder::new(
            cfg,
            model.encoder().input_multiple(),
            model.homography().is_some(),
        )?;
        labels.check_covers(data.names().iter().map(String::as_str))?;
        // The validation split: a seeded shuffle of the sorted names.
        let mut all = data.names().to_vec();
        all.sort();
        all.shuffle(&mut stream(cfg.seed, 2));
        let n_val = (all.len() as f64 * cfg.validation_fraction).round() as usize;
        let train = all.split_off(n_val);
        if train.is_empty() {
            return Err(Error::msg(
                "no training pairs (empty dataset or all held out)",
            ));
        }
        let (names, vars): (Vec<String>, Vec<Var>) = model.store().trainable()?.into_iter().unzip();
        let opt = Adam::new(
            vars.clone(),
            AdamConfig {
                lr: cfg.lr,
                weight_decay: cfg.weight_decay,
                decoupled: cfg.decoupled_weight_decay,
                ..Default::default()
            },
        )?;
        Ok(Trainer {
            model,
            cfg: cfg.clone(),
            data,
            labels,
            builder,
            train,
            val: all,
            names,
            vars,
            opt,
        })
    }

    /// The memory check before the first step (see [`super::memory`]): the estimated peak of
    /// a step of `model` (the config this trainer's model was built from), refused when it
    /// exceeds `available` bytes; `None` when `train.memory_check` is off.
    pub fn check_memory(
        &self,
        model: &xpoint_model::ModelConfig,
        available: Option<u64>,
    ) -> Result<Option<super::MemoryEstimate>> {
        let parameters = self.vars.iter().map(|v| v.as_tensor().elem_count()).sum();
        let crop = self.builder.crop_size();
        super::memory::check_training_memory(model, parameters, &self.cfg, crop, available)
    }

    /// Optimiser steps of the whole run.
    pub fn total_steps(&self) -> usize {
        self.cfg
            .steps
            .unwrap_or_else(|| self.cfg.epochs * self.epoch_steps())
    }

    /// Optimiser steps of one pass over the training pairs.
    pub fn epoch_steps(&self) -> usize {
        let per = self.cfg.batch_size * self.cfg.accumulate;
        self.train.len().div_ceil(per)
    }

    /// The held-out pair names.
    pub fn validation_names(&self) -> &[String] {
        &self.val
    }

    fn schedule(&self) -> LrSchedule {
        match self.cfg.lr_schedule {
            LrScheduleConfig::Constant => LrSchedule::Constant,
            LrScheduleConfig::Step { step_size, gamma } => LrSchedule::Step { step_size, gamma },
            LrScheduleConfig::Cosine { min_lr } => LrSchedule::Cosine {
                total: self.total_steps().saturating_sub(self.cfg.warmup_steps),
                min_lr,
            },
            // ExponentialLR stepped per epoch is StepLR with one epoch per decay.
            LrScheduleConfig::Exponential { gamma, every } => LrSchedule::Step {
                step_size: every.unwrap_or_else(|| self.epoch_steps()),
                gamma,
            },
        }
    }

    /// Runs to the last step (or the stop file), checkpointing on the way and at the end, and
    /// writes `final.safetensors` when the last step is reached.
    pub fn run(&mut self, opts: &TrainOptions) -> Result<TrainSummary> {
        let out = &opts.out;
        std::fs::create_dir_all(out).map_err(|e| Error::io(out, e))?;
        let mut state = match checkpoint::list(out)?.last() {
            Some((_, dir)) if opts.resume => {
                checkpoint::load(dir, self.model.store(), &self.names, &mut self.opt)?
            }
            _ => TrainState {
                step: 0,
                epoch: 0,
                position: 0,
                rng: RngState::of(&stream(self.cfg.seed, 0)),
                seconds: 0.0,
            },
        };
        let resumed_from = state.step;
        let mut rng = state.rng.restore()?;
        let mut log = MetricsLog::open(
            &out.join("metrics.jsonl"),
            opts.resume.then_some(state.step),
        )?;
        let total = self.total_steps();
        let bar = progress_bar(opts.progress, total, state.step);
        let stop_file = out.join("STOP");
        let (mut stopped, mut last_loss) = (false, None);
        let started = Instant::now();
        let base_seconds = state.seconds;
        while state.step < total {
            let interrupted = opts
                .interrupt
                .as_ref()
                .is_some_and(|f| f.load(Ordering::Relaxed));
            if interrupted || stop_file.exists() {
                stopped = true;
                let _ = std::fs::remove_file(&stop_file);
                break;
            }
            let lr = self
                .schedule()
                .lr_at(self.cfg.lr, state.step, self.cfg.warmup_steps);
            self.opt.set_lr(lr);
            let mut grads: Option<GradStore> = None;
            let mut sums = ([0f64; 6], None::<f64>);
            for _ in 0..self.cfg.accumulate {
                let names = self.next_names(&mut state);
                let batch = self.batch(&names, &mut rng)?;
                // The pass's randomness (drop path, dropout, hard assignment) comes from the
                // checkpointed generator too, so a resumed run repeats this draw.
                let pass = Mode::train(rng.random());
                let out = self.forward(&batch, pass)?;
                let l = self.losses(&out, &batch, pass)?;
                let g = (l.total / self.cfg.accumulate as f64)?.backward()?;
                grads = Some(match grads {
                    None => g,
                    Some(acc) => self.add_grads(acc, &g)?,
                });
                let k = 1.0 / self.cfg.accumulate as f64;
                for (s, v) in sums.0.iter_mut().zip(l.parts) {
                    *s += v * k;
                }
                if let Some(h) = l.hom {
                    sums.1 = Some(sums.1.unwrap_or(0.0) + h * k);
                }
            }
            let mut grads = grads.ok_or_else(|| Error::msg("train.accumulate must be positive"))?;
            if state.step < self.cfg.freeze_encoder_steps {
                for (n, v) in self.names.iter().zip(&self.vars) {
                    if self.model.is_encoder_variable(n) {
                        grads.remove(v.as_tensor());
                    }
                }
            }
            self.opt.step(&grads)?;
            state.step += 1;
            state.seconds = base_seconds + started.elapsed().as_secs_f64();
            last_loss = Some(sums.0[0]);
            log.push(MetricsRecord::new(
                "train",
                state.step,
                lr,
                sums.0,
                sums.1,
                state.seconds,
            ))?;
            bar.set_position(state.step as u64);
            bar.set_message(format!("loss {:.4}", sums.0[0]));
            let val_due = self.cfg.validate_every > 0 && state.step % self.cfg.validate_every == 0;
            if !self.val.is_empty() && (val_due || state.step == total) {
                let (p, h) = self.validate()?;
                log.push(MetricsRecord::new(
                    "val",
                    state.step,
                    lr,
                    p,
                    h,
                    state.seconds,
                ))?;
            }
            if state.step % self.cfg.checkpoint_every == 0 && state.step < total {
                self.checkpoint(out, &mut state, &rng, &log)?;
            }
        }
        self.checkpoint(out, &mut state, &rng, &log)?;
        if state.step >= total {
            self.model.save_weights(&out.join("final.safetensors"))?;
        }
        bar.finish_and_clear();
        Ok(TrainSummary {
            steps: state.step,
            resumed_from,
            stopped,
            last_loss,
        })
    }

    fn checkpoint(
        &self,
        out: &Path,
        state: &mut TrainState,
        rng: &ChaCha8Rng,
        log: &MetricsLog,
    ) -> Result<()> {
        state.rng = RngState::of(rng);
        let keep = self.cfg.keep_checkpoints;
        checkpoint::save(out, state, self.model.store(), &self.names, &self.opt, keep)?;
        log.plot(&out.join("loss.png"))
    }

    /// The next `batch_size` training names; each epoch has its own seeded order.
    fn next_names(&self, state: &mut TrainState) -> Vec<String> {
        let mut names = Vec::with_capacity(self.cfg.batch_size);
        let mut order = epoch_order(&self.train, self.cfg.seed, state.epoch);
        while names.len() < self.cfg.batch_size {
            if state.position >= order.len() {
                state.epoch += 1;
                state.position = 0;
                order = epoch_order(&self.train, self.cfg.seed, state.epoch);
            }
            names.push(order[state.position].clone());
            state.position += 1;
        }
        names
    }

    /// Loads and augments the pairs in parallel, each from its own seed drawn in order from
    /// `rng`, so the result does not depend on the thread schedule.
    fn batch(&self, names: &[String], rng: &mut ChaCha8Rng) -> Result<Batch> {
        let seeds: Vec<u64> = names.iter().map(|_| rng.random()).collect();
        let samples = names
            .par_iter()
            .zip(seeds)
            .map(|(n, s)| {
                let pair = self.data.load(n)?;
                let labels = self
                    .labels
                    .get(n)
                    .ok_or_else(|| Error::msg(format!("pair {n} has no labels")))?;
                self.builder
                    .build(&pair, labels, &mut ChaCha8Rng::seed_from_u64(s))
            })
            .collect::<Result<Vec<_>>>()?;
        collate(&samples)
    }

    /// The network on a batch, each image through its spectrum's encoder (§6.2: with
    /// `random_pairs` a slot may hold either spectrum).
    fn forward(&self, b: &Batch, mode: Mode) -> Result<PairOutputs> {
        let spectra = [b.first.spectra.as_slice(), b.second.spectra.as_slice()];
        self.model
            .forward_pair_as(&b.first.images, &b.second.images, spectra, mode)
    }

    fn losses(&self, out: &PairOutputs, b: &Batch, pass: Mode) -> Result<Losses> {
        let ip = self.model.interest_point();
        let (first, second) = (pass.derive(LOSS_FIRST), pass.derive(LOSS_SECOND));
        let d1 = ip.loss(&out.first.logits, &b.first.keypoints, &b.first.valid, first)?;
        let d2 = ip.loss(
            &out.second.logits,
            &b.second.keypoints,
            &b.second.valid,
            second,
        )?;
        let desc = self.model.descriptor().loss(
            &out.first.descriptors,
            &out.second.descriptors,
            &b.first.homographies,
            &b.second.homographies,
            &b.first.valid,
            &b.second.valid,
        )?;
        let mut total = ((&d1 + &d2)? + (&desc.total * self.cfg.lambda)?)?;
        let mut hom = None;
        if let (Some(head), Some(pred), Some(t)) =
            (self.model.homography(), &out.homography, &b.hom_target)
        {
            let l = head.loss(pred, t)?;
            hom = Some(scalar(&l)?);
            total = (total + (l * self.cfg.gamma)?)?;
        }
        let parts = [
            scalar(&total)?,
            scalar(&d1)?,
            scalar(&d2)?,
            scalar(&desc.total)?,
            scalar(&desc.positive)?,
            scalar(&desc.negative)?,
        ];
        Ok(Losses { total, parts, hom })
    }

    /// The mean loss over the held-out pairs (eval mode, fixed augmentation draws).
    fn validate(&self) -> Result<([f64; 6], Option<f64>)> {
        let mut rng = stream(self.cfg.seed, 3);
        let (mut sum, mut hom, mut n) = ([0f64; 6], None::<f64>, 0usize);
        for names in self.val.chunks(self.cfg.batch_size) {
            let batch = self.batch(names, &mut rng)?;
            let out = self.forward(&batch, Mode::Eval)?;
            let l = self.losses(&out, &batch, Mode::Eval)?;
            let k = names.len() as f64;
            for (s, v) in sum.iter_mut().zip(l.parts) {
                *s += v * k;
            }
            if let Some(h) = l.hom {
                hom = Some(hom.unwrap_or(0.0) + h * k);
            }
            n += names.len();
        }
        let n = n.max(1) as f64;
        Ok((sum.map(|v| v / n), hom.map(|h| h / n)))
    }

    fn add_grads(&self, mut acc: GradStore, g: &GradStore) -> Result<GradStore> {
        for v in &self.vars {
            if let Some(new) = g.get(v.as_tensor()) {
                let sum = match acc.get(v.as_tensor()) {
                    Some(old) => (old + new)?,
                    None => new.clone(),
                };
                acc.insert(v.as_tensor(), sum);
            }
        }
        Ok(acc)
    }
}

/// The detector losses' sub-passes of a training pass (hard assignment per image).
const LOSS_FIRST: u64 = 11;
const LOSS_SECOND: u64 = 12;

/// A ChaCha stream of the run's seed (0: samples, 2: split, 3: validation, 2³² + e: the
/// order of epoch e).
fn stream(seed: u64, id: u64) -> ChaCha8Rng {
    let mut r = ChaCha8Rng::seed_from_u64(seed);
    r.set_stream(id);
    r
}

/// Epoch `e`'s order: its own stream, so it is recomputed without replaying earlier epochs.
fn epoch_order(names: &[String], seed: u64, epoch: usize) -> Vec<String> {
    let mut v = names.to_vec();
    v.shuffle(&mut stream(seed, (1 << 32) + epoch as u64));
    v
}

fn scalar(t: &Tensor) -> Result<f64> {
    Ok(f64::from(
        t.to_dtype(candle_core::DType::F32)?.to_scalar::<f32>()?,
    ))
}

fn progress_bar(show: bool, total: usize, at: usize) -> ProgressBar {
    if !show {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(total as u64);
    if let Ok(style) =
        ProgressStyle::with_template("{bar:40} {pos}/{len} steps  {msg}  {elapsed} ETA {eta}")
    {
        bar.set_style(style);
    }
    bar.set_position(at as u64);
    bar
}

#[cfg(test)]
mod tests;
