//! `torch.save` zip archives (torch ≥ 1.6): `<archive>/data.pkl` is a pickle whose tensors are
//! `torch._utils._rebuild_tensor_v2(storage, offset, size, stride, …)` records, each storage a
//! persistent id `('storage', torch.<T>Storage, key, location, numel)` naming the raw
//! little-endian member `<archive>/data/<key>`.
//!
//! The pickle is parsed by candle's unpickler (`candle_core::pickle::Stack`); the tensors are
//! rebuilt here because candle's loader rejects non-contiguous strides, prints and drops entries
//! of storage types it does not know, and needs the key of a nested state dict in advance.

use std::collections::HashMap;
use std::fs::File;
use std::io::{BufReader, Read, Seek};
use std::path::Path;

use candle_core::pickle::{Object, Stack};
use candle_core::{DType, Device, Tensor};
use zip::ZipArchive;

use super::Checkpoint;
use crate::{Error, Result};

/// Keys under which training scripts nest the state dict, in the order they are tried.
const ROOT_KEYS: [&str; 3] = ["model_state_dict", "state_dict", "model"];

type Zip = ZipArchive<BufReader<File>>;
type Entries = Vec<(Object, Object)>;

/// One tensor of the pickle: a strided view of a storage (sizes and offsets in elements).
#[derive(Debug, PartialEq)]
struct TensorRecord {
    storage_key: String,
    storage_class: String,
    storage_numel: usize,
    offset: usize,
    size: Vec<usize>,
    stride: Vec<usize>,
}

/// Reads every float tensor of a `torch.save` archive (see the module docs).
pub(super) fn read_pth(path: &Path) -> Result<Checkpoint> {
    let mut file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut magic = [0u8; 2];
    let head = file.read_exact(&mut magic).map(|()| magic).ok();
    file.rewind().map_err(|e| Error::io(path, e))?;
    let mut zip = ZipArchive::new(BufReader::new(file)).map_err(|e| {
        let what = match head {
            Some([b'P', b'K']) => "a truncated or corrupt zip archive",
            // The legacy format (torch < 1.6) is a bare pickle stream.
            Some([0x80, _]) => "a torch.save file from torch < 1.6 (re-save it with a newer torch)",
            _ => "not a torch.save zip archive",
        };
        Error::checkpoint(path, "", format!("{what}: {e}"))
    })?;
    let prefix = archive_prefix(&zip)
        .ok_or_else(|| Error::checkpoint(path, "", "no `data.pkl` in the archive"))?;
    let order_name = format!("{prefix}byteorder");
    if zip.index_for_name(&order_name).is_some() {
        let order = read_member(&mut zip, path, &order_name)?;
        if order.trim_ascii() != b"little" {
            let e = "only little-endian storages are supported";
            return Err(Error::checkpoint(path, order_name, e));
        }
    }
    let pkl_name = format!("{prefix}data.pkl");
    let pkl = read_member(&mut zip, path, &pkl_name)?;
    // candle's unpickler panics on some corrupt streams (a LONG1 of more than 8 bytes
    // overflows a shift); never let that reach the user.
    let unpickled = std::panic::catch_unwind(|| {
        let mut stack = Stack::empty();
        stack.read_loop(&mut &pkl[..])?;
        stack.finalize()
    });
    let obj = match unpickled {
        Ok(r) => r.map_err(|e| Error::checkpoint(path, &pkl_name, e))?,
        Err(_) => return Err(Error::checkpoint(path, &pkl_name, "corrupt pickle stream")),
    };
    let (root, entries) = find_state_dict(obj).map_err(|e| Error::checkpoint(path, "", e))?;

    let mut storages = Storages {
        zip,
        path,
        prefix,
        cache: HashMap::new(),
    };
    let mut tensors = Vec::new();
    let mut skipped = Vec::new();
    for (key, value) in entries {
        // State-dict keys are strings; `_metadata` is torch's module-version record.
        let Object::Unicode(name) = key else { continue };
        if name == "_metadata" && matches!(value, Object::Dict(_)) {
            continue;
        }
        let record = tensor_record(&value).map_err(|e| Error::checkpoint(path, &name, e))?;
        match record.and_then(|r| float_dtype(&r.storage_class).map(|d| (r, d))) {
            Some((r, dtype)) => {
                let t = storages.tensor(&name, &r, dtype)?;
                tensors.push((name, t));
            }
            None => skipped.push(name),
        }
    }
    Ok(Checkpoint {
        path: path.to_path_buf(),
        root,
        tensors,
        skipped,
    })
}

/// The folder holding `data.pkl` (torch names it after the file), with its trailing `/`.
fn archive_prefix(zip: &Zip) -> Option<String> {
    zip.file_names().filter_map(|n| n.ok()).find_map(|n| {
        let p = n.strip_suffix("data.pkl")?;
        let top_level = p.is_empty() || (p.ends_with('/') && p.matches('/').count() == 1);
        top_level.then(|| p.to_string())
    })
}

fn read_member(zip: &mut Zip, path: &Path, name: &str) -> Result<Vec<u8>> {
    let mut member = zip
        .by_name(name)
        .map_err(|e| Error::checkpoint(path, name, e))?;
    let mut data = Vec::new();
    member
        .read_to_end(&mut data)
        .map_err(|e| Error::checkpoint(path, name, e))?;
    Ok(data)
}

/// The state dict: the top-level dict when it holds tensors, else the first of [`ROOT_KEYS`]
/// that holds a dict.
fn find_state_dict(obj: Object) -> std::result::Result<(Option<String>, Entries), String> {
    let Object::Dict(mut entries) = obj else {
        return Err(format!(
            "the pickle holds {} rather than a dict of tensors (save `model.state_dict()`)",
            describe(&obj)
        ));
    };
    if entries.iter().any(|(_, v)| is_tensor(v)) {
        return Ok((None, entries));
    }
    for key in ROOT_KEYS {
        let found = entries
            .iter()
            .position(|(k, v)| matches!(k, Object::Unicode(s) if s == key) && is_dict(v));
        if let Some(i) = found {
            let (_, v) = entries.swap_remove(i);
            if let Object::Dict(d) = v {
                return Ok((Some(key.to_string()), d));
            }
        }
    }
    let keys: Vec<String> = entries.iter().map(|(k, _)| describe(k)).collect();
    Err(format!(
        "no tensors at the top level and no state dict under {ROOT_KEYS:?}; top-level keys: [{}]",
        keys.join(", ")
    ))
}

fn is_dict(o: &Object) -> bool {
    matches!(o, Object::Dict(_))
}

fn is_tensor(o: &Object) -> bool {
    matches!(o, Object::Reduce { callable, .. } if matches!(callable.as_ref(),
        Object::Class { module_name, class_name }
            if module_name.starts_with("torch.") && class_name.starts_with("_rebuild_")))
}

fn describe(o: &Object) -> String {
    match o {
        Object::Unicode(s) => format!("`{s}`"),
        Object::Int(i) => i.to_string(),
        Object::Long(i) => i.to_string(),
        Object::Class {
            module_name,
            class_name,
        } => format!("{module_name}.{class_name}"),
        Object::Reduce { callable, .. } | Object::Build { callable, .. } => {
            format!("an object built by {}", describe(callable))
        }
        Object::List(_) => "a list".into(),
        Object::Tuple(_) => "a tuple".into(),
        other => format!("{other:?}").chars().take(40).collect(),
    }
}

/// The tensor behind `obj`, `None` when it is no tensor at all.
fn tensor_record(obj: &Object) -> std::result::Result<Option<TensorRecord>, String> {
    match obj {
        Object::Reduce { callable, args } => match args.as_ref() {
            Object::Tuple(args) => rebuild(callable, args),
            _ => Ok(None),
        },
        _ => Ok(None),
    }
}

fn rebuild(
    callable: &Object,
    args: &[Object],
) -> std::result::Result<Option<TensorRecord>, String> {
    let Object::Class {
        module_name,
        class_name,
    } = callable
    else {
        return Ok(None);
    };
    match (module_name.as_str(), class_name.as_str(), args) {
        ("torch._utils", "_rebuild_tensor_v2", _) => rebuild_v2(args).map(Some),
        // nn.Parameter wraps the tensor: (data, requires_grad, hooks[, state]).
        ("torch._utils", "_rebuild_parameter" | "_rebuild_parameter_with_state", [data, ..]) => {
            tensor_record(data)
        }
        // Tensor subclasses: (func, type, func_args, state).
        ("torch._tensor", "_rebuild_from_type_v2", [func, _, Object::Tuple(fargs), ..]) => {
            rebuild(func, fargs)
        }
        (m, c, _) if m.starts_with("torch.") && c.starts_with("_rebuild_") => {
            Err(format!("unsupported tensor record {m}.{c}"))
        }
        _ => Ok(None),
    }
}

/// `(storage, storage_offset, size, stride, requires_grad, backward_hooks[, metadata])`.
fn rebuild_v2(args: &[Object]) -> std::result::Result<TensorRecord, String> {
    let bad = |what: &str| format!("malformed _rebuild_tensor_v2 record: {what}");
    let [Object::PersistentLoad(pid), offset, size, stride, ..] = args else {
        return Err(bad("expected (storage, offset, size, stride, …)"));
    };
    let Object::Tuple(pid) = pid.as_ref() else {
        return Err(bad("storage id is not a tuple"));
    };
    let [_, Object::Class { class_name, .. }, Object::Unicode(key), _, numel] = pid.as_slice()
    else {
        return Err(bad(
            "storage id is not ('storage', class, key, location, numel)",
        ));
    };
    let size = uints(size).ok_or_else(|| bad("size"))?;
    let stride = uints(stride).ok_or_else(|| bad("stride"))?;
    if size.len() != stride.len() {
        return Err(bad("size and stride differ in rank"));
    }
    Ok(TensorRecord {
        storage_key: key.clone(),
        storage_class: class_name.clone(),
        storage_numel: uint(numel).ok_or_else(|| bad("storage numel"))?,
        offset: uint(offset).ok_or_else(|| bad("offset"))?,
        size,
        stride,
    })
}

fn uint(o: &Object) -> Option<usize> {
    match o {
        Object::Int(i) => usize::try_from(*i).ok(),
        Object::Long(i) => usize::try_from(*i).ok(),
        _ => None,
    }
}

fn uints(o: &Object) -> Option<Vec<usize>> {
    match o {
        Object::Tuple(v) | Object::List(v) => v.iter().map(uint).collect(),
        _ => None,
    }
}

/// Float storages are loaded (converted to f32); integer and bool ones are skipped.
fn float_dtype(storage_class: &str) -> Option<DType> {
    match storage_class {
        "FloatStorage" => Some(DType::F32),
        "DoubleStorage" => Some(DType::F64),
        "HalfStorage" => Some(DType::F16),
        "BFloat16Storage" => Some(DType::BF16),
        _ => None,
    }
}

/// Storage members, each read once (views of one storage share it).
struct Storages<'a> {
    zip: Zip,
    path: &'a Path,
    prefix: String,
    cache: HashMap<String, Vec<u8>>,
}

impl Storages<'_> {
    fn tensor(&mut self, name: &str, r: &TensorRecord, dtype: DType) -> Result<Tensor> {
        let elem = dtype.size_in_bytes();
        let member = format!("{}data/{}", self.prefix, r.storage_key);
        let data = match self.cache.entry(r.storage_key.clone()) {
            std::collections::hash_map::Entry::Occupied(e) => e.into_mut(),
            std::collections::hash_map::Entry::Vacant(v) => {
                v.insert(read_member(&mut self.zip, self.path, &member)?)
            }
        };
        let expected = r.storage_numel.checked_mul(elem);
        if expected != Some(data.len()) {
            let e = format!(
                "storage `{member}` holds {} bytes, its record says {} × {elem}",
                data.len(),
                r.storage_numel
            );
            return Err(Error::checkpoint(self.path, name, e));
        }
        let bytes = super::strided::gather(data, elem, r.offset, &r.size, &r.stride)
            .ok_or_else(|| Error::checkpoint(self.path, name, "view exceeds its storage"))?;
        let t = Tensor::from_raw_buffer(&bytes, dtype, &r.size, &Device::Cpu)
            .and_then(|t| t.to_dtype(DType::F32))
            .map_err(|e| Error::checkpoint(self.path, name, e))?;
        Ok(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: &str) -> Object {
        Object::Unicode(x.to_string())
    }

    fn record(key: &str) -> Object {
        let class = |m: &str, c: &str| Object::Class {
            module_name: m.into(),
            class_name: c.into(),
        };
        let pid = Object::Tuple(vec![
            s("storage"),
            class("torch", "FloatStorage"),
            s(key),
            s("cpu"),
            Object::Int(6),
        ]);
        Object::Reduce {
            callable: Box::new(class("torch._utils", "_rebuild_tensor_v2")),
            args: Box::new(Object::Tuple(vec![
                Object::PersistentLoad(Box::new(pid)),
                Object::Int(1),
                Object::Tuple(vec![Object::Int(2), Object::Int(2)]),
                Object::Tuple(vec![Object::Int(1), Object::Long(2)]),
                Object::Bool(false),
                Object::Dict(vec![]),
            ])),
        }
    }

    #[test]
    fn parses_rebuild_records() {
        let r = tensor_record(&record("7")).unwrap().unwrap();
        assert_eq!((r.storage_key.as_str(), r.storage_numel), ("7", 6));
        assert_eq!((r.offset, r.size, r.stride), (1, vec![2, 2], vec![1, 2]));
        assert!(tensor_record(&Object::Int(3)).unwrap().is_none());
    }

    #[test]
    fn finds_nested_state_dicts() {
        let sd = Object::Dict(vec![(s("w"), record("0"))]);
        let (root, e) = find_state_dict(sd.clone()).unwrap();
        assert_eq!((root, e.len()), (None, 1));
        let wrapped = Object::Dict(vec![(s("epoch"), Object::Int(3)), (s("state_dict"), sd)]);
        assert_eq!(
            find_state_dict(wrapped).unwrap().0.as_deref(),
            Some("state_dict")
        );
        let err = find_state_dict(Object::Dict(vec![(s("epoch"), Object::Int(3))])).unwrap_err();
        assert!(err.contains("`epoch`"), "{err}");
    }
}
