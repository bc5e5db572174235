//! Network heads for xpoint on candle (XPoint, arXiv 2411.07430, fidelity §4.5–§4.6 and §5):
//! interest points (`cell65`), dense descriptors (`dense`) and homography regression
//! (`cost_volume`), each owning its loss, plus keypoint extraction and descriptor sampling.

mod conv_head;
mod dense_hinge;
pub mod descriptor;
pub mod detector_loss;
pub mod extract;
pub mod homography;
pub mod interest_point;

pub use descriptor::{DenseDescriptorHead, DenseDescriptorHeadConfig};
pub use detector_loss::DetectorLoss;
pub use extract::{box_nms, extract_keypoints, sample_descriptors, ExtractConfig};
pub use homography::{CostVolumeHead, CostVolumeHeadConfig};
pub use interest_point::{Assignment, Cell65Head, Cell65HeadConfig};

use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Result};

/// What every head's `build` does: the encoder's channels and stride from `ctx`, the store of
/// stream `offset`, the head made under `prefix` by `make`, then its own `weights` loaded.
pub(crate) fn build_head<H>(
    ctx: &BuildContext,
    head: &str,
    (offset, prefix): (u64, &str),
    weights: Option<&std::path::Path>,
    make: impl FnOnce(usize, usize, &xpoint_nn::Scope, xpoint_nn::ParamStore) -> Result<H>,
) -> Result<H> {
    use xpoint_nn::NetContext;
    let (c, s) = encoder_dims(ctx, head)?;
    let store = ctx.store(offset);
    let built = make(c, s, &store.scope(prefix), store.clone())?;
    ctx.load_component_weights(&store, prefix, weights)?;
    Ok(built)
}

/// The encoder's output channels and stride from the build context, or an error naming them.
pub(crate) fn encoder_dims(ctx: &BuildContext, head: &str) -> Result<(usize, usize)> {
    match (ctx.encoder_channels, ctx.encoder_stride) {
        (Some(c), Some(s)) if c > 0 && s > 0 => Ok((c, s)),
        _ => Err(Error::msg(format!(
            "{head}: the build context lacks the encoder's channels and stride \
             (build the encoder first; got channels {:?}, stride {:?})",
            ctx.encoder_channels, ctx.encoder_stride
        ))),
    }
}
