//! One module per subcommand.

pub mod ablate;
pub mod convert;
pub mod detect;
pub mod eval;
pub mod label;
pub mod list;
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

/// Applies `--weights`: the checkpoint of the learned pipeline, relative to the working folder.
pub fn apply_weights(cfg: &mut ExperimentConfig, weights: Option<&Path>) -> anyhow::Result<()> {
    let Some(w) = weights else {
        return Ok(());
    };
    if cfg.infer.detector.is_some() || cfg.model.is_none() {
        anyhow::bail!(
            "--weights {}: the config runs a classical detector; give a config with a `model` \
             section (for example configs/xpoint-cnn.yaml)",
            w.display()
        );
    }
    let abs = std::path::absolute(w).with_context(|| format!("--weights {}", w.display()))?;
    cfg.infer.weights = Some(abs);
    Ok(())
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
