//! The inference path of the networks' `pad → conv → ReLU/BN` units in one pass: the padding
//! (reflection or zeros) is written once into the buffer the shifted-view GEMMs read, and bias,
//! ReLU and the eval-mode batch norm (`y·scale + shift` per channel) are applied while the
//! result is cut out of the padded width. In eager candle the same unit makes five full passes
//! over tensors of up to 64×512×640 floats. No autograd graph is built: this is for eval mode.
//!
//! Shapes: `B×C×H×W → B×O×Ho×Wo` (as [`super::conv2d`] with the unit's padding).

use candle_core::{Device, Tensor};

use super::layers::{BatchNorm2d, Conv2d};
use super::pool::max_pool2d;
use super::util::with_f32;
use crate::{Error, Result};
use xpoint_kernels::conv_direct::{
    conv_padded_into, crop_into, pad_plane_into, PadMode, Plane, SCRATCH,
};
use xpoint_kernels::{conv_stencil, winograd};

/// What follows the convolution (and its bias).
#[derive(Clone, Copy, Debug)]
pub enum Post<'a> {
    /// Nothing.
    Identity,
    /// ReLU.
    Relu,
    /// ReLU, then batch norm with running statistics (the reference's `bn_first: false`).
    ReluBn(&'a BatchNorm2d),
    /// Batch norm with running statistics, then ReLU (`bn_first: true`).
    BnRelu(&'a BatchNorm2d),
    /// Batch norm with running statistics.
    Bn(&'a BatchNorm2d),
}

fn vec_of(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()?)
}

/// `pad → conv (+ bias) → post` in eval mode; `reflect_pad` pixels of reflection padding on
/// every side come before the convolution's own zero padding.
pub fn conv_block_eval(
    x: &Tensor,
    conv: &Conv2d,
    reflect_pad: usize,
    post: Post<'_>,
) -> Result<Tensor> {
    conv_block_eval_pooled(x, conv, reflect_pad, post, false)
}

/// [`conv_block_eval`], followed by a 2×2, stride-2 max pool (floor mode) when `pool` is set:
/// `B×O×⌊Ho/2⌋×⌊Wo/2⌋`. Padded 3×3 convolutions with 16 or more input channels run by
/// Winograd's F(2×2, 3×3) with the pool fused, those with fewer as a stencil; the others are
/// shifted-view GEMMs, and they and the stencil pool the full output.
pub fn conv_block_eval_pooled(
    x: &Tensor,
    conv: &Conv2d,
    reflect_pad: usize,
    post: Post<'_>,
    pool: bool,
) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("conv block: input must be B×C×H×W, got {:?}", x.dims()),
    })?;
    let (o, ck, kh, kw) = conv.weight().dims4()?;
    let zero_pad = conv.padding();
    if ck != c || conv.stride() != 1 || (reflect_pad > 0 && zero_pad > 0) {
        return Err(Error::SizeMismatch {
            what: format!(
                "conv block: input {:?}, kernel {:?}, stride {}, reflection {reflect_pad} with \
                 zero padding {zero_pad} (one kind of padding, stride 1)",
                x.dims(),
                conv.weight().dims(),
                conv.stride()
            ),
        });
    }
    let pad = reflect_pad.max(zero_pad);
    if (reflect_pad > 0 && (reflect_pad >= h || reflect_pad >= w))
        || h + 2 * pad < kh
        || w + 2 * pad < kw
    {
        return Err(Error::SizeMismatch {
            what: format!(
                "conv block: input {h}x{w} too small for padding {pad} and kernel {kh}x{kw}"
            ),
        });
    }
    let p = Plane {
        c,
        h,
        w,
        o,
        kh,
        kw,
        ph: pad,
        pw: pad,
    };
    let mode = if reflect_pad > 0 {
        PadMode::Reflect
    } else {
        PadMode::Zeros
    };
    let ws = vec_of(conv.weight())?;
    let bias = match conv.bias() {
        Some(t) => vec_of(t)?,
        None => vec![0.0; o],
    };
    let affine = |bn: &BatchNorm2d| -> Result<(Vec<f32>, Vec<f32>)> {
        let (scale, shift) = bn.eval_affine()?;
        if scale.len() != o {
            return Err(Error::SizeMismatch {
                what: format!(
                    "conv block: batch norm of {} channels after {o}",
                    scale.len()
                ),
            });
        }
        Ok((scale, shift))
    };
    let (scale, shift) = match post {
        Post::ReluBn(bn) | Post::BnRelu(bn) | Post::Bn(bn) => affine(bn)?,
        Post::Identity | Post::Relu => (vec![1.0; o], vec![0.0; o]),
    };
    let (relu_before, relu_after) = match post {
        Post::Relu | Post::ReluBn(_) => (true, false),
        Post::BnRelu(_) => (false, true),
        Post::Identity | Post::Bn(_) => (false, false),
    };
    let epi = winograd::Epilogue {
        bias,
        scale,
        shift,
        relu_before,
        relu_after,
    };
    let chw = c * h * w;
    if !pool && conv_stencil::fits(c, kh, kw, pad, h, w) {
        let mut out = vec![0f32; b * o * h * w];
        let mut run = |xs: &[f32]| {
            for (bi, dst) in out.chunks_exact_mut(o * h * w).enumerate() {
                let x = &xs[bi * chw..(bi + 1) * chw];
                conv_stencil::conv3x3_into(x, &ws, (c, o, h, w), mode, &epi, dst);
            }
        };
        if !read_in_place(x, &mut run) {
            run(&vec_of(x)?);
        }
        return Ok(Tensor::from_vec(out, (b, o, h, w), &Device::Cpu)?);
    }
    if winograd::fits(c, kh, kw, pad, h, w) {
        let g = winograd::Geometry { c, o, h, w, pool };
        let (ho, wo) = g.out_hw();
        let u = winograd::transform_kernel(&ws, o, c);
        let mut out = vec![0f32; b * o * ho * wo];
        let mut run = |xs: &[f32]| {
            for (bi, dst) in out.chunks_exact_mut((o * ho * wo).max(1)).enumerate() {
                winograd::conv3x3_into(&xs[bi * chw..(bi + 1) * chw], &u, &g, mode, &epi, dst);
            }
        };
        if !read_in_place(x, &mut run) {
            run(&vec_of(x)?);
        }
        return Ok(Tensor::from_vec(out, (b, o, ho, wo), &Device::Cpu)?);
    }
    let f = |oc: usize, v: f32| epi.value(oc, v);
    let (ho, wo) = p.out_hw();
    let mut out = vec![0f32; b * o * ho * wo];
    let (mut padded, mut wide) = (SCRATCH.take(), SCRATCH.take());
    let mut run = |xs: &[f32]| {
        for (bi, dst) in out.chunks_exact_mut(o * ho * wo).enumerate() {
            pad_plane_into(&xs[bi * chw..(bi + 1) * chw], &p, mode, &mut padded);
            conv_padded_into(&padded, &ws, &p, &mut wide);
            crop_into(&wide, &p, dst, &f);
        }
    };
    if !read_in_place(x, &mut run) {
        run(&vec_of(x)?);
    }
    SCRATCH.give(padded);
    SCRATCH.give(wide);
    let y = Tensor::from_vec(out, (b, o, ho, wo), &Device::Cpu)?;
    if pool {
        max_pool2d(&y, 2, 2, 0)
    } else {
        Ok(y)
    }
}

/// Runs `run` on the input's own buffer when it is contiguous f32 on the CPU (the usual case);
/// false when it must be copied first.
fn read_in_place(x: &Tensor, run: &mut dyn FnMut(&[f32])) -> bool {
    x.dtype() == candle_core::DType::F32
        && x.device().is_cpu()
        && x.is_contiguous()
        && with_f32(x, "conv block", run).is_ok()
}

#[cfg(test)]
#[path = "conv_block_tests.rs"]
mod tests;
