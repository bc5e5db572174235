//! `xpoint register A B --out DIR`: the main job.

use std::path::PathBuf;
use std::process::ExitCode;

use serde::Serialize;
use xpoint_core::pipeline::Timings;
use xpoint_core::{Image, Result};

use xpoint_viz as viz;

/// Arguments of `xpoint register`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Image A (its pixels are mapped by the homography).
    pub a: PathBuf,
    /// Image B (the target frame).
    pub b: PathBuf,
    /// Output folder: homography.json, matches.png, warped.png, checkerboard.png, config.yaml.
    #[arg(long)]
    pub out: PathBuf,
    /// Experiment config (default: the embedded RIFT2 + MNN + MAGSAC++ pipeline).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Weights (safetensors) of the learned pipeline, for a config with a `model` section.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Side of the checkerboard tiles in pixels.
    #[arg(long, default_value_t = 64)]
    pub tile: usize,
    #[command(flatten)]
    pub size: super::SizeArgs,
}

#[derive(Serialize)]
struct Report {
    /// Row-major 3×3 mapping pixels of A to pixels of B, or null.
    #[serde(rename = "H")]
    h: Option<[[f64; 3]; 3]>,
    matches: usize,
    inliers: usize,
    keypoints: [usize; 2],
    #[serde(skip_serializing_if = "Option::is_none")]
    reason: Option<String>,
    images: [String; 2],
    /// Full-resolution sizes `[width, height]` of A and B.
    sizes: [[usize; 2]; 2],
    /// Sizes the images were registered at, when one was above the working size (the
    /// pictures are drawn at these).
    #[serde(skip_serializing_if = "Option::is_none")]
    registered_at: Option<[[usize; 2]; 2]>,
    timings_ms: Timings,
}

/// Runs the registration and writes every output.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (mut cfg, ctx) = super::load_config(args.config.as_deref())?;
    super::apply_weights(&mut cfg, args.weights.as_deref())?;
    args.size.apply(&mut cfg.infer)?;
    let pipeline = cfg.build_pipeline(&ctx)?;
    let (max_pixels, downscale) = (cfg.infer.max_pixels, cfg.infer.downscale);
    // The detector's size-dependent state (RIFT2's filter bank) needs only the sizes in the
    // headers: it is built while both images decode. A header that cannot be read is left for
    // the load to report, and a huge size waits for the decode to confirm it, so that a
    // corrupt header never makes a giant bank.
    const EARLY_MAX_PIXELS: usize = 1 << 24;
    let ((a, b), prepared) = rayon::join(
        || {
            rayon::join(
                || Image::load_within(&args.a, max_pixels, downscale),
                || Image::load_within(&args.b, max_pixels, downscale),
            )
        },
        || -> Result<()> {
            for path in [&args.a, &args.b] {
                match Image::dimensions(path) {
                    Ok((w, h)) if w.saturating_mul(h) <= EARLY_MAX_PIXELS.min(max_pixels) => {
                        pipeline.detector.prepare(w, h)?
                    }
                    _ => {}
                }
            }
            Ok(())
        },
    );
    let (a, b) = (a?, b?);
    prepared?;
    let reg = pipeline.register(&a.image, &b.image)?;
    let full_h = if a.is_reduced() || b.is_reduced() {
        let mut full = reg.clone();
        full.to_full_resolution(a.factors(), b.factors())?;
        full.homography().map(|h| h.to_rows())
    } else {
        reg.homography().map(|h| h.to_rows())
    };
    let size = |s: &xpoint_core::image::Scaled| [s.full_width, s.full_height];
    let at = |s: &xpoint_core::image::Scaled| [s.image.width(), s.image.height()];
    std::fs::create_dir_all(&args.out).map_err(|e| xpoint_core::Error::io(&args.out, e))?;
    let report = Report {
        h: full_h,
        matches: reg.matches.len(),
        inliers: reg.estimate.num_inliers(),
        keypoints: [reg.first.len(), reg.second.len()],
        reason: reg.estimate.reason.clone(),
        images: [args.a.display().to_string(), args.b.display().to_string()],
        sizes: [size(&a), size(&b)],
        registered_at: (a.is_reduced() || b.is_reduced()).then(|| [at(&a), at(&b)]),
        timings_ms: reg.timings.clone(),
    };
    let (a, b) = (a.image, b.image);
    // The reports and the three pictures are independent: written at the same time.
    let (written, (drawn, overlays)) = rayon::join(
        || -> Result<()> {
            cfg.save_resolved(args.out.join("config.yaml"))?;
            xpoint_core::io::write_json_atomic(args.out.join("homography.json"), &report)
        },
        || {
            rayon::join(
                || -> Result<()> {
                    viz::draw_matches(
                        &a,
                        &b,
                        &reg.first,
                        &reg.second,
                        &reg.matches,
                        &reg.estimate.inliers,
                    )?
                    .save_png(args.out.join("matches.png"))?;
                    Ok(())
                },
                || match reg.homography() {
                    Some(h) => write_overlays(&a, &b, h, args.tile, &args.out),
                    None => Ok(()),
                },
            )
        },
    );
    written?;
    drawn?;
    overlays?;
    match reg.homography() {
        Some(_) => {
            eprintln!(
                "registered {} -> {}: {} matches, {} inliers; outputs in {}",
                args.a.display(),
                args.b.display(),
                report.matches,
                report.inliers,
                args.out.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        None => {
            // Overlays of an earlier run in the same folder would contradict this result.
            for stale in ["warped.png", "checkerboard.png"] {
                let _ = std::fs::remove_file(args.out.join(stale));
            }
            eprintln!(
                "no homography found: {}",
                report.reason.as_deref().unwrap_or("unknown reason")
            );
            Ok(ExitCode::from(2))
        }
    }
}

fn write_overlays(
    a: &Image,
    b: &Image,
    h: &xpoint_core::Homography,
    tile: usize,
    out: &std::path::Path,
) -> Result<()> {
    let warped = viz::warp_into(a, h, b.width(), b.height())?;
    warped.save_png(out.join("warped.png"))?;
    viz::checkerboard(b, &warped, tile)?.save_png(out.join("checkerboard.png"))
}
