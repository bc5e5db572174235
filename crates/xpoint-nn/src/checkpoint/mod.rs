//! Importing the reference's checkpoints: PyTorch `.pth` files (the zip written by
//! `torch.save`, torch ≥ 1.6) and safetensors files, read into f32 tensors under their original
//! key names, then mapped to ours through one explicit [`KeyTable`] and loaded into a
//! [`ParamStore`](crate::ParamStore).
//!
//! ```no_run
//! use xpoint_nn::checkpoint::{import_into, read_checkpoint, KeyTable};
//! use xpoint_nn::ParamStore;
//! # fn main() -> xpoint_core::Result<()> {
//! let store = ParamStore::new(0); // filled by building a model
//! let ckpt = read_checkpoint("latest.model".as_ref())?;
//! let report = import_into(&store, &ckpt, &KeyTable::preset("xpoint")?)?;
//! println!("{report}");
//! # Ok(())
//! # }
//! ```

mod import;
mod keys;
mod pth;
mod strided;

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};

pub use import::{import_into, map_names, ImportReport, Mapped};
pub use keys::{KeyRule, KeyTable, KeyTablePreset};

use crate::{Error, Result};

/// The tensors of one checkpoint under the file's own key names.
#[derive(Clone, Debug)]
pub struct Checkpoint {
    /// The file it was read from.
    pub path: PathBuf,
    /// The key of the dict that held the state dict (`model_state_dict`, `state_dict`, `model`),
    /// `None` when the file is the state dict itself.
    pub root: Option<String>,
    /// Every float tensor, converted to contiguous f32 on the CPU, sorted by name.
    pub tensors: Vec<(String, Tensor)>,
    /// Names of the entries that are not float tensors (integer buffers such as batch norm's
    /// `num_batches_tracked`, other values), sorted.
    pub skipped: Vec<String>,
}

impl Checkpoint {
    /// The tensor `name`, if present.
    pub fn get(&self, name: &str) -> Option<&Tensor> {
        self.tensors.iter().find(|(n, _)| n == name).map(|(_, t)| t)
    }
}

/// Reads a checkpoint: `.safetensors` by extension, anything else as a `torch.save` zip.
pub fn read_checkpoint(path: &Path) -> Result<Checkpoint> {
    if !path.is_file() {
        let e = std::io::Error::new(std::io::ErrorKind::NotFound, "checkpoint not found");
        return Err(Error::io(path, e));
    }
    let is_safetensors = path
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
    let mut ckpt = if is_safetensors {
        read_safetensors(path)?
    } else {
        pth::read_pth(path)?
    };
    // candle's unpickler does not keep the file's order (it reverses each SETITEMS batch), so
    // both formats are sorted, which also makes reports reproducible.
    ckpt.tensors.sort_by(|a, b| a.0.cmp(&b.0));
    ckpt.skipped.sort();
    Ok(ckpt)
}

fn read_safetensors(path: &Path) -> Result<Checkpoint> {
    let map = candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| Error::checkpoint(path, "", e))?;
    let mut tensors = Vec::with_capacity(map.len());
    let mut skipped = Vec::new();
    for (name, t) in map {
        if t.dtype().is_float() {
            let t = t
                .to_dtype(DType::F32)
                .map_err(|e| Error::checkpoint(path, &name, e))?;
            tensors.push((name, t));
        } else {
            skipped.push(name);
        }
    }
    Ok(Checkpoint {
        path: path.to_path_buf(),
        root: None,
        tensors,
        skipped,
    })
}

/// Writes `tensors` to a safetensors file atomically (a temporary file beside it, renamed).
pub fn save_safetensors(path: &Path, tensors: &[(String, Tensor)]) -> Result<()> {
    let map: HashMap<&str, Tensor> = tensors
        .iter()
        .map(|(n, t)| (n.as_str(), t.clone()))
        .collect();
    if map.len() != tensors.len() {
        return Err(Error::checkpoint(path, "", "duplicate tensor names"));
    }
    xpoint_core::io::write_atomic_to_path(path, |tmp| {
        candle_core::safetensors::save(&map, tmp).map_err(|e| Error::checkpoint(path, "", e))
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn safetensors_round_trip_skips_integers() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.safetensors");
        let a = Tensor::new(&[1.5f32, -2.0], &Device::Cpu).unwrap();
        let h = Tensor::new(&[0.25f64], &Device::Cpu).unwrap();
        save_safetensors(&p, &[("b".into(), a.clone()), ("a".into(), h)]).unwrap();
        let mut map = HashMap::new();
        map.insert("n".to_string(), Tensor::new(&[3i64], &Device::Cpu).unwrap());
        map.insert("x".to_string(), a);
        let q = dir.path().join("i.safetensors");
        candle_core::safetensors::save(&map, &q).unwrap();

        let c = read_checkpoint(&p).unwrap();
        let names: Vec<&str> = c.tensors.iter().map(|(n, _)| n.as_str()).collect();
        assert_eq!(names, ["a", "b"]);
        assert_eq!(c.get("a").unwrap().dtype(), DType::F32);
        let c = read_checkpoint(&q).unwrap();
        assert_eq!(c.skipped, ["n"]);
        assert_eq!(c.tensors.len(), 1);
    }

    #[test]
    fn missing_and_corrupt_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let e = read_checkpoint(&dir.path().join("none.pth")).unwrap_err();
        assert!(matches!(e, Error::Io { .. }) && e.to_string().contains("none.pth"));
        let p = dir.path().join("bad.safetensors");
        std::fs::write(&p, b"\x10\0\0\0\0\0\0\0{not json").unwrap();
        let e = read_checkpoint(&p).unwrap_err();
        assert!(matches!(e, Error::Checkpoint { .. }), "{e}");
        assert!(e.to_string().contains("bad.safetensors"), "{e}");
    }
}
