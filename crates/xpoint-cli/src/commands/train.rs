//! `xpoint train --config FILE --labels LABELS --data DIR --out RUN`: trains the config's
//! model on aligned pairs and their pseudo labels (stage B). The run folder gets the resolved
//! config, checkpoints, `metrics.jsonl`, `loss.png` and `final.safetensors`; `--resume`
//! continues from the newest checkpoint exactly. Ctrl-C, or creating `RUN/STOP`, checkpoints
//! and ends a run early (it is resumable).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use xpoint_model::XPointModel;
use xpoint_train::data::open_pairs_with;
use xpoint_train::labels::{read_labels, recorded_modalities};
use xpoint_train::train::{available_memory, TrainOptions, Trainer};

/// Arguments of `xpoint train`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment config with a `model` section (and optionally `train`).
    #[arg(long)]
    pub config: PathBuf,
    /// The label file written by `xpoint label` (JSON lines or `.h5`), or one in the
    /// reference's label HDF5 layout (the reference's or MultiPoint's export).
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
    /// Start from these weights (safetensors or a reference `.pth`); ignored when `--resume`
    /// finds a checkpoint.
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
    let labels = read_labels(&args.labels)?;
    // The label file names the modalities its `first`/`second` sets belong to: the folders,
    // or HDF5's `thermal` or `thermal_raw`; labels of a folder may train on an HDF5 file with
    // the same names, and the reference's label files record none.
    let modalities = match recorded_modalities(&args.labels, &labels) {
        Some(m) if args.data.is_dir() || matches!(m, ["optical", "thermal" | "thermal_raw"]) => {
            Some(m)
        }
        _ => None,
    };
    let data_cfg = cfg.data.clone().unwrap_or_default();
    let dataset = open_pairs_with(&args.data, modalities, &data_cfg).with_context(|| {
        format!(
            "--data {} for --labels {}",
            args.data.display(),
            args.labels.display()
        )
    })?;
    let subset = super::without_excluded(dataset.as_ref(), args.exclude.as_deref())?;
    // `--init` is the start of the run until it has a checkpoint: a run killed before its
    // first one and resumed starts from the same weights.
    let from_checkpoint =
        args.resume && !xpoint_train::train::checkpoint::list(&args.out)?.is_empty();
    if let (Some(w), false) = (&args.init, from_checkpoint) {
        model
            .load_weights(w)
            .with_context(|| format!("--init {}", w.display()))?;
    }
    let mut trainer = Trainer::new(&model, &train, &subset, &labels)
        .with_context(|| format!("--labels {}", args.labels.display()))?;
    // Refused before anything is written: a step too big for the machine's memory.
    let model_cfg = cfg.model.as_ref().context("no `model` section")?;
    let estimate = trainer.check_memory(model_cfg, available_memory())?;
    if let (Some(e), false) = (estimate, args.quiet) {
        eprintln!(
            "memory: about {:.1} GB per training step ({} parameters)",
            e.total_bytes / 1e9,
            e.parameters
        );
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("cannot create {}", args.out.display()))?;
    cfg.save_resolved(args.out.join("config.yaml"))?;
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
