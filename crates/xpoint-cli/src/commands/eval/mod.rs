//! `xpoint eval --config FILE [--test-set SET | --benchmark BENCH] --out DIR`: a pipeline
//! measured on a persisted test set of warped crops (the paper's metrics; without either flag,
//! the config's `eval.test_set`) or on a benchmark of whole-image pairs (registration
//! successes and errors); both resume and draw examples.

mod benchmark;
mod test_set;

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use xpoint_core::pipeline::Registration;
use xpoint_core::{Image, Result};
use xpoint_viz as viz;

/// Arguments of `xpoint eval`.
#[derive(Debug, clap::Args)]
#[command(group(clap::ArgGroup::new("input").args(["test_set", "benchmark"])))]
pub struct Args {
    /// Experiment config: the `infer` section builds the pipeline, `eval` sets thresholds.
    #[arg(long)]
    pub config: PathBuf,
    /// A test set (from `xpoint make-test-set`); default: the config's `eval.test_set`.
    #[arg(long)]
    pub test_set: Option<PathBuf>,
    /// A benchmark folder with pairs.json (from `xpoint make-benchmark`, or written by hand).
    #[arg(long)]
    pub benchmark: Option<PathBuf>,
    /// Output folder: report.json, accuracy.png, examples/, and the resumable
    /// report.pairs.jsonl.
    #[arg(long)]
    pub out: PathBuf,
    /// Weights of a `type: learned` detector, overriding its `weights`.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Earlier reports of the same kind to compare with (table columns and accuracy curves).
    #[arg(long, num_args = 1..)]
    pub compare: Vec<PathBuf>,
    /// The dataset, when it is no longer where the test set says.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Name of this run in tables and legends (default: the config file's stem).
    #[arg(long)]
    pub label: Option<String>,
    /// Example pairs to draw (default: `eval.examples`).
    #[arg(long)]
    pub examples: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Evaluates on the test set or the benchmark.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match (&args.test_set, &args.benchmark) {
        (set, None) => test_set::run(&args, set.as_deref()),
        (None, Some(bench)) => benchmark::run(&args, bench),
        _ => anyhow::bail!("give either --test-set or --benchmark"),
    }
}

/// `--label`, else the config file's stem.
fn run_label(args: &Args) -> String {
    args.label.clone().unwrap_or_else(|| {
        args.config
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "run".into())
    })
}

/// A table with one column per run: `head` names the columns, each row a label and its values.
fn print_columns(head: &[String], rows: Vec<(String, Vec<String>)>, label_width: usize) {
    let width = head.iter().map(String::len).max().unwrap_or(0).max(8);
    print!("{:<label_width$}", "");
    for h in head {
        print!("  {h:>width$}");
    }
    println!();
    for (name, vals) in rows {
        print!("{name:<label_width$}");
        for v in vals {
            print!("  {v:>width$}");
        }
        println!();
    }
}

fn example_path(dir: &Path, name: &str, what: &str) -> PathBuf {
    let stem = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| name.to_string());
    dir.join(format!("{stem}_{what}.png"))
}

/// The matches side by side and, with an estimate, the checkerboard of the second image and
/// the first warped onto it. The matches picture is written last: a rerun takes its presence
/// to mean the pair's pictures are complete, so a run killed between the two still redraws.
fn draw_example(
    first: &Image,
    second: &Image,
    name: &str,
    reg: &Registration,
    dir: &Path,
) -> Result<()> {
    let board = example_path(dir, name, "checkerboard");
    match reg.homography() {
        Some(h) => {
            let (w, hgt) = (second.width(), second.height());
            let warped = viz::warp_into(first, h, w, hgt)?;
            viz::checkerboard(second, &warped, 32)?.save_png(board)?;
        }
        None => {
            // A board from an earlier run would contradict this one.
            let _ = std::fs::remove_file(board);
        }
    }
    viz::draw_matches(
        first,
        second,
        &reg.first,
        &reg.second,
        &reg.matches,
        &reg.estimate.inliers,
    )?
    .save_png(example_path(dir, name, "matches"))
}
