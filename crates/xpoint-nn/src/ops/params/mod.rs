//! Where a network's parameters live: named variables (the reference's PyTorch key names, so
//! that its checkpoints load without a table), reproducible initialisation from a seed, and
//! safetensors load / save. Batch-norm running statistics are stored too, as buffers.
//!
//! A layer whose training op reads many parameters as one vector can keep them *packed*
//! ([`Scope::pack`]): one variable holds them all, and each keeps its name, shape and place in
//! the state dict as a view of it. The op then takes the pack itself, where concatenating the
//! parameters would cost a copy each step, and candle's backward a zeroed gradient and an add
//! pass per parameter and per reshape.

use std::collections::HashMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;

use super::layers::{is_buffer_name, BatchNorm2d, Conv2d, Linear};
use crate::{Error, Result};

mod adopt;
mod pack;

pub use pack::PackPart;
use pack::Part;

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
    /// Parameters and buffers of their own.
    vars: HashMap<String, Var>,
    /// Packed variables, by pack name: trainable, but no entry of the state dict.
    packs: HashMap<String, Var>,
    /// Parameters that live inside a pack.
    parts: HashMap<String, Part>,
    rng: ChaCha12Rng,
}

impl Inner {
    /// Values drawn for a new parameter of `n` elements.
    fn draw(&mut self, n: usize, init: ParamInit) -> Vec<f32> {
        match init {
            ParamInit::Const(c) => vec![c as f32; n],
            ParamInit::Uniform(lo, hi) => (0..n)
                .map(|_| self.rng.random_range(lo..hi) as f32)
                .collect(),
        }
    }

    /// The pack that holds `part`.
    fn pack_of(&self, part: &Part) -> Result<&Var> {
        self.packs
            .get(&part.pack)
            .ok_or_else(|| Error::msg(format!("parameter store: no pack `{}`", part.pack)))
    }

    /// The current value of the state-dict entry `name` (a variable or a packed part).
    fn value(&self, name: &str) -> Result<Option<Tensor>> {
        if let Some(v) = self.vars.get(name) {
            return Ok(Some(v.as_tensor().clone()));
        }
        match self.parts.get(name) {
            Some(p) => Ok(Some(p.view(self.pack_of(p)?)?)),
            None => Ok(None),
        }
    }

    /// Sets the state-dict entry or pack `name` to `value` (shapes checked by the caller).
    fn assign(&self, name: &str, value: &Tensor) -> Result<()> {
        let value = value.to_dtype(DType::F32)?.to_device(&Device::Cpu)?;
        if let Some(v) = self.vars.get(name).or_else(|| self.packs.get(name)) {
            return Ok(v.set(&value)?);
        }
        match self.parts.get(name) {
            Some(p) => p.write(self.pack_of(p)?, &value),
            None => Err(Error::msg(format!("parameter store has no `{name}`"))),
        }
    }

    /// The shape of the entry or pack `name`.
    fn dims(&self, name: &str) -> Option<Vec<usize>> {
        match self.vars.get(name).or_else(|| self.packs.get(name)) {
            Some(v) => Some(v.dims().to_vec()),
            None => self.parts.get(name).map(|p| p.shape.clone()),
        }
    }

    /// The pack `name` if it exists with exactly this layout.
    fn same_pack(&self, name: &str, parts: &[(Option<String>, Vec<usize>)]) -> Option<Tensor> {
        let pack = self.packs.get(name)?;
        let mut offset = 0;
        for (part, shape) in parts {
            if let Some(part) = part {
                let p = self.parts.get(part)?;
                if p.pack != name || p.offset != offset || &p.shape != shape {
                    return None;
                }
            }
            offset += shape.iter().product::<usize>();
        }
        (pack.elem_count() == offset).then(|| pack.as_tensor().clone())
    }

    /// Every state-dict entry's name (variables and packed parts, not the packs), unsorted.
    fn entry_names(&self) -> impl Iterator<Item = &String> {
        self.vars.keys().chain(self.parts.keys())
    }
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
                packs: HashMap::new(),
                parts: HashMap::new(),
                rng: ChaCha12Rng::seed_from_u64(seed),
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

    /// The variable `name`, created with `init` if absent (shapes must agree). A packed part
    /// ([`Scope::pack`]) is initialised with `init` by its first `get`, so that the draws
    /// follow the order of the calls, as for variables of their own; it comes back as a view
    /// of its pack.
    pub fn get(&self, name: &str, shape: &[usize], init: ParamInit) -> Result<Tensor> {
        let mut inner = self.inner.lock().map_err(|_| poisoned())?;
        if inner.packs.contains_key(name) {
            return Err(Error::msg(format!(
                "parameter store: `{name}` is a pack of parameters, not a parameter"
            )));
        }
        if let Some(have) = inner.dims(name) {
            if have != shape {
                return Err(Error::SizeMismatch {
                    what: format!("parameter {name}: exists as {have:?}, requested {shape:?}"),
                });
            }
        }
        if let Some(v) = inner.vars.get(name) {
            return Ok(v.as_tensor().clone());
        }
        let n: usize = shape.iter().product();
        if let Some(part) = inner.parts.get(name).cloned() {
            if !part.initialised {
                let data = inner.draw(n, init);
                part.write(
                    inner.pack_of(&part)?,
                    &Tensor::from_vec(data, shape, &Device::Cpu)?,
                )?;
                if let Some(p) = inner.parts.get_mut(name) {
                    p.initialised = true;
                }
            }
            return part.view(inner.pack_of(&part)?);
        }
        let data = inner.draw(n, init);
        let var = Var::from_vec(data, shape, &Device::Cpu)?;
        let t = var.as_tensor().clone();
        inner.vars.insert(name.to_string(), var);
        Ok(t)
    }

    /// Creates the pack `name` ([`Scope::pack`], with full names): one 1-D variable holding
    /// `parts` in order, zero until each part's first [`get`](Self::get) initialises it. None
    /// of the names may exist yet, unless the pack exists with this very layout. Returns the
    /// pack's tensor.
    fn pack(&self, name: &str, parts: &[(Option<String>, Vec<usize>)]) -> Result<Tensor> {
        let mut inner = self.inner.lock().map_err(|_| poisoned())?;
        if let Some(t) = inner.same_pack(name, parts) {
            // A layer built twice on one scope shares its parameters, packed ones included.
            return Ok(t);
        }
        let clash = std::iter::once(name)
            .chain(parts.iter().filter_map(|(n, _)| n.as_deref()))
            .find(|n| inner.dims(n).is_some());
        if let Some(n) = clash {
            return Err(Error::msg(format!(
                "parameter store: cannot pack `{n}` into `{name}`, it exists already"
            )));
        }
        let mut offset = 0;
        for (part, shape) in parts {
            let len: usize = shape.iter().product();
            if let Some(part) = part {
                let p = Part {
                    pack: name.to_string(),
                    offset,
                    shape: shape.clone(),
                    initialised: false,
                };
                inner.parts.insert(part.clone(), p);
            }
            offset += len;
        }
        let var = Var::zeros(offset, DType::F32, &Device::Cpu)?;
        let t = var.as_tensor().clone();
        inner.packs.insert(name.to_string(), var);
        Ok(t)
    }

    /// Sorted names of every state-dict entry (parameters and buffers, packed parts included;
    /// not the packs).
    pub fn names(&self) -> Result<Vec<String>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut n: Vec<String> = inner.entry_names().cloned().collect();
        n.sort();
        Ok(n)
    }

    /// Trainable variables with their names, sorted (batch-norm buffers excluded): the
    /// parameters of their own and the packs, whose parts [`named_grads`](Self::named_grads)
    /// splits out of a gradient.
    pub fn trainable(&self) -> Result<Vec<(String, Var)>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut v: Vec<(String, Var)> = inner
            .vars
            .iter()
            .filter(|(k, _)| !is_buffer_name(k))
            .chain(inner.packs.iter())
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(v)
    }

    /// The gradient in `grads` of every trainable state-dict entry that has one, by name and
    /// sorted (packed parts cut out of their pack's gradient).
    pub fn named_grads(&self, grads: &GradStore) -> Result<Vec<(String, Tensor)>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut out = Vec::new();
        for (k, v) in inner.vars.iter().filter(|(k, _)| !is_buffer_name(k)) {
            if let Some(g) = grads.get(v.as_tensor()) {
                out.push((k.clone(), g.clone()));
            }
        }
        for (k, p) in &inner.parts {
            if let Some(g) = grads.get(inner.pack_of(p)?.as_tensor()) {
                out.push((k.clone(), p.cut(g)?));
            }
        }
        out.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(out)
    }

    /// Every state-dict entry's name and shape, sorted by name.
    pub fn shapes(&self) -> Result<Vec<(String, Vec<usize>)>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let mut v: Vec<(String, Vec<usize>)> = inner
            .entry_names()
            .filter_map(|k| inner.dims(k).map(|d| (k.clone(), d)))
            .collect();
        v.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(v)
    }

    /// [`shapes`](Self::shapes) of the entries that train (no buffers): packed parts by name,
    /// where [`trainable`](Self::trainable) has their packs.
    pub fn trainable_shapes(&self) -> Result<Vec<(String, Vec<usize>)>> {
        let mut v = self.shapes()?;
        v.retain(|(k, _)| !is_buffer_name(k));
        Ok(v)
    }

    /// Sets the existing entry or pack `name` to `value` (same shape, converted to f32 on the
    /// CPU).
    pub fn set(&self, name: &str, value: &Tensor) -> Result<()> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        let have = inner
            .dims(name)
            .ok_or_else(|| Error::msg(format!("parameter store has no `{name}`")))?;
        if value.dims() != have {
            return Err(Error::SizeMismatch {
                what: format!("parameter {name}: is {have:?}, given {:?}", value.dims()),
            });
        }
        inner.assign(name, value)
    }

    /// The current value of the entry `name`, if present (a packed part as a view of its
    /// pack).
    pub fn tensor(&self, name: &str) -> Result<Option<Tensor>> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        inner.value(name)
    }

    /// Sets every state-dict entry of the store from `tensors` (which may hold more entries);
    /// a missing or mis-shaped entry is an error naming it.
    pub fn set_from(&self, tensors: &HashMap<String, Tensor>, source: &str) -> Result<()> {
        let inner = self.inner.lock().map_err(|_| poisoned())?;
        for name in inner.entry_names() {
            let t = tensors
                .get(name)
                .ok_or_else(|| Error::msg(format!("{source}: no tensor `{name}`")))?;
            set_checked(&inner, t, name, source)?;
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
        for name in inner.entry_names().filter(|k| k.starts_with(&dotted)) {
            let t = tensors
                .get(name)
                .ok_or_else(|| Error::msg(format!("{}: no tensor `{name}`", path.display())))?;
            set_checked(&inner, t, name, &path.display().to_string())?;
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

    /// Saves every state-dict entry to a safetensors file, atomically (a temporary file beside
    /// it, then a rename), so that an interrupted save never leaves a truncated checkpoint.
    pub fn save(&self, path: &Path) -> Result<()> {
        let map: HashMap<String, Tensor> = {
            let inner = self.inner.lock().map_err(|_| poisoned())?;
            let mut map = HashMap::new();
            for name in inner.entry_names() {
                if let Some(t) = inner.value(name)? {
                    // A packed part's view starts inside its pack: stored on its own.
                    map.insert(name.clone(), t.copy()?);
                }
            }
            map
        };
        // The shared atomic writer: a name unique per write, synced, and cleaned up after a
        // killed save by the next save of the same file.
        xpoint_core::io::write_atomic_to_path(path, |tmp| {
            candle_core::safetensors::save(&map, tmp)
                .map_err(|e| Error::msg(format!("{}: {e}", path.display())))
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

fn set_checked(inner: &Inner, t: &Tensor, name: &str, source: &str) -> Result<()> {
    let need = inner.dims(name).unwrap_or_default();
    if t.dims() != need {
        return Err(Error::SizeMismatch {
            what: format!(
                "{source}: `{name}` is {:?}, the model needs {need:?}",
                t.dims()
            ),
        });
    }
    inner.assign(name, t)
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

    /// Packs `parts` (names under this scope) into one 1-D variable `prefix.name`, in order,
    /// zero until each part's first [`get`](Self::get) initialises it; none of the names may
    /// exist yet, unless the pack exists with this very layout (a layer built twice on one
    /// scope), which is then returned. Returns the pack's tensor.
    pub fn pack(&self, name: &str, parts: &[PackPart<'_>]) -> Result<Tensor> {
        let full: Vec<(Option<String>, Vec<usize>)> = parts
            .iter()
            .map(|p| match *p {
                PackPart::Param(n, shape) => (Some(self.pp(n).prefix), shape.to_vec()),
                PackPart::Zeros(len) => (None, vec![len]),
            })
            .collect();
        self.store.pack(&self.pp(name).prefix, &full)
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
mod tests;
