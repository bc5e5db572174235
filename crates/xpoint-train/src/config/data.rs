//! The `data` section: how datasets are read (fidelity §6.1). Defaults are the reference's
//! `ImagePairDataset` defaults, kept in the `Default` impl below.

use serde::{Deserialize, Serialize};

/// Dataset reading settings, for every command that opens a dataset with a config.
#[derive(Clone, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DataConfig {
    /// HDF5 datasets: read each pair's `thermal_raw` instead of its `thermal` image (false),
    /// as the reference's `raw_thermal`. A pair with neither uses its optical image twice;
    /// one with only the other of the two is an error. Folder datasets ignore it.
    pub raw_thermal: bool,
}
