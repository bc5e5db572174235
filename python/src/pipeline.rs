//! The native `Pipeline`: built once from a config, then registering and detecting many
//! times. Building, decoding and the registration itself run with the GIL released.

use std::path::{Path, PathBuf};

use pyo3::prelude::*;
use pyo3::types::{PyDict, PyTuple};
use xpoint::{Detector, Error, Spectrum};

use crate::arrays;
use crate::config::{self, ConfigSource};
use crate::convert::Source;
use crate::errors::{guarded, Failure, Outcome};

/// A registration pipeline built from a config (see `xpoint.Pipeline`).
#[pyclass(frozen, module = "xpoint._xpoint", name = "Pipeline")]
pub struct NativePipeline {
    pipeline: xpoint::Pipeline,
    config_yaml: String,
}

#[pymethods]
impl NativePipeline {
    #[new]
    #[pyo3(signature = (config_path=None, config_text=None, weights=None))]
    fn new(
        py: Python<'_>,
        config_path: Option<PathBuf>,
        config_text: Option<String>,
        weights: Option<PathBuf>,
    ) -> PyResult<Self> {
        let source = ConfigSource::from_args(config_path, config_text).map_err(|f| f.raise(py))?;
        py.detach(|| guarded(|| build(&source, weights.as_deref())))
            .map_err(|f| f.raise(py))
    }

    /// Registers `first` onto `second`; the keyword arguments of `xpoint.Registration`.
    fn register<'py>(
        &self,
        py: Python<'py>,
        first: &Bound<'py, PyAny>,
        second: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyDict>> {
        let raise = |f: Failure| f.raise(py);
        let (a, b) = (
            Source::extract(first).map_err(raise)?,
            Source::extract(second).map_err(raise)?,
        );
        let (max, down) = (self.pipeline.max_pixels, self.pipeline.downscale);
        let reg = py
            .detach(|| {
                guarded(|| {
                    let fail = |e: Error| Failure::from_error(&e, &[]);
                    let a = a.load_within("first image", max, down)?;
                    let b = b.load_within("second image", max, down)?;
                    let mut reg = self.pipeline.register(&a.image, &b.image).map_err(fail)?;
                    reg.to_full_resolution(a.factors(), b.factors())
                        .map_err(fail)?;
                    Ok(reg)
                })
            })
            .map_err(raise)?;
        arrays::registration(py, &reg)
    }

    /// Keypoints and descriptors of one image by the pipeline's detector; `thermal` takes the
    /// image as thermal (a model with an encoder per spectrum runs its thermal one).
    #[pyo3(signature = (image, thermal=false))]
    fn detect<'py>(
        &self,
        py: Python<'py>,
        image: &Bound<'py, PyAny>,
        thermal: bool,
    ) -> PyResult<Bound<'py, PyTuple>> {
        let size = (self.pipeline.max_pixels, self.pipeline.downscale);
        let bound = for_spectrum(self.pipeline.detector.as_ref(), thermal);
        let detector = bound.as_deref().unwrap_or(self.pipeline.detector.as_ref());
        detect_with(py, detector, size, image)
    }

    /// The resolved config (every default filled in) as YAML, as `register --out` writes it.
    #[getter]
    fn config_yaml(&self) -> &str {
        &self.config_yaml
    }
}

/// Loads the config and builds the whole pipeline.
fn build(source: &ConfigSource, weights: Option<&Path>) -> Outcome<NativePipeline> {
    let (cfg, ctx) = config::load(source, weights)?;
    let fail = |e: Error| Failure::from_error(&e, &weights.into_iter().collect::<Vec<_>>());
    let pipeline = cfg.build_pipeline(&ctx).map_err(fail)?;
    let config_yaml = cfg.to_yaml().map_err(fail)?;
    Ok(NativePipeline {
        pipeline,
        config_yaml,
    })
}

/// A detector with the working size it runs within (`infer.max_pixels`, `infer.downscale`).
pub type SizedDetector = (Box<dyn Detector>, (usize, bool));

/// Loads the config and builds only its detector, as `xpoint detect` does.
pub fn build_detector(source: &ConfigSource, weights: Option<&Path>) -> Outcome<SizedDetector> {
    let (cfg, ctx) = config::load(source, weights)?;
    let fail = |e: Error| Failure::from_error(&e, &weights.into_iter().collect::<Vec<_>>());
    xpoint::config::check_max_pixels(cfg.infer.max_pixels)
        .map_err(|e| xpoint::config::keyed(e, "infer.max_pixels"))
        .map_err(fail)?;
    let detector = cfg.build_detector(&ctx).map_err(fail)?;
    Ok((detector, (cfg.infer.max_pixels, cfg.infer.downscale)))
}

/// The detector bound to thermal images when `thermal` is set and it treats the spectra apart
/// (`model.multispectral`), as `xpoint detect --thermal`; `None` means `detector` itself.
pub fn for_spectrum(detector: &dyn Detector, thermal: bool) -> Option<Box<dyn Detector>> {
    thermal
        .then(|| detector.for_spectrum(Spectrum::Thermal))
        .flatten()
}

/// `(keypoints, descriptors)` of `image` by `detector` within the working size `(max_pixels,
/// downscale)`, in the image's own pixels, the GIL released while it runs.
pub fn detect_with<'py>(
    py: Python<'py>,
    detector: &dyn Detector,
    (max, down): (usize, bool),
    image: &Bound<'py, PyAny>,
) -> PyResult<Bound<'py, PyTuple>> {
    let source = Source::extract(image).map_err(|f| f.raise(py))?;
    let features = py
        .detach(|| {
            guarded(|| {
                let scaled = source.load_within("image", max, down)?;
                let mut features = detector
                    .detect(&scaled.image)
                    .map_err(|e| Failure::from_error(&e, &[]))?;
                features.to_full_resolution(scaled.factors());
                Ok(features)
            })
        })
        .map_err(|f| f.raise(py))?;
    PyTuple::new(
        py,
        [
            arrays::keypoints(py, &features)?,
            arrays::descriptors(py, &features)?,
        ],
    )
}
