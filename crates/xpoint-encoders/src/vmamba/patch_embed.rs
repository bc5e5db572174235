//! VMamba's stem and stage transitions (VMamba, arXiv 2401.10166; fidelity §4.4): patch embed
//! "v2" and downsample "v3", both stride-2 3×3 convolutions followed by a channel LayerNorm.
//!
//! Shapes: patch embed `B×3×H×W → B×H/4×W/4×C` (channel-last); downsample
//! `B×h×w×C → B×h/2×w/2×2C`. Key names follow the reference's `nn.Sequential` indices:
//! `patch_embed.{0 conv, 2 LN, 5 conv, 7 LN}` (1, 3, 6 are permutes, 4 the GELU) and
//! `downsample.{1 conv, 3 LN}`.

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{gelu, layer_norm2d, Conv2d};

use super::init::Names;

const EPS: f64 = 1e-5;

/// A stride-2 3×3 convolution (bias) followed by a LayerNorm over channels, on NCHW.
#[derive(Debug)]
struct ConvNorm {
    conv: Conv2d,
    norm: (Tensor, Tensor),
}

impl ConvNorm {
    fn new(conv: &Names, norm: &Names, cin: usize, cout: usize) -> Result<Self> {
        Ok(ConvNorm {
            conv: conv.conv2d(cin, cout, 3, 2, true)?,
            norm: norm.layer_norm(cout)?,
        })
    }

    /// `B×Cin×H×W → B×Cout×H/2×W/2`.
    fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.conv.forward(x)?;
        layer_norm2d(&y, &self.norm.0, &self.norm.1, EPS)
    }
}

/// Patch embed v2: conv(3→C/2, s2) → LN → GELU → conv(C/2→C, s2) → LN.
#[derive(Debug)]
pub(crate) struct PatchEmbed {
    first: ConvNorm,
    second: ConvNorm,
}

impl PatchEmbed {
    pub(crate) fn new(names: &Names, cin: usize, dim: usize) -> Result<Self> {
        Ok(PatchEmbed {
            first: ConvNorm::new(&names.pp(0), &names.pp(2), cin, dim / 2)?,
            second: ConvNorm::new(&names.pp(5), &names.pp(7), dim / 2, dim)?,
        })
    }

    /// `B×3×H×W` → channel-last `B×H/4×W/4×C`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = gelu(&self.first.forward(x)?)?;
        let y = self.second.forward(&y)?;
        Ok(y.permute((0, 2, 3, 1))?.contiguous()?)
    }
}

/// Downsample v3: conv(C→2C, s2) → LN, between stages.
#[derive(Debug)]
pub(crate) struct Downsample(ConvNorm);

impl Downsample {
    pub(crate) fn new(names: &Names, dim: usize) -> Result<Self> {
        Ok(Downsample(ConvNorm::new(
            &names.pp(1),
            &names.pp(3),
            dim,
            2 * dim,
        )?))
    }

    /// Channel-last `B×h×w×C → B×h/2×w/2×2C`.
    pub(crate) fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = self.0.forward(&x.permute((0, 3, 1, 2))?.contiguous()?)?;
        Ok(y.permute((0, 2, 3, 1))?.contiguous()?)
    }
}
