//! `xpoint make-benchmark --data DIR --out BENCH`: whole-image registration pairs from aligned
//! pairs, one image of each warped by a seeded homography of the range real registration meets.

use std::path::PathBuf;
use std::process::ExitCode;

use xpoint_geometry::WarpRange;
use xpoint_train::data::open_pairs;
use xpoint_train::eval::benchmark::{make_benchmark, MakeBenchmarkOptions};

/// Arguments of `xpoint make-benchmark`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The aligned pairs: a folder with one subfolder per modality, or an HDF5 file.
    #[arg(long)]
    pub data: PathBuf,
    /// The benchmark folder to write (first/, second/, pairs.json, source.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of pairs, a seeded random subset (default: every pair).
    #[arg(long)]
    pub pairs: Option<usize>,
    /// Seed of the subset and the warps.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Largest rotation either way, in degrees.
    #[arg(long, default_value_t = WarpRange::default().max_rotation_deg)]
    pub max_rotation: f64,
    /// Smallest and largest scale.
    #[arg(long, num_args = 2, value_names = ["MIN", "MAX"], default_values_t = WarpRange::default().scale)]
    pub scale: Vec<f64>,
    /// Largest perspective term either way (per pixel from the centre).
    #[arg(long, default_value_t = WarpRange::default().max_perspective)]
    pub max_perspective: f64,
    /// Largest shift either way along each axis, in pixels.
    #[arg(long, default_value_t = WarpRange::default().max_shift_px)]
    pub max_shift: f64,
    /// Pairs never to take: a benchmark folder (its pairs.json) or a text file of names.
    #[arg(long)]
    pub exclude: Option<PathBuf>,
    /// Take only the held-out part of the seeded train/test split with this test fraction:
    /// the pairs `xpoint ablate --test-fraction F --seed S` keeps out of training.
    #[arg(long, value_name = "F")]
    pub split: Option<f64>,
    /// The two modality subfolders, first then second (default: optical thermal, vis ir, …).
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    pub modalities: Option<Vec<String>>,
}

/// Draws and writes the benchmark.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let modalities = super::modalities(args.modalities.as_deref())?;
    let [lo, hi] = args.scale[..] else {
        anyhow::bail!(
            "--scale takes a smallest and a largest scale, got {:?}",
            args.scale
        );
    };
    let dataset = open_pairs(&args.data, modalities)?;
    let opts = MakeBenchmarkOptions {
        pairs: args.pairs,
        seed: args.seed,
        range: WarpRange {
            max_rotation_deg: args.max_rotation,
            scale: [lo, hi],
            max_perspective: args.max_perspective,
            max_shift_px: args.max_shift,
        },
        exclude: super::excluded_names(args.exclude.as_deref())?,
        split: args.split,
    };
    let bench = make_benchmark(
        dataset.as_ref(),
        &args.data.display().to_string(),
        &args.out,
        &opts,
    )?;
    eprintln!(
        "{} pairs (seed {}) from {} -> {}",
        bench.pairs.len(),
        args.seed,
        args.data.display(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
