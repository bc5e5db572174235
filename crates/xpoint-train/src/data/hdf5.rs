//! The reference's HDF5 datasets: one top-level group per pair holding 2-D datasets `optical`
//! and `thermal` (floats in `[0, 1]`, used as stored, any numeric type converted to f32), and
//! optionally `thermal_raw`, read instead of `thermal` with `data.raw_thermal` (the second
//! modality is then named `thermal_raw`). A group with neither uses its optical image for both
//! slots; one with only the other of the two is an error, where the reference raises a
//! `KeyError` at load time.

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use hdf5_metno as h5;
use xpoint_core::{Error, Image, Result};

use super::{ImagePair, PairDataset};

/// An HDF5 pair file, checked at open: every group has a 2-D `optical` dataset, and `thermal`
/// (when present) has the same shape.
#[derive(Debug)]
pub struct Hdf5Pairs {
    path: PathBuf,
    // The HDF5 library serialises calls anyway; the lock keeps the handle's use simple.
    file: Mutex<h5::File>,
    names: Vec<String>,
    /// `thermal` or `thermal_raw`.
    thermal: &'static str,
}

/// The thermal dataset read with `raw_thermal` off and on.
const THERMAL: [&str; 2] = ["thermal", "thermal_raw"];

fn h5err(path: &Path, member: &str, e: h5::Error) -> Error {
    Error::msg(format!("{}:{member}: {e}", path.display()))
}

fn shape_2d(path: &Path, member: &str, ds: &h5::Dataset) -> Result<(usize, usize)> {
    match ds.shape().as_slice() {
        [h, w] if *h > 0 && *w > 0 => Ok((*w, *h)),
        other => Err(Error::msg(format!(
            "{}:{member}: expected a non-empty 2-D image, got shape {other:?}",
            path.display()
        ))),
    }
}

impl Hdf5Pairs {
    /// Opens and checks `path`, reading `thermal`.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        Self::open_with(path, false)
    }

    /// Opens and checks `path`, reading `thermal_raw` instead of `thermal` when `raw_thermal`.
    pub fn open_with(path: impl AsRef<Path>, raw_thermal: bool) -> Result<Self> {
        let path = path.as_ref();
        let [thermal, other] = if raw_thermal {
            [THERMAL[1], THERMAL[0]]
        } else {
            THERMAL
        };
        let file = h5::File::open(path).map_err(|e| h5err(path, "/", e))?;
        let mut names = file.member_names().map_err(|e| h5err(path, "/", e))?;
        names.sort();
        for name in &names {
            let group = file.group(name).map_err(|e| h5err(path, name, e))?;
            let opt = format!("/{name}/optical");
            let o = group.dataset("optical").map_err(|e| h5err(path, &opt, e))?;
            let so = shape_2d(path, &opt, &o)?;
            if !group.link_exists(thermal) && group.link_exists(other) {
                let how = if raw_thermal {
                    "data.raw_thermal is set"
                } else {
                    "set data.raw_thermal to read it"
                };
                return Err(Error::msg(format!(
                    "{}:/{name} has `{other}` but no `{thermal}` ({how})",
                    path.display()
                )));
            }
            if group.link_exists(thermal) {
                let th = format!("/{name}/{thermal}");
                let t = group.dataset(thermal).map_err(|e| h5err(path, &th, e))?;
                let st = shape_2d(path, &th, &t)?;
                if so != st {
                    return Err(Error::SizeMismatch {
                        what: format!(
                            "{p}:{opt} is {}x{} but {p}:{th} is {}x{}",
                            so.0,
                            so.1,
                            st.0,
                            st.1,
                            p = path.display()
                        ),
                    });
                }
            }
        }
        Ok(Hdf5Pairs {
            path: path.to_path_buf(),
            file: Mutex::new(file),
            names,
            thermal,
        })
    }

    /// Writes pairs into a new HDF5 file in the reference's layout (for tests and tools).
    pub fn create(path: impl AsRef<Path>, pairs: &[ImagePair]) -> Result<()> {
        let path = path.as_ref();
        let file = h5::File::create(path).map_err(|e| h5err(path, "/", e))?;
        for p in pairs {
            let g = file
                .create_group(&p.name)
                .map_err(|e| h5err(path, &p.name, e))?;
            for (slot, img) in [("optical", &p.first), ("thermal", &p.second)] {
                let member = format!("/{}/{slot}", p.name);
                let gray = img.to_gray();
                let ds = g
                    .new_dataset::<f32>()
                    .shape([gray.height(), gray.width()])
                    .create(slot)
                    .map_err(|e| h5err(path, &member, e))?;
                ds.write_raw(gray.data())
                    .map_err(|e| h5err(path, &member, e))?;
            }
        }
        Ok(())
    }

    fn read(&self, file: &h5::File, name: &str, slot: &str) -> Result<Image> {
        let member = format!("/{name}/{slot}");
        let ds = file
            .dataset(&member)
            .map_err(|e| h5err(&self.path, &member, e))?;
        let (w, h) = shape_2d(&self.path, &member, &ds)?;
        let data = ds
            .read_raw::<f32>()
            .map_err(|e| h5err(&self.path, &member, e))?;
        Image::from_gray(w, h, data)
    }
}

impl PairDataset for Hdf5Pairs {
    fn names(&self) -> &[String] {
        &self.names
    }

    fn modalities(&self) -> [String; 2] {
        ["optical".into(), self.thermal.into()]
    }

    fn load(&self, name: &str) -> Result<ImagePair> {
        if !self.names.iter().any(|n| n == name) {
            return Err(Error::msg(format!(
                "{}: no group named {name:?}",
                self.path.display()
            )));
        }
        let file = self
            .file
            .lock()
            .map_err(|_| Error::msg(format!("{}: reader poisoned", self.path.display())))?;
        let first = self.read(&file, name, "optical")?;
        let group = file.group(name).map_err(|e| h5err(&self.path, name, e))?;
        let second = if group.link_exists(self.thermal) {
            self.read(&file, name, self.thermal)?
        } else {
            first.clone()
        };
        Ok(ImagePair {
            name: name.to_string(),
            first,
            second,
        })
    }
}
