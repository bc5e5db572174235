//! One module per subcommand.

pub mod ablate;
pub mod convert;
pub mod detect;
pub mod eval;
pub mod label;
pub mod list;
pub mod make_benchmark;
pub mod make_test_set;
pub mod register;
pub mod show_labels;
pub mod train;
pub mod validate;

use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, OnceLock};

use anyhow::Context;
use xpoint_core::BuildContext;
use xpoint_train::ExperimentConfig;

/// Applies `--weights` (relative to the working folder) to a `type: learned` detector.
pub fn apply_weights(cfg: &mut ExperimentConfig, weights: Option<&Path>) -> anyhow::Result<()> {
    let Some(w) = weights else {
        return Ok(());
    };
    let abs = std::path::absolute(w).with_context(|| format!("--weights {}", w.display()))?;
    cfg.set_weights(&abs)
        .with_context(|| format!("--weights {}", w.display()))?;
    Ok(())
}

/// The working-size flags of the commands that read images for registration.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct SizeArgs {
    /// Working size in pixels: larger images are detected shrunk to it and results reported
    /// in full-resolution pixels (default: the config's `infer.max_pixels`, 4000000).
    #[arg(long)]
    pub max_pixels: Option<usize>,
    /// Refuse images above the working size instead of shrinking them.
    #[arg(long)]
    pub no_downscale: bool,
}

impl SizeArgs {
    /// Overrides the config's `infer.max_pixels` and `infer.downscale` where given, and
    /// checks the working size (commands that build only a detector skip `infer`'s checks).
    pub fn apply(&self, infer: &mut xpoint_core::InferConfig) -> anyhow::Result<()> {
        if let Some(n) = self.max_pixels {
            infer.max_pixels = n;
        }
        if self.no_downscale {
            infer.downscale = false;
        }
        xpoint_core::config::check_max_pixels(infer.max_pixels)
            .with_context(|| format!("--max-pixels or infer.max_pixels = {}", infer.max_pixels))
    }
}

/// `--modalities A B` as the two folder names, checked to be two.
pub fn modalities(given: Option<&[String]>) -> anyhow::Result<Option<[&str; 2]>> {
    match given {
        None => Ok(None),
        Some([a, b]) => Ok(Some([a.as_str(), b.as_str()])),
        Some(other) => anyhow::bail!("--modalities takes two folder names, got {other:?}"),
    }
}

/// The pair names of `--exclude`: a benchmark folder (the names in its pairs.json) or a text
/// file of names, one per line (`#` starts a comment).
pub fn excluded_names(path: Option<&Path>) -> anyhow::Result<Vec<String>> {
    let Some(p) = path else {
        return Ok(Vec::new());
    };
    if p.is_dir() {
        let bench = xpoint_train::eval::benchmark::Benchmark::load(p)?;
        return Ok(bench.names());
    }
    let text = std::fs::read_to_string(p).with_context(|| format!("--exclude {}", p.display()))?;
    Ok(text
        .lines()
        .map(|l| l.split('#').next().unwrap_or("").trim())
        .filter(|l| !l.is_empty())
        .map(String::from)
        .collect())
}

/// `dataset` without the pairs named by `--exclude`; a warning when none of them is in it.
pub fn without_excluded<'a>(
    dataset: &'a dyn xpoint_train::data::PairDataset,
    exclude: Option<&Path>,
) -> anyhow::Result<xpoint_train::data::Subset<'a>> {
    let excluded = excluded_names(exclude)?;
    let keep: Vec<String> = dataset
        .names()
        .iter()
        .filter(|n| !excluded.contains(n))
        .cloned()
        .collect();
    if let Some(p) = exclude {
        let dropped = dataset.names().len() - keep.len();
        if dropped == 0 {
            eprintln!(
                "warning: --exclude {}: none of its {} names is in the dataset",
                p.display(),
                excluded.len()
            );
        } else {
            eprintln!("--exclude {}: {dropped} pairs left out", p.display());
        }
    }
    Ok(xpoint_train::data::Subset::new(dataset, keep)?)
}

/// Loads `--config` (or the embedded default pipeline) with the build context for its folder.
pub fn load_config(path: Option<&Path>) -> anyhow::Result<(ExperimentConfig, BuildContext)> {
    match path {
        Some(p) => {
            let cfg = ExperimentConfig::from_file(p)?;
            let ctx = BuildContext {
                base_dir: p.parent().map(Path::to_path_buf),
                ..BuildContext::default()
            };
            Ok((cfg, ctx))
        }
        None => Ok((
            ExperimentConfig::default_pipeline().context("embedded default pipeline")?,
            BuildContext::default(),
        )),
    }
}

/// A flag that the first Ctrl-C sets, so that a long job checkpoints and stops after the step
/// in flight; a second Ctrl-C ends the process at once (exit status 130).
pub fn interrupt_flag() -> Arc<AtomicBool> {
    static FLAG: OnceLock<Arc<AtomicBool>> = OnceLock::new();
    FLAG.get_or_init(|| {
        let flag = Arc::new(AtomicBool::new(false));
        let seen = flag.clone();
        let installed = ctrlc::set_handler(move || {
            if seen.swap(true, Ordering::SeqCst) {
                std::process::exit(130);
            }
            eprintln!(
                "\ninterrupted: checkpointing after the step in flight (Ctrl-C again to quit now)"
            );
        });
        if let Err(e) = installed {
            eprintln!("warning: no Ctrl-C handler ({e}); create RUN/STOP to stop a run");
        }
        flag
    })
    .clone()
}
