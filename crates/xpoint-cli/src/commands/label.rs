//! `xpoint label --config FILE --data DIR --out LABELS`: pseudo labels by homographic
//! adaptation (stage A), resumable and deterministic for the config's seed.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use xpoint_train::data::open_pairs_with;
use xpoint_train::labels::{header_for, label_dataset, HomographicAdaptation};
use xpoint_train::ExperimentConfig;

/// Arguments of `xpoint label`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment config with a `labels` section (detector, acceptance, homographies, …).
    #[arg(long)]
    pub config: PathBuf,
    /// The aligned pairs: a folder with one subfolder per modality, or an HDF5 file.
    #[arg(long)]
    pub data: PathBuf,
    /// The label file: JSON lines, or the reference's HDF5 layout for `.h5`/`.hdf5`; an
    /// existing one is resumed, skipping pairs already done.
    #[arg(long)]
    pub out: PathBuf,
    /// The two modality subfolders, first then second (default: optical,thermal or vis,ir …).
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub modalities: Option<Vec<String>>,
    /// Worker threads (default: all cores).
    #[arg(long)]
    pub threads: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Pairs to leave out: a benchmark folder (its pairs.json) or a text file of names.
    #[arg(long)]
    pub exclude: Option<std::path::PathBuf>,
}

/// Labels every pair not yet in `--out`.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (cfg, ctx) = super::load_config(Some(&args.config))?;
    let labels = cfg
        .labels
        .as_ref()
        .with_context(|| format!("{} has no `labels` section", args.config.display()))?;
    let modalities = super::modalities(args.modalities.as_deref())?;
    let all = open_pairs_with(
        &args.data,
        modalities,
        &cfg.data.clone().unwrap_or_default(),
    )?;
    let subset = super::without_excluded(all.as_ref(), args.exclude.as_deref())?;
    let dataset: &dyn xpoint_train::data::PairDataset = &subset;
    let adaptation = HomographicAdaptation::from_config(labels, &cfg.context(&ctx)?)?;
    let header = header_for(labels, dataset)?;
    save_config(&cfg, &args.out)?;
    let go = || {
        label_dataset(
            dataset,
            &adaptation,
            &header,
            labels.seed,
            &args.out,
            !args.quiet,
        )
    };
    let started = std::time::Instant::now();
    let summary = match args.threads {
        Some(n) => rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .context("cannot start the worker threads")?
            .install(go)?,
        None => go()?,
    };
    let secs = started.elapsed().as_secs_f64();
    eprintln!(
        "{} pairs: {} labelled in {secs:.1} s ({:.3} pairs/s), {} already done -> {}",
        summary.total,
        summary.labelled,
        summary.labelled as f64 / secs.max(1e-9),
        summary.skipped,
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// The resolved config beside the label file (`LABELS.config.yaml`).
fn save_config(cfg: &ExperimentConfig, out: &std::path::Path) -> anyhow::Result<()> {
    let mut name = out
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".config.yaml");
    cfg.save_resolved(out.with_file_name(name))?;
    Ok(())
}
