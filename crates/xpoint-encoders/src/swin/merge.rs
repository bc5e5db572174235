//! Patch merging, the 2× downsampling between Swin stages (arXiv 2103.14030; Swin V2, arXiv
//! 2111.09883), fidelity §4.3.
//!
//! Shapes: `B×H×W×C → B×H/2×W/2×2C`. The 2×2 neighbours are concatenated in the order (even
//! row, even col), (odd row, even col), (even row, odd col), (odd row, odd col) into `4C`, then
//! * v2: `Linear(4C → 2C, no bias)` (`reduction`) → `LayerNorm(2C)` (`norm`);
//! * v1: `LayerNorm(4C)` → `Linear(4C → 2C, no bias)`.
//!
//! Odd sizes are zero-padded bottom/right first (the original Swin's rule).

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{layer_norm, Scope};

use super::attention::linear_params;
use super::block::{norm_params, LN_EPS};
use xpoint_nn::linear;

/// One patch-merging layer.
#[derive(Debug)]
pub(crate) struct PatchMerging {
    reduction: Tensor,
    norm: (Tensor, Tensor),
    norm_first: bool,
}

impl PatchMerging {
    /// Creates the parameters under `scope` (`…downsample`) for input width `dim`.
    pub(crate) fn new(scope: &Scope, dim: usize, v2: bool) -> Result<Self> {
        let (reduction, _) = linear_params(&scope.pp("reduction"), 4 * dim, 2 * dim, false)?;
        let norm_dim = if v2 { 2 * dim } else { 4 * dim };
        Ok(PatchMerging {
            reduction,
            norm: norm_params(&scope.pp("norm"), norm_dim, 1.0)?,
            norm_first: !v2,
        })
    }

    /// Merges `x` (`B×H×W×C`).
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, h, w, c) = x.dims4()?;
        let x = x.pad_with_zeros(1, 0, h % 2)?.pad_with_zeros(2, 0, w % 2)?;
        let (h2, w2) = (h.div_ceil(2), w.div_ceil(2));
        // B×H/2×2(row)×W/2×2(col)×C → B×H/2×W/2×col×row×C: flattened index col·2 + row.
        let t = x
            .reshape(vec![b, h2, 2, w2, 2, c])?
            .permute(vec![0, 1, 3, 4, 2, 5])?
            .contiguous()?
            .reshape((b * h2 * w2, 4 * c))?;
        let ln = |t: &Tensor| layer_norm(t, &self.norm.0, &self.norm.1, LN_EPS);
        let y = if self.norm_first {
            linear(&ln(&t)?, &self.reduction, None)?
        } else {
            ln(&linear(&t, &self.reduction, None)?)?
        };
        Ok(y.reshape((b, h2, w2, 2 * c))?)
    }
}
