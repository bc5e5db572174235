//! `xpoint ablate CONFIGS --data DIR --out RUNS [--preset small|paper]`: every row of an
//! ablation table (one YAML per row) through labels → training → evaluation, skipping each
//! stage already done, then the table in the paper's layout with the paper's numbers beside.

use std::path::PathBuf;
use std::process::ExitCode;

use xpoint_train::ablation::{render_markdown, run_ablation, AblationOptions, Preset};

/// Arguments of `xpoint ablate`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The folder of row configs (for example configs/ablation).
    pub configs: PathBuf,
    /// The aligned pairs: split into training pairs and held-out test pairs.
    #[arg(long)]
    pub data: PathBuf,
    /// The output folder; rerunning with it continues where it stopped.
    #[arg(long)]
    pub out: PathBuf,
    /// Stage sizes: `small` (a CPU run) or `paper` (every row as written).
    #[arg(long, default_value = "small")]
    pub preset: String,
    /// Only these rows (file stems, comma separated).
    #[arg(long, value_delimiter = ',')]
    pub rows: Option<Vec<String>>,
    /// Training steps, overriding the preset's.
    #[arg(long)]
    pub steps: Option<usize>,
    /// Training pairs, overriding the preset's.
    #[arg(long)]
    pub train_pairs: Option<usize>,
    /// Test pairs, overriding the preset's.
    #[arg(long)]
    pub test_pairs: Option<usize>,
    /// Label views per pair, overriding the preset's.
    #[arg(long)]
    pub views: Option<usize>,
    /// Fraction of the pairs held out for testing.
    #[arg(long, default_value_t = 0.2)]
    pub test_fraction: f64,
    /// Seed of the split and the test set.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The two modality subfolders, first then second.
    #[arg(long, value_delimiter = ',', num_args = 2)]
    pub modalities: Option<Vec<String>>,
    /// No progress bars.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs the rows and prints the table.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let mut preset = Preset::by_name(&args.preset)?;
    let overrides = [
        (&mut preset.steps, args.steps),
        (&mut preset.train_pairs, args.train_pairs),
        (&mut preset.test_pairs, args.test_pairs),
        (&mut preset.num_homographies, args.views),
    ];
    for (field, value) in overrides {
        if value.is_some() {
            *field = value;
        }
    }
    let modalities = match args.modalities.as_deref() {
        None => None,
        Some([a, b]) => Some([a.clone(), b.clone()]),
        Some(other) => anyhow::bail!("--modalities takes two folder names, got {other:?}"),
    };
    let opts = AblationOptions {
        config_dir: args.configs,
        data: args.data,
        modalities,
        out: args.out,
        preset,
        rows: args.rows,
        test_fraction: args.test_fraction,
        seed: args.seed,
        progress: !args.quiet,
        interrupt: Some(super::interrupt_flag()),
    };
    let started = std::time::Instant::now();
    let rows = run_ablation(&opts, &mut |line| eprintln!("{line}"))?;
    println!("{}", render_markdown(&rows));
    eprintln!(
        "{} rows in {:.1} min (this sitting) -> {}",
        rows.len(),
        started.elapsed().as_secs_f64() / 60.0,
        opts.out.join("ablation.md").display()
    );
    Ok(ExitCode::SUCCESS)
}
