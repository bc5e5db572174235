//! `xpoint train --config FILE --labels LABELS --data DIR --out RUN`: trains the config's
//! model on aligned pairs and their pseudo labels (stage B). The run folder gets the resolved
//! config, checkpoints, `metrics.jsonl`, `loss.png` and `final.safetensors`; `--resume`
//! continues from the newest checkpoint exactly. Ctrl-C, or creating `RUN/STOP`, checkpoints
//! and ends a run early (it is resumable).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use xpoint_model::XPointModel;
use xpoint_train::data::open_pairs;
use xpoint_train::labels::LabelSet;
use xpoint_train::train::{TrainOptions, Trainer};

/// Arguments of `xpoint train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment config with a `model` section (and optionally `train`).
    #[arg(long)]
    pub config: PathBuf,
    /// The label file written by `xpoint label`.
    #[arg(long)]
    pub labels: PathBuf,
    /// The aligned pairs: a folder with one subfolder per modality, or an HDF5 file.
    #[arg(long)]
    pub data: PathBuf,
    /// The run folder.
    #[arg(long)]
    pub out: PathBuf,
    /// Continue from the newest checkpoint in `--out`.
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights (safetensors or a reference `.pth`); ignored on `--resume`.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Total optimiser steps of the run (overrides `train.steps` and `train.epochs`).
    #[arg(long)]
    pub steps: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Pairs never to train on: a benchmark folder (its pairs.json) or a text file of names.
    #[arg(long)]
    pub exclude: Option<PathBuf>,
}

/// Trains and reports where the run stands.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    // Every step frees and reallocates the same tensors: keep their memory for reuse.
    xpoint_kernels::memory::reuse_freed_memory();
    let (mut cfg, ctx) = super::load_config(Some(&args.config))?;
    let model_cfg = cfg
        .model
        .as_ref()
        .with_context(|| format!("{} has no `model` section", args.config.display()))?;
    let model = XPointModel::build(model_cfg, &ctx)?;
    let mut train = cfg.train.clone().unwrap_or_default();
    if let Some(n) = args.steps {
        train.steps = Some(n);
    }
    train.validate().context("train section")?;
    cfg.train = Some(train.clone());
    let labels = LabelSet::read(&args.labels)?;
    let m = &labels.header().modalities;
    // The label file names the modality folders its `first`/`second` sets belong to.
    let dataset = if args.data.is_dir() {
        open_pairs(&args.data, Some([m[0].as_str(), m[1].as_str()]))?
    } else {
        open_pairs(&args.data, None)?
    };
    let subset = super::without_excluded(dataset.as_ref(), args.exclude.as_deref())?;
    if let (Some(w), false) = (&args.init, args.resume) {
        model
            .load_weights(w)
            .with_context(|| format!("--init {}", w.display()))?;
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    cfg.save_resolved(args.out.join("config.yaml"))?;
    let mut trainer = Trainer::new(&model, &train, &subset, &labels)?;
    let interrupt = super::interrupt_flag();
    let opts = TrainOptions {
        out: args.out.clone(),
        resume: args.resume,
        progress: !args.quiet,
        interrupt: Some(interrupt.clone()),
    };
    let s = trainer.run(&opts)?;
    let how = if s.stopped { "stopped" } else { "done" };
    eprintln!(
        "{how}: step {} of {} (from {}), last loss {} -> {}",
        s.steps,
        trainer.total_steps(),
        s.resumed_from,
        s.last_loss.map_or("-".into(), |l| format!("{l:.4}")),
        args.out.display()
    );
    // 130, as for a shell's SIGINT, so that a script does not go on without final weights.
    if interrupt.load(std::sync::atomic::Ordering::Relaxed) {
        return Ok(ExitCode::from(130));
    }
    Ok(ExitCode::SUCCESS)
}
