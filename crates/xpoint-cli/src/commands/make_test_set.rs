//! `xpoint make-test-set --data DIR --out SET.json`: draws a fixed test set (fidelity §7.6) once,
//! so that every model is evaluated on the same crops and warps.

use std::path::PathBuf;
use std::process::ExitCode;

use xpoint_train::data::open_pairs;
use xpoint_train::eval::{TestSet, TestSetOptions};

/// Arguments of `xpoint make-test-set`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The aligned pairs: a folder with one subfolder per modality, or an HDF5 file.
    #[arg(long)]
    pub data: PathBuf,
    /// The test-set file to write (JSON).
    #[arg(long)]
    pub out: PathBuf,
    /// Number of pairs, a random subset (default: every pair).
    #[arg(long)]
    pub count: Option<usize>,
    /// Seed of the random draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Crop height and width in pixels.
    #[arg(long, num_args = 2, value_names = ["H", "W"], default_values_t = [256, 256])]
    pub crop: Vec<usize>,
    /// Leave out pairs smaller than the crop (default: they are an error).
    #[arg(long)]
    pub skip_small: bool,
    /// Upscale pairs with a side under N pixels (bilinear) before cropping, as the reference
    /// does for ReDFeat datasets (its crop height); 0 (the default) leaves them as they are.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub upscale_to: usize,
    /// The two modality subfolders, first then second (default: optical thermal, vis ir, …).
    #[arg(long, num_args = 2, value_names = ["A", "B"])]
    pub modalities: Option<Vec<String>>,
}

/// Draws and writes the set.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let modalities = super::modalities(args.modalities.as_deref())?;
    let [h, w] = args.crop[..] else {
        anyhow::bail!("--crop takes a height and a width, got {:?}", args.crop);
    };
    let dataset = open_pairs(&args.data, modalities)?;
    let opts = TestSetOptions {
        count: args.count,
        crop: (w, h),
        seed: args.seed,
        skip_small: args.skip_small,
        upscale_to: args.upscale_to,
        ..TestSetOptions::default()
    };
    let set = TestSet::generate(dataset.as_ref(), &args.data.display().to_string(), &opts)?;
    set.save(&args.out)?;
    eprintln!(
        "{} pairs ({}x{} crops, seed {}) from {} -> {}",
        set.pairs.len(),
        w,
        h,
        args.seed,
        args.data.display(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
