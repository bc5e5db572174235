//! The two-convolution decoder shared by the interest-point and descriptor heads (XPoint,
//! arXiv 2411.07430, fidelity §4.5): `pad 1 → conv 3×3 C→hidden → ReLU → BN → conv 1×1
//! hidden→out → BN`, shapes `B×C×Hc×Wc → B×out×Hc×Wc`.
//!
//! Module indices follow the reference's `nn.Sequential` (`1` conv, `3` BN, `4` conv, `5` BN;
//! with `bn_first` the first BN sits at `2`), so its checkpoints load by name. Without batch
//! norms it is SuperPoint's decoder (`convPa`/`convDa` → ReLU → `convPb`/`convDb`).

use candle_core::Tensor;
use xpoint_core::Result;
use xpoint_nn::{conv_block_eval, relu, BatchNorm2d, Conv2d, Post, Scope};

/// Layout options of a [`ConvHead`].
#[derive(Clone, Copy, Debug)]
pub(crate) struct ConvHeadLayout {
    pub in_channels: usize,
    pub hidden: usize,
    pub out_channels: usize,
    pub reflection_pad: bool,
    pub batch_norm: bool,
    pub bn_first: bool,
    pub final_batch_norm: bool,
}

#[derive(Debug)]
pub(crate) struct ConvHead {
    conv1: Conv2d,
    bn1: Option<BatchNorm2d>,
    conv2: Conv2d,
    bn2: Option<BatchNorm2d>,
    layout: ConvHeadLayout,
}

impl ConvHead {
    pub(crate) fn new(scope: &Scope, l: ConvHeadLayout) -> Result<Self> {
        let pad = usize::from(!l.reflection_pad);
        let conv1 = scope.pp(1).conv2d(l.in_channels, l.hidden, 3, pad, true)?;
        let bn1 = if l.batch_norm {
            Some(
                scope
                    .pp(if l.bn_first { 2 } else { 3 })
                    .batch_norm(l.hidden)?,
            )
        } else {
            None
        };
        let conv2 = scope.pp(4).conv2d(l.hidden, l.out_channels, 1, 0, true)?;
        let bn2 = if l.final_batch_norm {
            Some(scope.pp(5).batch_norm(l.out_channels)?)
        } else {
            None
        };
        Ok(ConvHead {
            conv1,
            bn1,
            conv2,
            bn2,
            layout: l,
        })
    }

    pub(crate) fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            // Inference: fused passes (same values, no autograd graph).
            let post = match (&self.bn1, self.layout.bn_first) {
                (Some(bn), true) => Post::BnRelu(bn),
                (Some(bn), false) => Post::ReluBn(bn),
                (None, _) => Post::Relu,
            };
            let pad = usize::from(self.layout.reflection_pad);
            let x = conv_block_eval(x, &self.conv1, pad, post)?;
            let post = match &self.bn2 {
                Some(bn) => Post::Bn(bn),
                None => Post::Identity,
            };
            return conv_block_eval(&x, &self.conv2, 0, post);
        }
        // Padding, bias and ReLU fused into the convolution and batch-norm ops.
        let x = self
            .conv1
            .forward_padded(x, usize::from(self.layout.reflection_pad))?;
        let x = match (&self.bn1, self.layout.bn_first) {
            (Some(bn), true) => relu(&bn.forward_t(&x, train)?)?,
            (Some(bn), false) => bn.forward_relu_t(&x, train)?,
            (None, _) => relu(&x)?,
        };
        let x = self.conv2.forward_padded(&x, 0)?;
        match &self.bn2 {
            Some(bn) => bn.forward_t(&x, train),
            None => Ok(x),
        }
    }
}
