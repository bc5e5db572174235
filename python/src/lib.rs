//! xpoint-python: the native module `xpoint._xpoint` behind the Python package `xpoint`.
//! It loads configs and images exactly as the `xpoint` CLI does, runs the library with the
//! GIL released, and raises the exceptions of `xpoint.errors` with the CLI's messages. The
//! typed, documented API is the pure-Python package (`python/xpoint`).

mod arrays;
mod config;
mod convert;
mod errors;
mod pipeline;

use std::path::PathBuf;

use pyo3::prelude::*;
use pyo3::types::PyTuple;
use xpoint::registry::catalog;
use xpoint::Image;

use crate::config::ConfigSource;
use crate::errors::{guarded, Failure};

/// `(keypoints, descriptors)` of one image by the config's detector, as `xpoint detect`.
#[pyfunction]
#[pyo3(signature = (image, config_path=None, config_text=None, weights=None, thermal=false))]
fn detect<'py>(
    py: Python<'py>,
    image: &Bound<'py, PyAny>,
    config_path: Option<PathBuf>,
    config_text: Option<String>,
    weights: Option<PathBuf>,
    thermal: bool,
) -> PyResult<Bound<'py, PyTuple>> {
    let source = ConfigSource::from_args(config_path, config_text).map_err(|f| f.raise(py))?;
    let (detector, size) = py
        .detach(|| guarded(|| pipeline::build_detector(&source, weights.as_deref())))
        .map_err(|f| f.raise(py))?;
    let detector = pipeline::for_spectrum(detector.as_ref(), thermal).unwrap_or(detector);
    pipeline::detect_with(py, detector.as_ref(), size, image)
}

/// Every registered component as `(kind, name, summary, example_yaml)`, sorted by kind and
/// name, as `xpoint list --examples` prints them.
#[pyfunction]
fn components() -> Vec<(&'static str, &'static str, &'static str, &'static str)> {
    catalog()
        .into_iter()
        .map(|c| (c.kind.label(), c.name, c.summary, c.example_yaml))
        .collect()
}

/// An image file decoded and converted as the CLI reads it: float32 in [0, 1], `(H, W)` for
/// gray files and `(H, W, 3)` for colour ones.
#[pyfunction]
fn load_image(py: Python<'_>, path: PathBuf) -> PyResult<Bound<'_, PyAny>> {
    let image = py
        .detach(|| guarded(|| Image::load(&path).map_err(|e| Failure::from_error(&e, &[]))))
        .map_err(|f| f.raise(py))?;
    arrays::pixels(py, image)
}

#[pymodule]
fn _xpoint(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add("__version__", env!("CARGO_PKG_VERSION"))?;
    m.add_class::<pipeline::NativePipeline>()?;
    m.add_function(wrap_pyfunction!(detect, m)?)?;
    m.add_function(wrap_pyfunction!(components, m)?)?;
    m.add_function(wrap_pyfunction!(load_image, m)?)?;
    Ok(())
}
