//! The VSS block of VMamba (VMamba, arXiv 2401.10166; fidelity §4.4):
//! `x ← x + DropPath(SS2D(LN(x)))`, then `x ← x + DropPath(MLP(LN₂(x)))` with
//! `MLP = Linear(C→rC) → GELU (exact) → Linear(rC→C)`.
//!
//! Shapes: channel-last `B×h×w×C` in and out. Keys: `norm`, `op.*` (SS2D), `norm2`,
//! `mlp.fc1`, `mlp.fc2`.

use candle_core::Tensor;
use rand_chacha::ChaCha8Rng;
use xpoint_core::Result;
use xpoint_nn::{drop_path, gelu, layer_norm, Linear};

use super::init::Names;
use super::ss2d::{linear_last, Ss2d, Ss2dDims};

const EPS: f64 = 1e-5;

/// One VSS block.
#[derive(Debug)]
pub(crate) struct VssBlock {
    norm: (Tensor, Tensor),
    op: Ss2d,
    norm2: (Tensor, Tensor),
    fc1: Linear,
    fc2: Linear,
    /// Stochastic-depth probability of both residual branches.
    drop_path: f64,
}

impl VssBlock {
    pub(crate) fn new(
        names: &Names,
        dims: Ss2dDims,
        mlp_ratio: f64,
        drop_path: f64,
    ) -> Result<Self> {
        let c = dims.model;
        let hidden = (c as f64 * mlp_ratio) as usize;
        Ok(VssBlock {
            norm: names.pp("norm").layer_norm(c)?,
            op: Ss2d::new(&names.pp("op"), dims)?,
            norm2: names.pp("norm2").layer_norm(c)?,
            fc1: names.pp("mlp").pp("fc1").linear(c, hidden, true)?,
            fc2: names.pp("mlp").pp("fc2").linear(hidden, c, true)?,
            drop_path,
        })
    }

    /// Channel-last `B×h×w×C → B×h×w×C`; also returns the SS2D branch output (before drop
    /// path), for stage-by-stage comparisons.
    pub(crate) fn forward_t(
        &self,
        x: &Tensor,
        train: bool,
        rng: &mut ChaCha8Rng,
    ) -> Result<(Tensor, Tensor)> {
        let mut dp = |t: &Tensor| -> Result<Tensor> {
            if !train || self.drop_path == 0.0 {
                return Ok(t.clone());
            }
            drop_path(t, self.drop_path, train, rng)
        };
        let op = self
            .op
            .forward(&layer_norm(x, &self.norm.0, &self.norm.1, EPS)?)?;
        let x = (x + dp(&op)?)?;
        let h = layer_norm(&x, &self.norm2.0, &self.norm2.1, EPS)?;
        let h = linear_last(&self.fc2, &gelu(&linear_last(&self.fc1, &h)?)?)?;
        let x = (&x + dp(&h)?)?;
        Ok((x, op))
    }
}
