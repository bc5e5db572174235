//! Stage A: pseudo labels by multispectral homographic adaptation (fidelity §2).

pub mod acceptance;
pub mod adaptation;
pub mod labelset;
pub mod nms;
pub mod output;
pub mod prob;
#[cfg(feature = "hdf5")]
pub mod reference;
pub mod run;

pub use acceptance::{GaussianProductConfig, ProposedWindowConfig, Window, WindowConfig};
pub use adaptation::{Accumulator, AdaptationSettings, HomographicAdaptation};
pub use labelset::{LabelHeader, LabelSet, LabelWriter, PairLabels};
pub use output::{read_labels, recorded_modalities};
#[cfg(feature = "hdf5")]
pub use reference::{read_reference_labels, write_reference_labels};

/// Reads the reference's label HDF5 (fidelity §2.6): this build has no HDF5 support.
#[cfg(not(feature = "hdf5"))]
pub fn read_reference_labels(path: impl AsRef<std::path::Path>) -> xpoint_core::Result<LabelSet> {
    Err(crate::no_hdf5(path.as_ref()))
}

/// Writes a label set in the reference's HDF5 layout: this build has no HDF5 support.
#[cfg(not(feature = "hdf5"))]
pub fn write_reference_labels(
    path: impl AsRef<std::path::Path>,
    _set: &LabelSet,
) -> xpoint_core::Result<()> {
    Err(crate::no_hdf5(path.as_ref()))
}
pub use run::{header_for, label_dataset, pair_rng, LabelRunSummary};
