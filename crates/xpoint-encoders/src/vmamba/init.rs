//! Parameter creation for the VMamba encoder (VMamba, arXiv 2401.10166) with the reference's
//! "v0" initialisation (fidelity §4.4): names are the reference's PyTorch keys below a prefix.
//!
//! Everything draws from the [`ParamStore`]'s own seeded generator (uniform draws, transformed
//! here), so a model built twice from one seed is identical. A variable that already exists
//! (a shared store that was loaded before) is returned as it is, never re-initialised.

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{Conv2d, Linear, ParamInit, ParamStore};

/// A name prefix inside a [`ParamStore`].
#[derive(Clone, Debug)]
pub(crate) struct Names {
    store: ParamStore,
    prefix: String,
}

impl Names {
    pub(crate) fn new(store: ParamStore, prefix: &str) -> Self {
        Names {
            store,
            prefix: prefix.to_string(),
        }
    }

    /// The nested prefix `prefix.name`.
    pub(crate) fn pp(&self, name: impl std::fmt::Display) -> Names {
        let prefix = if self.prefix.is_empty() {
            name.to_string()
        } else {
            format!("{}.{name}", self.prefix)
        };
        Names::new(self.store.clone(), &prefix)
    }

    fn full(&self, leaf: &str) -> String {
        self.pp(leaf).prefix
    }

    /// The variable `prefix.leaf`, created with `init` if absent.
    pub(crate) fn get(&self, leaf: &str, shape: &[usize], init: ParamInit) -> Result<Tensor> {
        self.store.get(&self.full(leaf), shape, init)
    }

    /// The variable `prefix.leaf`, created from uniform `[0, 1)` draws mapped through `f` (which
    /// sees the whole buffer, so it may pair draws) if absent.
    pub(crate) fn get_mapped(
        &self,
        leaf: &str,
        shape: &[usize],
        f: impl FnOnce(Vec<f32>) -> Vec<f32>,
    ) -> Result<Tensor> {
        let name = self.full(leaf);
        if self.store.tensor(&name)?.is_some() {
            // Existing: the store checks the shape and returns it unchanged.
            return self.store.get(&name, shape, ParamInit::Const(0.0));
        }
        let u = self.store.get(&name, shape, ParamInit::Uniform(0.0, 1.0))?;
        let v = f(u.flatten_all()?.to_vec1::<f32>()?);
        self.store
            .set(&name, &Tensor::from_vec(v, shape, u.device())?)?;
        Ok(u)
    }

    /// Truncated normal (std `std`, cut at ±2 as timm's `trunc_normal_`), via Box–Muller.
    pub(crate) fn trunc_normal(&self, leaf: &str, shape: &[usize], std: f64) -> Result<Tensor> {
        self.get_mapped(leaf, shape, |u| {
            let mut out = Vec::with_capacity(u.len());
            for pair in u.chunks(2) {
                let u1 = (1.0 - pair[0] as f64).max(1e-12);
                let u2 = pair.get(1).copied().unwrap_or(0.25) as f64;
                for z in xpoint_kernels::box_muller(u1, u2)
                    .into_iter()
                    .take(pair.len())
                {
                    out.push((z * std).clamp(-2.0, 2.0) as f32);
                }
            }
            out
        })
    }

    /// `nn.Linear(fin, fout, bias)` with VMamba's init: weight trunc-normal 0.02, bias 0.
    pub(crate) fn linear(&self, fin: usize, fout: usize, bias: bool) -> Result<Linear> {
        let w = self.trunc_normal("weight", &[fout, fin], 0.02)?;
        let b = if bias {
            Some(self.get("bias", &[fout], ParamInit::Const(0.0))?)
        } else {
            None
        };
        Linear::new(w, b)
    }

    /// `nn.LayerNorm(c)` parameters (weight 1, bias 0).
    pub(crate) fn layer_norm(&self, c: usize) -> Result<(Tensor, Tensor)> {
        Ok((
            self.get("weight", &[c], ParamInit::Const(1.0))?,
            self.get("bias", &[c], ParamInit::Const(0.0))?,
        ))
    }

    /// `nn.Conv2d(cin, cout, k, stride, padding k/2, bias)` with PyTorch's default init
    /// (uniform ±1/√fan_in for weight and bias).
    pub(crate) fn conv2d(
        &self,
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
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
        Conv2d::new(w, b, k / 2, stride)
    }
}

/// `dt = exp(U·(ln dt_max − ln dt_min) + ln dt_min)`, clamped at `floor`, then the inverse
/// softplus `dt + ln(−expm1(−dt))`, so that `softplus(bias)` starts in `[dt_min, dt_max]`.
pub(crate) fn dt_bias_from_uniform(u: Vec<f32>) -> Vec<f32> {
    let (lo, hi, floor) = (0.001f64.ln(), 0.1f64.ln(), 1e-4);
    u.into_iter()
        .map(|v| {
            let dt = (v as f64 * (hi - lo) + lo).exp().max(floor);
            (dt + (-(-dt).exp_m1()).ln()) as f32
        })
        .collect()
}
