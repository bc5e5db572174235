//! Configs as the CLI loads them: `--config FILE` (relative paths inside resolve against the
//! file's folder), YAML text (a Python dict, as JSON, which is YAML) through the same
//! loader, or the embedded default pipeline; then `--weights`.

use std::path::{Path, PathBuf};

use xpoint::{BuildContext, ExperimentConfig};

use crate::errors::{Failure, Kind, Outcome};

/// What names a text config in its errors (`config <dict> at `infer.matcher`: …`).
const TEXT_ORIGIN: &str = "<dict>";

/// Where a config comes from.
pub enum ConfigSource {
    /// The embedded default pipeline (`xpoint register` without `--config`).
    Default,
    /// A YAML file.
    File(PathBuf),
    /// YAML (or JSON) text; relative paths resolve against the working folder.
    Text(String),
}

impl ConfigSource {
    /// From the native functions' two optional arguments, at most one of which is given.
    pub fn from_args(path: Option<PathBuf>, text: Option<String>) -> Outcome<Self> {
        match (path, text) {
            (None, None) => Ok(ConfigSource::Default),
            (Some(p), None) => Ok(ConfigSource::File(p)),
            (None, Some(t)) => Ok(ConfigSource::Text(t)),
            (Some(_), Some(_)) => Err(Failure::new(
                Kind::Type,
                "give a config path or a config text, not both",
            )),
        }
    }
}

/// The experiment config with `weights` applied, and the build context for it.
pub fn load(
    source: &ConfigSource,
    weights: Option<&Path>,
) -> Outcome<(ExperimentConfig, BuildContext)> {
    let files: Vec<&Path> = weights.into_iter().collect();
    let fail = |e: xpoint::Error| Failure::from_error(&e, &files);
    let (mut cfg, ctx) = match source {
        ConfigSource::Default => (
            ExperimentConfig::default_pipeline().map_err(fail)?,
            BuildContext::default(),
        ),
        ConfigSource::File(p) => (
            ExperimentConfig::from_file(p).map_err(fail)?,
            BuildContext {
                base_dir: p.parent().map(Path::to_path_buf),
                ..BuildContext::default()
            },
        ),
        ConfigSource::Text(t) => (
            ExperimentConfig::from_yaml_str(t, TEXT_ORIGIN).map_err(fail)?,
            BuildContext::default(),
        ),
    };
    if let Some(w) = weights {
        // As `--weights`: relative to the working folder, not to the config file.
        let abs = std::path::absolute(w)
            .map_err(|e| Failure::input(format!("weights {}: {e}", w.display())))?;
        cfg.set_weights(&abs).map_err(|e| {
            let inner = Failure::from_error(&e, &files);
            Failure::new(inner.kind(), format!("weights {}: {e}", w.display()))
        })?;
    }
    Ok((cfg, ctx))
}
