//! Failures as Python exceptions: the classes of `xpoint.errors`, chosen from the library's
//! error variant, carrying the message that the CLI prints for the same error.

use std::path::Path;

use pyo3::exceptions::{PyFileNotFoundError, PyRuntimeError, PyTypeError, PyValueError};
use pyo3::prelude::*;
use xpoint::Error;

/// Which exception a failure raises.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kind {
    /// `MissingFileError` (a `FileNotFoundError`): an image, config or weights file is absent.
    MissingFile,
    /// `ConfigError` (a `ValueError`): the config does not parse or validate.
    Config,
    /// `InputError` (a `ValueError`): an image that cannot be decoded or an unusable array.
    Input,
    /// `TypeError`: an argument of the wrong Python type.
    Type,
    /// `Error`: anything else the library reports.
    Other,
}

impl Kind {
    /// The class name in `xpoint.errors`, or `None` for a built-in exception.
    fn class_name(self) -> Option<&'static str> {
        match self {
            Kind::MissingFile => Some("MissingFileError"),
            Kind::Config => Some("ConfigError"),
            Kind::Input => Some("InputError"),
            Kind::Type => None,
            Kind::Other => Some("Error"),
        }
    }
}

/// A failure made without the GIL and raised once it is held again.
#[derive(Debug)]
pub struct Failure {
    kind: Kind,
    message: String,
}

/// The result of work that may fail.
pub type Outcome<T> = std::result::Result<T, Failure>;

impl Failure {
    /// A failure of the given kind.
    pub fn new(kind: Kind, message: impl Into<String>) -> Self {
        Failure {
            kind,
            message: message.into(),
        }
    }

    /// Which exception it raises.
    pub fn kind(&self) -> Kind {
        self.kind
    }

    /// An unusable argument value (`InputError`).
    pub fn input(message: impl Into<String>) -> Self {
        Self::new(Kind::Input, message)
    }

    /// A library error. `files` are the files the call named whose absence the library may
    /// report as a config error (a missing weights file fails the detector's build): a missing
    /// one makes it a missing-file error, with the library's message unchanged.
    pub fn from_error(e: &Error, files: &[&Path]) -> Self {
        let kind = match e {
            Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound => {
                Kind::MissingFile
            }
            Error::Image { path, .. } | Error::Checkpoint { path, .. } if !path.exists() => {
                Kind::MissingFile
            }
            Error::Config { .. } | Error::UnknownComponent(_)
                if files.iter().any(|f| !f.exists()) =>
            {
                Kind::MissingFile
            }
            Error::Config { .. } | Error::UnknownComponent(_) => Kind::Config,
            Error::Image { .. }
            | Error::InvalidValue { .. }
            | Error::SizeMismatch { .. }
            | Error::NonFinite(_) => Kind::Input,
            _ => Kind::Other,
        };
        Self::new(kind, e.to_string())
    }

    /// The Python exception. The classes live in the pure-Python `xpoint.errors`, which can
    /// subclass both `xpoint.Error` and a built-in; the built-in alone is the fallback when the
    /// native module is imported without its package.
    pub fn raise(self, py: Python<'_>) -> PyErr {
        let Failure { kind, message } = self;
        if let Some(name) = kind.class_name() {
            let made = py
                .import("xpoint.errors")
                .and_then(|m| m.getattr(name))
                .and_then(|class| class.call1((message.as_str(),)));
            if let Ok(exc) = made {
                return PyErr::from_value(exc);
            }
        }
        match kind {
            Kind::MissingFile => PyFileNotFoundError::new_err(message),
            Kind::Config | Kind::Input => PyValueError::new_err(message),
            Kind::Type => PyTypeError::new_err(message),
            Kind::Other => PyRuntimeError::new_err(message),
        }
    }
}

/// Runs library work, turning a panic (a bug, never the user's doing) into an `xpoint.Error`
/// rather than letting it reach Python as a `PanicException`.
pub fn guarded<T>(work: impl FnOnce() -> Outcome<T>) -> Outcome<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(work)).unwrap_or_else(|payload| {
        let what = payload
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| payload.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "unknown panic".to_string());
        Err(Failure::new(
            Kind::Other,
            format!("internal error (please report it): {what}"),
        ))
    })
}
