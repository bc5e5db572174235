//! Minimal layers shared by the encoder and head crates (which may not depend on each other):
//! convolution, batch norm with PyTorch's running-statistics update, and a linear layer. They
//! hold tensors that the caller creates (usually `Var`s of a `VarMap`), named as in PyTorch.

use candle_core::{Tensor, Var};

use super::activation::relu;
use super::conv::conv2d;
use super::norm::{batch_norm_eval, batch_norm_train, relu_batch_norm_train};
use crate::{Error, Result};

/// Whether a parameter name is a batch-norm buffer (running statistics), not trained.
pub fn is_buffer_name(name: &str) -> bool {
    name.ends_with("running_mean")
        || name.ends_with("running_var")
        || name.ends_with("num_batches_tracked")
}

/// A 2-D convolution `B×C×H×W → B×O×Ho×Wo` with optional bias and zero padding.
#[derive(Clone, Debug)]
pub struct Conv2d {
    weight: Tensor,
    bias: Option<Tensor>,
    padding: usize,
    stride: usize,
}

impl Conv2d {
    /// A convolution with `weight` `O×C×kh×kw` and `bias` `O`.
    pub fn new(
        weight: Tensor,
        bias: Option<Tensor>,
        padding: usize,
        stride: usize,
    ) -> Result<Self> {
        let o = weight.dims4()?.0;
        if let Some(b) = &bias {
            if b.dims() != [o] {
                return Err(Error::SizeMismatch {
                    what: format!("conv bias {:?} for {o} output channels", b.dims()),
                });
            }
        }
        Ok(Conv2d {
            weight,
            bias,
            padding,
            stride,
        })
    }

    /// Applies the convolution.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = conv2d(x, &self.weight, self.padding, self.stride)?;
        match &self.bias {
            Some(b) => Ok(y.broadcast_add(&b.reshape((1, (), 1, 1))?)?),
            None => Ok(y),
        }
    }

    /// `forward(reflection_pad2d(x, [reflect_pad; 4]))` in one fused op (training path; with
    /// `reflect_pad` 0 the convolution's own zero padding applies).
    pub fn forward_padded(&self, x: &Tensor, reflect_pad: usize) -> Result<Tensor> {
        super::conv_train::conv2d_train(x, self, reflect_pad)
    }

    /// The kernel `O×C×kh×kw`.
    pub fn weight(&self) -> &Tensor {
        &self.weight
    }

    /// The bias `O`, if any.
    pub fn bias(&self) -> Option<&Tensor> {
        self.bias.as_ref()
    }

    /// Zero padding on every side.
    pub fn padding(&self) -> usize {
        self.padding
    }

    /// Stride.
    pub fn stride(&self) -> usize {
        self.stride
    }
}

/// Batch normalisation over dimension 1 (eps and momentum as PyTorch: running statistics
/// `r ← (1−m)·r + m·s`, with the unbiased batch variance).
#[derive(Clone, Debug)]
pub struct BatchNorm2d {
    weight: Tensor,
    bias: Tensor,
    running_mean: Var,
    running_var: Var,
    eps: f64,
    momentum: f64,
}

impl BatchNorm2d {
    /// A batch norm with affine `weight`/`bias` and running statistics (all `C`).
    pub fn new(
        weight: Tensor,
        bias: Tensor,
        running_mean: Var,
        running_var: Var,
        eps: f64,
        momentum: f64,
    ) -> Result<Self> {
        let c = weight.dims1()?;
        for (t, what) in [
            (&bias, "bias"),
            (running_mean.as_tensor(), "running_mean"),
            (running_var.as_tensor(), "running_var"),
        ] {
            if t.dims() != [c] {
                return Err(Error::SizeMismatch {
                    what: format!("batch norm {what} {:?}, weight has {c} channels", t.dims()),
                });
            }
        }
        Ok(BatchNorm2d {
            weight,
            bias,
            running_mean,
            running_var,
            eps,
            momentum,
        })
    }

    /// Normalises with batch statistics (and updates the running ones) when `train`, else with
    /// the running statistics.
    pub fn forward_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            return batch_norm_eval(
                x,
                &self.weight,
                &self.bias,
                &self.running_mean.as_detached_tensor(),
                &self.running_var.as_detached_tensor(),
                self.eps,
            );
        }
        let (y, mean, var) = batch_norm_train(x, &self.weight, &self.bias, self.eps)?;
        self.update_running(x, &mean, &var)?;
        Ok(y)
    }

    /// `forward_t(relu(x), train)`; in training one fused pass that never stores `relu(x)`.
    pub fn forward_relu_t(&self, x: &Tensor, train: bool) -> Result<Tensor> {
        if !train {
            return self.forward_t(&relu(x)?, false);
        }
        let (y, mean, var) = relu_batch_norm_train(x, &self.weight, &self.bias, self.eps)?;
        self.update_running(x, &mean, &var)?;
        Ok(y)
    }

    /// PyTorch's running-statistics update from one batch's mean and biased variance.
    fn update_running(&self, x: &Tensor, mean: &Tensor, var: &Tensor) -> Result<()> {
        let n = (x.elem_count() / x.dims()[1]) as f64;
        let unbiased = if n > 1.0 { n / (n - 1.0) } else { 1.0 };
        let m = self.momentum;
        let rm = ((self.running_mean.as_detached_tensor() * (1.0 - m))? + (mean.detach() * m)?)?;
        let rv = ((self.running_var.as_detached_tensor() * (1.0 - m))?
            + (var.detach() * (m * unbiased))?)?;
        self.running_mean.set(&rm)?;
        self.running_var.set(&rv)?;
        Ok(())
    }

    /// The eval-mode transform as `y = x·scale + shift` per channel.
    pub fn eval_affine(&self) -> Result<(Vec<f32>, Vec<f32>)> {
        let v = |t: &Tensor| -> Result<Vec<f64>> {
            Ok(t.to_dtype(candle_core::DType::F64)?.to_vec1::<f64>()?)
        };
        let (w, b) = (v(&self.weight)?, v(&self.bias)?);
        let (m, var) = (
            v(self.running_mean.as_tensor())?,
            v(self.running_var.as_tensor())?,
        );
        let scale: Vec<f64> = w
            .iter()
            .zip(&var)
            .map(|(w, v)| w / (v + self.eps).sqrt())
            .collect();
        let shift = b.iter().zip(&m).zip(&scale).map(|((b, m), s)| b - m * s);
        Ok((
            scale.iter().map(|&s| s as f32).collect(),
            shift.map(|s| s as f32).collect(),
        ))
    }

    /// The running mean.
    pub fn running_mean(&self) -> &Tensor {
        self.running_mean.as_tensor()
    }

    /// The running variance.
    pub fn running_var(&self) -> &Tensor {
        self.running_var.as_tensor()
    }
}

/// A fully connected layer `B×in → B×out` (`weight` is `out×in`, as PyTorch).
#[derive(Clone, Debug)]
pub struct Linear {
    weight: Tensor,
    bias: Option<Tensor>,
}

impl Linear {
    /// A linear layer with `weight` `out×in` and `bias` `out`.
    pub fn new(weight: Tensor, bias: Option<Tensor>) -> Result<Self> {
        weight.dims2()?;
        Ok(Linear { weight, bias })
    }

    /// Applies the layer to `B×in`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        super::linear(x, &self.weight, self.bias.as_ref())
    }

    /// Input width.
    pub fn in_features(&self) -> usize {
        self.weight.dims()[1]
    }
}
