//! Loading a checkpoint into a [`ParamStore`] through a [`KeyTable`], with a report of what
//! matched.

use std::collections::HashMap;
use std::fmt;

use candle_core::Tensor;

use super::{Checkpoint, KeyTable};
use crate::ParamStore;
use crate::{Error, Result};

/// What an import (or a conversion) did, by name.
#[derive(Clone, Debug, Default, PartialEq, Eq)]
pub struct ImportReport {
    /// Store names set from the checkpoint.
    pub loaded: Vec<String>,
    /// Store names the checkpoint has no tensor for (they keep their values).
    pub missing: Vec<String>,
    /// Checkpoint tensors, under our names, that the store does not have.
    pub unused: Vec<String>,
    /// Checkpoint entries under their original names that are not float tensors or that the
    /// table drops.
    pub skipped: Vec<String>,
}

impl fmt::Display for ImportReport {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "{} loaded, {} missing, {} unused, {} skipped",
            self.loaded.len(),
            self.missing.len(),
            self.unused.len(),
            self.skipped.len()
        )?;
        for (label, names) in [
            ("missing", &self.missing),
            ("unused", &self.unused),
            ("skipped", &self.skipped),
        ] {
            if !names.is_empty() {
                write!(f, "\n  {label}: {}", names.join(", "))?;
            }
        }
        Ok(())
    }
}

/// A checkpoint's float tensors under our names.
#[derive(Clone, Debug)]
pub struct Mapped {
    /// `(our name, tensor)`, sorted by our name.
    pub tensors: Vec<(String, Tensor)>,
    /// The checkpoint's skipped entries and the keys the table drops, original names, sorted.
    pub skipped: Vec<String>,
}

/// Applies `table` to every tensor name of `ckpt`; two keys that map to one name are an error.
pub fn map_names(ckpt: &Checkpoint, table: &KeyTable) -> Result<Mapped> {
    let mut seen: HashMap<String, &str> = HashMap::new();
    let mut tensors = Vec::with_capacity(ckpt.tensors.len());
    let mut skipped = ckpt.skipped.clone();
    for (name, t) in &ckpt.tensors {
        let Some(ours) = table.map(name) else {
            skipped.push(name.clone());
            continue;
        };
        if let Some(other) = seen.insert(ours.clone(), name) {
            let e = format!(
                "`{other}` and `{name}` both map to it (table {})",
                table.name()
            );
            return Err(Error::checkpoint(&ckpt.path, ours, e));
        }
        tensors.push((ours, t.clone()));
    }
    tensors.sort_by(|a, b| a.0.cmp(&b.0));
    skipped.sort();
    Ok(Mapped { tensors, skipped })
}

/// Sets every store variable that the checkpoint has (names through `table`). Shapes are all
/// checked first, so a mismatch (an error naming the key and both shapes) changes nothing.
pub fn import_into(
    store: &ParamStore,
    ckpt: &Checkpoint,
    table: &KeyTable,
) -> Result<ImportReport> {
    let mapped = map_names(ckpt, table)?;
    let shapes: HashMap<String, Vec<usize>> = store.shapes()?.into_iter().collect();
    for (name, t) in &mapped.tensors {
        if let Some(shape) = shapes.get(name) {
            if t.dims() != shape.as_slice() {
                return Err(Error::SizeMismatch {
                    what: format!(
                        "{}: `{name}` is {:?} in the checkpoint, the model has {shape:?}",
                        ckpt.path.display(),
                        t.dims()
                    ),
                });
            }
        }
    }
    let mut report = ImportReport {
        skipped: mapped.skipped,
        ..ImportReport::default()
    };
    for (name, t) in &mapped.tensors {
        if shapes.contains_key(name) {
            store.set(name, t)?;
            report.loaded.push(name.clone());
        } else {
            report.unused.push(name.clone());
        }
    }
    let loaded: std::collections::HashSet<&str> =
        report.loaded.iter().map(String::as_str).collect();
    let mut missing: Vec<String> = shapes
        .into_keys()
        .filter(|n| !loaded.contains(n.as_str()))
        .collect();
    missing.sort();
    report.missing = missing;
    Ok(report)
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn ckpt(entries: &[(&str, &[usize])]) -> Checkpoint {
        let tensors = entries
            .iter()
            .map(|(n, s)| {
                (
                    n.to_string(),
                    Tensor::ones(*s, candle_core::DType::F32, &Device::Cpu).unwrap(),
                )
            })
            .collect();
        Checkpoint {
            path: "x.pth".into(),
            root: None,
            tensors,
            skipped: vec!["module.bn.num_batches_tracked".into()],
        }
    }

    #[test]
    fn reports_loaded_missing_unused_skipped() {
        let store = ParamStore::new(0);
        store.scope("bn").batch_norm(2).unwrap();
        store.scope("conv").conv2d(1, 2, 1, 0, true).unwrap();
        let c = ckpt(&[
            ("module.bn.weight", &[2]),
            ("module.bn.bias", &[2]),
            ("module.extra", &[1]),
        ]);
        let r = import_into(&store, &c, &KeyTable::preset("xpoint").unwrap()).unwrap();
        assert_eq!(r.loaded, ["bn.bias", "bn.weight"]);
        assert_eq!(
            r.missing,
            [
                "bn.running_mean",
                "bn.running_var",
                "conv.bias",
                "conv.weight"
            ]
        );
        assert_eq!(r.unused, ["extra"]);
        assert_eq!(r.skipped, ["module.bn.num_batches_tracked"]);
        let w = store.tensor("bn.bias").unwrap().unwrap();
        assert_eq!(w.to_vec1::<f32>().unwrap(), [1.0, 1.0]);
        let text = r.to_string();
        assert!(
            text.starts_with("2 loaded, 4 missing, 1 unused, 1 skipped"),
            "{text}"
        );
        assert!(text.contains("unused: extra"), "{text}");
    }

    #[test]
    fn shape_mismatch_changes_nothing() {
        let store = ParamStore::new(0);
        store.scope("bn").batch_norm(2).unwrap();
        let c = ckpt(&[("bn.bias", &[2]), ("bn.weight", &[3])]);
        let e = import_into(&store, &c, &KeyTable::preset("xpoint").unwrap()).unwrap_err();
        let text = e.to_string();
        assert!(
            text.contains("bn.weight") && text.contains("[3]") && text.contains("[2]"),
            "{text}"
        );
        let b = store.tensor("bn.bias").unwrap().unwrap();
        assert_eq!(b.to_vec1::<f32>().unwrap(), [0.0, 0.0]);
    }

    #[test]
    fn colliding_names_are_an_error() {
        let c = ckpt(&[("module.a", &[1]), ("a", &[1])]);
        let e = map_names(&c, &KeyTable::preset("xpoint").unwrap()).unwrap_err();
        assert!(
            e.to_string().contains("`module.a`") || e.to_string().contains("`a`"),
            "{e}"
        );
    }
}
