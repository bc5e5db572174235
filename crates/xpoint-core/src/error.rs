//! The one public error type of xpoint.
//!
//! Every variant names what is at fault: the file, the config key path, or the offending value,
//! so that a user can fix the input without reading the source.

use std::path::{Path, PathBuf};

/// Result alias used across the workspace.
pub type Result<T, E = Error> = std::result::Result<T, E>;

/// Every error xpoint reports.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum Error {
    /// A file could not be read or written.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file at fault.
        path: PathBuf,
        /// The underlying I/O error.
        source: std::io::Error,
    },
    /// An image file is missing, corrupt, truncated or in an unsupported format.
    #[error("image {}: {reason}", path.display())]
    Image {
        /// The image file at fault.
        path: PathBuf,
        /// What went wrong.
        reason: String,
    },
    /// A checkpoint (PyTorch `.pth` or safetensors) is missing parts, corrupt, or holds an
    /// entry that cannot be read.
    #[error("checkpoint {}{}: {reason}", path.display(), fmt_key(key))]
    Checkpoint {
        /// The checkpoint file.
        path: PathBuf,
        /// The entry at fault (a state-dict key or an archive member), empty for the whole file.
        key: String,
        /// What went wrong.
        reason: String,
    },
    /// A configuration file could not be parsed, or holds an invalid key or value.
    #[error("{}: {reason}", fmt_place(file, key))]
    Config {
        /// The config file (or `<inline>` for strings).
        file: PathBuf,
        /// Dotted key path inside the file (`model.encoder.depths`), empty for the document root.
        key: String,
        /// What went wrong, including the valid choices where there are any.
        reason: String,
    },
    /// A parameter has a value outside its valid range.
    #[error("invalid value for `{key}`: {value} ({reason})")]
    InvalidValue {
        /// The parameter name (a config key where there is one).
        key: String,
        /// The value given.
        value: String,
        /// Why it is rejected.
        reason: String,
    },
    /// Two inputs that must agree in size do not.
    #[error("size mismatch: {what}")]
    SizeMismatch {
        /// Which sizes disagree, with both values.
        what: String,
    },
    /// A homography or other geometric quantity is degenerate (singular, non-finite, collinear).
    #[error("degenerate geometry: {0}")]
    Degenerate(String),
    /// Fewer inputs than an algorithm needs.
    #[error("too few {what}: need at least {needed}, got {got}")]
    TooFew {
        /// What is counted (matches, correspondences, keypoints).
        what: String,
        /// The minimum needed.
        needed: usize,
        /// How many there were.
        got: usize,
    },
    /// A NaN or infinite value where a finite one is required.
    #[error("non-finite value in {0}")]
    NonFinite(String),
    /// A tensor operation failed (the `candle` feature, which the network crates turn on).
    #[cfg(feature = "candle")]
    #[error("tensor: {0}")]
    Tensor(#[from] candle_core::Error),
    /// An error of a component outside xpoint (a plugin), in its own type.
    #[error("{component}: {source}")]
    Component {
        /// The component's registered name.
        component: String,
        /// The component's own error.
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    /// A config names a component `type` (or none) that no linked crate registers.
    #[error("{0}")]
    UnknownComponent(Box<UnknownComponent>),
    /// Anything else, with a message that names what failed.
    #[error("{0}")]
    Msg(String),
}

/// What [`Error::UnknownComponent`] knows: where the slot is, what it was given, and the
/// valid choices.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct UnknownComponent {
    /// The config file.
    pub file: PathBuf,
    /// Dotted key path of the slot.
    pub key: String,
    /// The slot's label (`matcher`, `encoder`, …).
    pub kind: String,
    /// The name given (empty when the mapping has no `type`).
    pub name: String,
    /// The registered names for the slot.
    pub choices: Vec<String>,
}

impl std::fmt::Display for UnknownComponent {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "config {}{}: {}; valid {} types: {}",
            self.file.display(),
            fmt_key(&self.key),
            fmt_unknown(&self.kind, &self.name),
            self.kind,
            fmt_choices(&self.choices)
        )
    }
}

fn fmt_unknown(kind: &str, name: &str) -> String {
    if name.is_empty() {
        format!("the {kind} has no `type`")
    } else {
        format!("unknown {kind} type `{name}`")
    }
}

fn fmt_choices(choices: &[String]) -> String {
    if choices.is_empty() {
        "none are linked into this build".to_string()
    } else {
        choices.join(", ")
    }
}

fn fmt_key(key: &str) -> String {
    if key.is_empty() {
        String::new()
    } else {
        format!(" at `{key}`")
    }
}

/// `config FILE at `KEY``, leaving out whichever is unknown.
fn fmt_place(file: &Path, key: &str) -> String {
    match (file.as_os_str().is_empty(), key.is_empty()) {
        (false, false) => format!("config {} at `{key}`", file.display()),
        (false, true) => format!("config {}", file.display()),
        (true, false) => format!("config key `{key}`"),
        (true, true) => "config".into(),
    }
}

impl Error {
    /// An I/O error on `path`.
    pub fn io(path: impl AsRef<Path>, source: std::io::Error) -> Self {
        Error::Io {
            path: path.as_ref().to_path_buf(),
            source,
        }
    }

    /// An image error on `path`.
    pub fn image(path: impl AsRef<Path>, reason: impl Into<String>) -> Self {
        Error::Image {
            path: path.as_ref().to_path_buf(),
            reason: reason.into(),
        }
    }

    /// A checkpoint error on entry `key` (empty for the whole file) of `path`.
    pub fn checkpoint(
        path: impl AsRef<Path>,
        key: impl Into<String>,
        reason: impl std::fmt::Display,
    ) -> Self {
        Error::Checkpoint {
            path: path.as_ref().to_path_buf(),
            key: key.into(),
            reason: reason.to_string(),
        }
    }

    /// An invalid parameter value.
    pub fn invalid(
        key: impl Into<String>,
        value: impl std::fmt::Display,
        reason: impl Into<String>,
    ) -> Self {
        Error::InvalidValue {
            key: key.into(),
            value: value.to_string(),
            reason: reason.into(),
        }
    }

    /// A plugin's own error, under its registered name.
    pub fn component(
        component: impl Into<String>,
        source: impl std::error::Error + Send + Sync + 'static,
    ) -> Self {
        Error::Component {
            component: component.into(),
            source: Box::new(source),
        }
    }

    /// A free-form error message.
    pub fn msg(msg: impl Into<String>) -> Self {
        Error::Msg(msg.into())
    }
}

/// Returns early with [`Error::InvalidValue`] unless `cond` holds.
#[macro_export]
macro_rules! ensure_valid {
    ($cond:expr, $key:expr, $value:expr, $reason:expr) => {
        if !$cond {
            return Err($crate::Error::invalid($key, $value, $reason));
        }
    };
}
