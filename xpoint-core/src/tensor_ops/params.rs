//! Where a network's parameters live: named variables (the reference's PyTorch key names, so
//! that its checkpoints load without a table), reproducible initialisation from a seed, and
//! safetensors load / save. Batch-norm running statistics are stored too, as buffers.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use candle_core::{DType, Device, Tensor, Var};
use rand::rngs::StdRng;
use rand::{Rng, SeedableRng};

use super::layers::{is_buffer_name, BatchNorm2d, Conv2d, Linear};
use crate::{Error, Result};

/// How a new parameter is filled.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ParamInit {
    /// Every element equal.
    Const(f64),
    /// Uniform in `[lo, hi)`.
    Uniform(f64, f64),
}

#[derive(Debug)]
struct Inner {
    vars: HashMap<String, Var>,
    rng: StdRng,
}

/// A shared, named set of f32 CPU variables. Clones share the same variables.
#[derive(Clone, Debug)]
pub struct ParamStore {
    inner: Arc<Mutex<Inner>>,
}

fn poisoned() -> Error {
    Error::msg("parameter store lock poisoned by a panic in another thread")
}

impl ParamStore {
    /// An empty store whose initialisation draws from `seed`.
    pub fn new(seed: u64) -> Self {
        ParamStore {
            inner: Arc::new(Mutex::new(Inner {
                vars: HashMap::new(),
                rng: StdRng::seed_from_u64(seed),
            })),
        }
    }

    /// A view that prefixes names with `prefix.`.
    pub fn scope(&self, prefix: &str) -> Scope {
        Scope {
            store: self.clone(),
            prefix: prefix.to_string(),
        }
    }

    /// The variable `name`, created with `init` if absent (shapes must agree).
    pub fn get(&self, name: &str, shape: &[usize], init: ParamInit) -> Result<Tensor> {
        let mut inner = self.inner.lock().map_err(|_| poisoned())?;
        if let Some(v) = inner.vars.get(name) {
            if v.dims() != shape {
                return Err(Error::SizeMismatch {
                    what: format!(
                        "parameter {name}: exists as {:?}, requested {shape:?}",
                        v.dims()
                    ),
                });
            }
            return Ok(v.as_tensor().clone());
        }
        let n: usize = shape.iter().product();
        let data: Vec<f32> = match init {
            ParamInit::Const(c) => vec![c as f32; n],
            ParamInit::Uniform(lo, hi) => (0..n)
                .map(|_| inner.rng.random_range(lo..hi) as f32)
                .collect(),
        };
        let var = Var::from_vec(data, shape, &Device::Cpu)?;
        let t = var.as_tensor().clone();
        inner.vars.insert(name.to_string(), var);
        Ok(t)
    }

    /// Sorted names of every tensor (parameters and buffers).
    pub fn names(&self) -> Result<Vec<String>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut n: Vec<String> = inner.vars.keys().cloned().collect();
        n.sort();
        Ok(n)
    }

    /// Trainable variables with their names, sorted (batch-norm buffers excluded).
    pub fn trainable(&self) -> Result<Vec<(String, Var)>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut v: Vec<(String, Var)> = inner
            .vars
            .iter()
            .filter(|(k, _)| !is_buffer_name(k))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(v)
    }

    /// Every tensor's name and shape, sorted by name.
    pub fn shapes(&self) -> Result<Vec<(String, Vec<usize>)>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut v: Vec<(String, Vec<usize>)> = inner
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.dims().to_vec()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(v)
    }

    /// Sets the existing variable `name` to `value` (same shape, converted to f32 on the CPU).
    pub fn set(&self, name: &str, value: &Tensor) -> Result<()> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let var = inner
            .vars
            .get(name)
            .ok_or_else(|| Error::msg(format!("parameter store has no `{name}`")))?;
        if value.dims() != var.dims() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "parameter {name}: is {:?}, given {:?}",
                    var.dims(),
                    value.dims()
                ),
            });
        }
        var.set(&value.to_dtype(DType::F32)?.to_device(&Device::Cpu)?)?;
        Ok(())
    }

    /// The tensor `name`, if present.
    pub fn tensor(&self, name: &str) -> Result<Option<Tensor>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        Ok(inner.vars.get(name).map(|v| v.as_tensor().clone()))
    }

    /// Sets every variable of the store from `tensors` (which may hold more entries); a missing
    /// or mis-shaped entry is an error naming it.
    pub fn set_from(&self, tensors: &HashMap<String, Tensor>, source: &str) -> Result<()> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        for (name, var) in inner.vars.iter() {
            let t = tensors
                .get(name)
                .ok_or_else(|| Error::msg(format!("{source}: no tensor `{name}`")))?;
            set_checked(var, t, name, source)?;
        }
        Ok(())
    }

    /// Loads every variable from a safetensors file (extra entries, such as PyTorch's
    /// `num_batches_tracked`, are ignored).
    pub fn load(&self, path: &Path) -> Result<()> {
        let tensors = read_safetensors(path)?;
        self.set_from(&tensors, &path.display().to_string())
    }

    /// Loads the variables whose names start with `prefix.` from a safetensors file (a
    /// component's own weights inside a shared store).
    pub fn load_prefixed(&self, path: &Path, prefix: &str) -> Result<()> {
        let tensors = read_safetensors(path)?;
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let dotted = format!("{prefix}.");
        let mut n = 0;
        for (name, var) in inner.vars.iter().filter(|(k, _)| k.starts_with(&dotted)) {
            let t = tensors
                .get(name)
                .ok_or_else(|| Error::msg(format!("{}: no tensor `{name}`", path.display())))?;
            set_checked(var, t, name, &path.display().to_string())?;
            n += 1;
        }
        if n == 0 {
            return Err(Error::msg(format!(
                "{}: the model has no variables under `{prefix}`",
                path.display()
            )));
        }
        Ok(())
    }

    /// Saves every tensor to a safetensors file, atomically (a temporary file beside it, then
    /// a rename), so that an interrupted save never leaves a truncated checkpoint.
    pub fn save(&self, path: &Path) -> Result<()> {
        let map: HashMap<String, Tensor> = {
            let inner = self.inner.lock().map_err(|_| poisoned())?;
            inner
                .vars
                .iter()
                .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
                .collect()
        };
        let mut tmp = path.as_os_str().to_owned();
        tmp.push(format!(".tmp-{}", std::process::id()));
        let tmp = std::path::PathBuf::from(tmp);
        candle_core::safetensors::save(&map, &tmp)
            .map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
        std::fs::rename(&tmp, path).map_err(|e| {
            let _ = std::fs::remove_file(&tmp);
            Error::io(path, e)
        })
    }
}

fn read_safetensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    if !path.is_file() {
        let e = std::io::Error::new(std::io::ErrorKind::NotFound, "weights file not found");
        return Err(Error::io(path, e));
    }
    candle_core::safetensors::load(path, &Device::Cpu)
        .map_err(|e| Error::msg(format!("{}: {e}", path.display())))
}

fn set_checked(var: &Var, t: &Tensor, name: &str, source: &str) -> Result<()> {
    if t.dims() != var.dims() {
        return Err(Error::SizeMismatch {
            what: format!(
                "{source}: `{name}` is {:?}, the model needs {:?}",
                t.dims(),
                var.dims()
            ),
        });
    }
    var.set(&t.to_dtype(DType::F32)?.to_device(&Device::Cpu)?)?;
    Ok(())
}

/// A name prefix inside a [`ParamStore`], with constructors for the shared layers.
#[derive(Clone, Debug)]
pub struct Scope {
    store: ParamStore,
    prefix: String,
}

impl Scope {
    /// A nested scope `prefix.name`.
    pub fn pp(&self, name: impl std::fmt::Display) -> Scope {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Scope {
            store: self.store.clone(),
            prefix,
        }
    }

    /// The variable `prefix.name`.
    pub fn get(&self, name: &str, shape: &[usize], init: ParamInit) -> Result<Tensor> {
        self.store.get(&self.pp(name).prefix, shape, init)
    }

    /// A `k×k` convolution `cin → cout` with zero padding `padding`, PyTorch's default
    /// initialisation (uniform ±1/√fan_in for weight and bias).
    pub fn conv2d(
        &self,
        cin: usize,
        cout: usize,
        k: usize,
        padding: usize,
        bias: bool,
    ) -> Result<Conv2d> {
        let bound = 1.0 / ((cin * k * k) as f64).sqrt();
        let init = ParamInit::Uniform(-bound, bound);
        let w = self.get("weight", &[cout, cin, k, k], init)?;
        let b = if bias {
            Some(self.get("bias", &[cout], init)?)
        } else {
            None
        };
        Conv2d::new(w, b, padding, 1)
    }

    /// A batch norm over `c` channels (eps 1e-5, momentum 0.1; weight 1, bias 0, stats 0 / 1).
    pub fn batch_norm(&self, c: usize) -> Result<BatchNorm2d> {
        let w = self.get("weight", &[c], ParamInit::Const(1.0))?;
        let b = self.get("bias", &[c], ParamInit::Const(0.0))?;
        let rm = Var::from_tensor(&self.get("running_mean", &[c], ParamInit::Const(0.0))?)?;
        let rv = Var::from_tensor(&self.get("running_var", &[c], ParamInit::Const(1.0))?)?;
        BatchNorm2d::new(w, b, rm, rv, 1e-5, 0.1)
    }

    /// A linear layer `fin → fout` (PyTorch's default initialisation).
    pub fn linear(&self, fin: usize, fout: usize) -> Result<Linear> {
        let bound = 1.0 / (fin as f64).sqrt();
        let init = ParamInit::Uniform(-bound, bound);
        let w = self.get("weight", &[fout, fin], init)?;
        let b = self.get("bias", &[fout], init)?;
        Linear::new(w, Some(b))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scopes_share_variables_and_round_trip() {
        let store = ParamStore::new(1);
        let conv = store
            .scope("encoder")
            .pp(1)
            .conv2d(2, 3, 3, 1, true)
            .unwrap();
        let _bn = store.scope("encoder").pp(3).batch_norm(3).unwrap();
        let names = store.names().unwrap();
        assert!(names.contains(&"encoder.1.weight".to_string()));
        assert!(names.contains(&"encoder.3.running_var".to_string()));
        assert_eq!(store.trainable().unwrap().len(), 4);
        let dir = std::env::temp_dir().join(format!("xpoint-params-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("p.safetensors");
        store.save(&path).unwrap();
        let other = ParamStore::new(2);
        let conv2 = other
            .scope("encoder")
            .pp(1)
            .conv2d(2, 3, 3, 1, true)
            .unwrap();
        other.scope("encoder").pp(3).batch_norm(3).unwrap();
        other.load(&path).unwrap();
        let d = (conv.weight() - conv2.weight())
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap();
        assert_eq!(d.to_scalar::<f32>().unwrap(), 0.0);
        std::fs::remove_dir_all(&dir).unwrap();
        let shapes = store.shapes().unwrap();
        assert_eq!(shapes[0], ("encoder.1.bias".to_string(), vec![3]));
        let ones = Tensor::ones(3, DType::F32, &Device::Cpu).unwrap();
        store.set("encoder.1.bias", &ones).unwrap();
        let b = store.tensor("encoder.1.bias").unwrap().unwrap();
        assert_eq!(b.to_vec1::<f32>().unwrap(), [1.0; 3]);
        assert!(store.set("encoder.1.weight", &ones).is_err());
        assert!(store.set("nope", &ones).is_err());
        let missing = ParamStore::new(0);
        missing.scope("x").conv2d(1, 1, 1, 0, false).unwrap();
        assert!(missing.load(&dir.join("nope.safetensors")).is_err());
    }
}
