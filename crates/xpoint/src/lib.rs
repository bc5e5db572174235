//! xpoint: multispectral image registration. Given two images of one scene taken in different
//! bands (visible and thermal, near-infrared, long-wave infrared, SAR), find repeatable
//! keypoints, describe and match them across the spectral gap, reject outliers and estimate
//! the homography that aligns them, with classical components (RIFT2, SURF, MNN, MAGSAC++)
//! or the learned XPoint model.
//!
//! This crate is the one a program depends on: it re-exports the contract of `xpoint-core`
//! at its root and every other xpoint crate as a module, and links every built-in component
//! into the registry, so that configs can name them.
//!
//! ```no_run
//! use xpoint::{BuildContext, ExperimentConfig, Image};
//!
//! let config = ExperimentConfig::default_pipeline()?;
//! let pipeline = config.build_pipeline(&BuildContext::default())?;
//! let reg = pipeline.register(&Image::load("a.png")?, &Image::load("b.png")?)?;
//! if let Some(h) = reg.homography() {
//!     println!("{:?}", h.to_rows());
//! }
//! # Ok::<(), xpoint::Error>(())
//! ```

pub use xpoint_core::*;
pub use xpoint_train::ExperimentConfig;
pub use {
    xpoint_detectors as detectors, xpoint_encoders as encoders, xpoint_geometry as geometry,
    xpoint_heads as heads, xpoint_kernels as kernels, xpoint_matchers as matchers,
    xpoint_model as model, xpoint_nn as nn, xpoint_train as train, xpoint_viz as viz,
};
