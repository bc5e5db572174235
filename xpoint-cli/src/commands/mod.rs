//! One module per subcommand.

pub mod detect;
pub mod eval;
pub mod label;
pub mod list;
pub mod make_test_set;
pub mod register;
pub mod show_labels;
pub mod validate;

use std::path::Path;

use anyhow::Context;
use xpoint_core::{BuildContext, ExperimentConfig};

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
