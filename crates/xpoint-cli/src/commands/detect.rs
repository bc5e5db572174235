//! `xpoint detect IMAGE --out features.json`.

use std::path::PathBuf;
use std::process::ExitCode;

use serde::Serialize;

use xpoint_core::{Image, Keypoint, Spectrum};

/// Arguments of `xpoint detect`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The image (PNG, JPEG, BMP or TIFF).
    pub image: PathBuf,
    /// Output JSON file.
    #[arg(long)]
    pub out: PathBuf,
    /// Experiment config whose `infer.detector` is used (default: the embedded pipeline).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Weights (safetensors) of the learned pipeline, for a config with a `model` section.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Take the image as thermal: a model with an encoder per spectrum
    /// (`model.multispectral`) runs its thermal encoder (by default the optical one).
    #[arg(long)]
    pub thermal: bool,
    #[command(flatten)]
    pub size: super::SizeArgs,
}

#[derive(Serialize)]
struct Output<'a> {
    image: String,
    width: usize,
    height: usize,
    keypoints: &'a [Keypoint],
    descriptor_dim: Option<usize>,
    descriptors: Option<Vec<&'a [f32]>>,
}

/// Detects and writes the features.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (mut cfg, ctx) = super::load_config(args.config.as_deref())?;
    super::apply_weights(&mut cfg, args.weights.as_deref())?;
    args.size.apply(&mut cfg.infer)?;
    let mut detector = cfg.build_detector(&ctx)?;
    if args.thermal {
        if let Some(d) = detector.for_spectrum(Spectrum::Thermal) {
            detector = d;
        }
    }
    let loaded = Image::load_within(&args.image, cfg.infer.max_pixels, cfg.infer.downscale)?;
    let mut features = detector.detect(&loaded.image)?;
    features.to_full_resolution(loaded.factors());
    let descriptors = features.descriptors.as_ref();
    let out = Output {
        image: args.image.display().to_string(),
        width: loaded.full_width,
        height: loaded.full_height,
        keypoints: &features.keypoints,
        descriptor_dim: descriptors.map(|d| d.dim()),
        descriptors: descriptors.map(|d| (0..d.len()).map(|i| d.row(i)).collect()),
    };
    xpoint_core::io::write_json_atomic(&args.out, &out)?;
    eprintln!(
        "{}: {} keypoints -> {}",
        args.image.display(),
        features.len(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}
