//! The inference path of Swin's (shifted-)window attention (Liu et al., arXiv 2103.14030; v2:
//! arXiv 2111.09883), fidelity §4.3: cyclic shift, window partition, (cosine) logits with the
//! position bias and the shift mask, softmax, `P·V` and the window reverse in one pass over
//! the qkv projection, parallel over batch × window × head: the forward kernel of the training
//! op ([`super::attn_op`]) on plain data, with no autograd graph. It computes what the op-by-op
//! path of [`super::attention`] computes (up to summation order) without materialising the
//! `B'×h×N×N` intermediates.
//!
//! Shapes: qkv `B×H×W×3C` channel-last, each token `(q | k | v) × heads × d`; bias `h×N×N`
//! (`N = w²`); output `B×H×W×C`, each token `heads × d`.

use xpoint_core::Result;

use super::attn_op::WindowAttnCore;

/// Logit added across the regions of a shifted window (the reference's mask value).
pub(crate) const MASK: f32 = -100.0;

/// Sizes of one attention call; `H`, `W` are multiples of `window`.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Geometry {
    pub b: usize,
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub heads: usize,
    pub window: usize,
    pub shift: usize,
}

/// How a head's logits are formed before the bias.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Logits<'a> {
    /// v2: `(q̂·k̂ᵀ)·scale[head]` with unit rows (`x / max(‖x‖, eps)`).
    Cosine { scale: &'a [f32], eps: f32 },
    /// v1: `(q·scale)·kᵀ`.
    Dot { scale: f32 },
}

/// The shift mask's region (0, 1 or 2) of shifted-frame coordinate `i` along a side of `len`,
/// window `w`, shift `s`.
pub(crate) fn region(i: usize, len: usize, w: usize, s: usize) -> usize {
    if i < len - w {
        0
    } else if i < len - s {
        1
    } else {
        2
    }
}

/// Window attention over `qkv` (see the module docs); `bias` is `h×N×N`.
pub(crate) fn attend(
    qkv: &[f32],
    g: Geometry,
    logits: Logits<'_>,
    bias: &[f32],
) -> Result<Vec<f32>> {
    let (scale, cosine_eps) = match logits {
        Logits::Cosine { scale, eps } => (scale.to_vec(), Some(eps)),
        Logits::Dot { scale } => (vec![scale; g.heads], None),
    };
    let op = WindowAttnCore {
        geometry: g,
        cosine_eps,
    };
    Ok(op.forward_slices((qkv, bias, &scale), false)?.0)
}
