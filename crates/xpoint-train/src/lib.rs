//! Training-side stages of xpoint: pair datasets, augmentation, pseudo-label export by
//! homographic adaptation, and the trainer.
//!
//! Stage A (pseudo labels, fidelity §2) lives in [`labels`]: a base detector is run on an aligned
//! pair under random homographies, the two spectra's detections are combined by a
//! [`xpoint_core::Acceptance`] rule, and the result is written to a resumable
//! [`labels::LabelSet`] file. Pairs come from [`data`]. Evaluation on persisted test sets
//! (fidelity §7.5–§7.6) lives in [`eval`], and [`ablation`] runs all three stages for every row of an ablation table.

pub mod ablation;
pub mod config;
pub mod data;
pub mod eval;
pub mod labels;
pub mod train;

pub use config::ExperimentConfig;

/// The error for an HDF5 file in a build without the `hdf5` feature.
#[cfg(not(feature = "hdf5"))]
pub(crate) fn no_hdf5(path: &std::path::Path) -> xpoint_core::Error {
    xpoint_core::Error::msg(format!(
        "{}: this build of xpoint reads no HDF5 files; rebuild with the `hdf5` feature \
         (cargo build -p xpoint-cli --features hdf5, with libhdf5-dev installed)",
        path.display()
    ))
}
