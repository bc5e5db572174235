//! The image ↔ token adapters around the Swin stages, as the reference XPoint encoder wraps
//! Swin V2 (arXiv 2111.09883) for its heads, fidelity §4.3.
//!
//! * Input: grey `B×1×H×W` is repeated to 3 channels; bottom/right reflection padding up to a
//!   multiple of `downsample·window/2` (the reference's rule, 128 for SwinV2-T/8; a no-op at
//!   256² and 512×640).
//! * Patch embedding: a `p×p` stride-`p` convolution with bias (`patch_embed.proj`, computed as
//!   patches × weight, which is exact because the patches do not overlap) → `LayerNorm`
//!   (`patch_embed.norm`): `B×3×H×W → B×H/p×W/p×E`.
//! * Output: the final-normed tokens `B×h×w×C` → `B×C×h×w` → DCR depth-to-space with block 4 →
//!   `B×C/16×4h×4w` → cropped to the unpadded `4·H/downsample × 4·W/downsample`.

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{depth_to_space_dcr, layer_norm, reflection_pad2d, Scope};

use super::block::{norm_params, LN_EPS};
use xpoint_nn::linear;

/// Block size of the output depth-to-space.
pub(crate) const UNEMBED_BLOCK: usize = 4;

/// The patch embedding (see the module docs).
#[derive(Debug)]
pub(crate) struct PatchEmbed {
    /// `E×(C·p·p)`, the convolution kernel flattened.
    weight: Tensor,
    bias: Tensor,
    norm: (Tensor, Tensor),
    patch: usize,
    in_chans: usize,
    embed: usize,
}

impl PatchEmbed {
    /// Creates the parameters under `scope` (`patch_embed`).
    pub(crate) fn new(scope: &Scope, in_chans: usize, embed: usize, patch: usize) -> Result<Self> {
        let proj = scope.pp("proj");
        // PyTorch's conv default: uniform ±1/√fan_in.
        let bound = 1.0 / ((in_chans * patch * patch) as f64).sqrt();
        let init = xpoint_nn::ParamInit::Uniform(-bound, bound);
        let w = proj.get("weight", &[embed, in_chans, patch, patch], init)?;
        let bias = proj.get("bias", &[embed], init)?;
        Ok(PatchEmbed {
            weight: w.reshape((embed, in_chans * patch * patch))?,
            bias,
            norm: norm_params(&scope.pp("norm"), embed, 1.0)?,
            patch,
            in_chans,
            embed,
        })
    }

    /// `B×C×H×W` (multiples of the patch) → normalised tokens `B×H/p×W/p×E`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c, h, w) = x.dims4()?;
        let p = self.patch;
        let (hp, wp) = (h / p, w / p);
        let patches = x
            .reshape(vec![b, c, hp, p, wp, p])?
            .permute(vec![0, 2, 4, 1, 3, 5])?
            .contiguous()?
            .reshape((b * hp * wp, self.in_chans * p * p))?;
        let t = linear(&patches, &self.weight, Some(&self.bias))?;
        let t = layer_norm(&t, &self.norm.0, &self.norm.1, LN_EPS)?;
        Ok(t.reshape((b, hp, wp, self.embed))?)
    }
}

/// Reflection-pads `x` (`B×C×H×W`) bottom/right to multiples of `m` (zero padding where the
/// image is too small to reflect).
pub(crate) fn pad_input(x: &Tensor, m: usize) -> Result<Tensor> {
    let (_, _, h, w) = x.dims4()?;
    let (ph, pw) = (h.div_ceil(m) * m - h, w.div_ceil(m) * m - w);
    if ph == 0 && pw == 0 {
        return Ok(x.clone());
    }
    if ph < h && pw < w {
        return reflection_pad2d(x, [0, pw, 0, ph]);
    }
    Ok(x.pad_with_zeros(2, 0, ph)?.pad_with_zeros(3, 0, pw)?)
}

/// Final tokens `B×h×w×C` → `B×C/16×oh×ow` (DCR depth-to-space by 4, cropped to `oh×ow`).
pub(crate) fn unembed(tokens: &Tensor, oh: usize, ow: usize) -> Result<Tensor> {
    let x = tokens.permute((0, 3, 1, 2))?.contiguous()?;
    let y = depth_to_space_dcr(&x, UNEMBED_BLOCK)?;
    let (_, _, h, w) = y.dims4()?;
    if h == oh && w == ow {
        return Ok(y);
    }
    Ok(y.narrow(2, 0, oh)?.narrow(3, 0, ow)?.contiguous()?)
}
