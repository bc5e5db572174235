//! Aligned image-pair datasets (fidelity §6.1): the folder layout (one folder per modality with
//! the same file names) and the reference's HDF5 files (one group per pair).

mod folder;
#[cfg(feature = "hdf5")]
mod hdf5;
mod subset;

use std::path::Path;

use xpoint_core::{Image, Result};

use crate::config::DataConfig;

pub use folder::{FolderPairs, KNOWN_MODALITIES};
#[cfg(feature = "hdf5")]
pub use hdf5::Hdf5Pairs;
pub use subset::{split_names, Subset};

/// One aligned pair: the first and second modality's gray images, of the same size.
#[derive(Clone, Debug, PartialEq)]
pub struct ImagePair {
    /// The member name (file name with extension, or HDF5 group name).
    pub name: String,
    /// The first modality's image (optical for HDF5).
    pub first: Image,
    /// The second modality's image (thermal for HDF5).
    pub second: Image,
}

/// A set of aligned pairs, addressed by name. Implementations check at open time that every
/// pair is complete and that both images of a pair have the same size.
pub trait PairDataset: Send + Sync + std::fmt::Debug {
    /// Member names, sorted.
    fn names(&self) -> &[String];
    /// The names of the first and second modality.
    fn modalities(&self) -> [String; 2];
    /// Loads one pair as gray images in `[0, 1]`.
    fn load(&self, name: &str) -> Result<ImagePair>;
}

/// Opens `path` as a pair dataset: an `.h5`/`.hdf5` file, or a folder with one subfolder per
/// modality. `modalities` names the two subfolders; `None` picks the first of
/// [`KNOWN_MODALITIES`] present (for HDF5 it must be `None` or `optical`/`thermal`).
pub fn open_pairs(
    path: impl AsRef<Path>,
    modalities: Option<[&str; 2]>,
) -> Result<Box<dyn PairDataset>> {
    open_pairs_with(path, modalities, &DataConfig::default())
}

/// [`open_pairs`] with the `data` section's settings. For HDF5, `modalities`
/// `optical`/`thermal_raw` reads the raw thermal images as `data.raw_thermal` does (so that
/// the modalities a label file records reopen the same images).
pub fn open_pairs_with(
    path: impl AsRef<Path>,
    modalities: Option<[&str; 2]>,
    data: &DataConfig,
) -> Result<Box<dyn PairDataset>> {
    let path = path.as_ref();
    let is_h5 = path.is_file()
        && path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "h5" | "hdf5"));
    if !is_h5 {
        return Ok(Box::new(FolderPairs::open(path, modalities)?));
    }
    let raw = match modalities {
        None => data.raw_thermal,
        Some(["optical", "thermal_raw"]) => true,
        Some(["optical", "thermal"]) if !data.raw_thermal => false,
        Some(m) => {
            let why = if m == ["optical", "thermal"] {
                "data.raw_thermal is set: the second modality is `thermal_raw`"
            } else {
                "HDF5 datasets hold `optical` and `thermal` (or `thermal_raw`)"
            };
            return Err(xpoint_core::Error::invalid("modalities", m.join(","), why));
        }
    };
    open_hdf5(path, raw)
}

#[cfg(feature = "hdf5")]
fn open_hdf5(path: &Path, raw_thermal: bool) -> Result<Box<dyn PairDataset>> {
    Ok(Box::new(Hdf5Pairs::open_with(path, raw_thermal)?))
}

#[cfg(not(feature = "hdf5"))]
fn open_hdf5(path: &Path, _raw_thermal: bool) -> Result<Box<dyn PairDataset>> {
    Err(crate::no_hdf5(path))
}
