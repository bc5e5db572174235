//! Softplus (PyTorch's, threshold 20, exact `log1p`), GELU (exact erf form), SiLU, softmax
//! over any dimension, drop path and dropout with explicit random number generators (so that
//! training is reproducible from the seed). All carry gradients.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rand::Rng;

use super::util::{ensure_cpu_f32, f32_slice, is_cpu_f32, with_f32};
use crate::{Error, Result};
use xpoint_kernels::{
    gelu_backward_in_place, gelu_in_place, silu_backward_in_place, silu_in_place,
};

/// Above this, softplus is the identity (PyTorch's default threshold, beta 1).
const SOFTPLUS_THRESHOLD: f32 = 20.0;

struct Softplus;

impl CustomOp1 for Softplus {
    fn name(&self) -> &'static str {
        "softplus"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        let out = x
            .iter()
            .map(|&v| {
                if v > SOFTPLUS_THRESHOLD {
                    v
                } else {
                    v.exp().ln_1p()
                }
            })
            .collect();
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        // d softplus / dx = sigmoid(x) below the threshold, 1 above it.
        let sigmoid = (arg.neg()?.exp()? + 1.0)?.recip()?;
        let above = arg.gt(SOFTPLUS_THRESHOLD as f64)?;
        let slope = above.where_cond(&arg.ones_like()?, &sigmoid)?;
        Ok(Some((grad * slope)?))
    }
}

/// `log(1 + exp(x))`, the identity above 20 (PyTorch `F.softplus`). f32 on the CPU.
pub fn softplus(x: &Tensor) -> Result<Tensor> {
    ensure_cpu_f32(x, "softplus")?;
    Ok(x.contiguous()?.apply_op1(Softplus)?)
}

fn check_prob(p: f64, key: &str) -> Result<()> {
    if !(0.0..1.0).contains(&p) {
        return Err(Error::invalid(key, p, "must lie in [0, 1)"));
    }
    Ok(())
}

/// Stochastic depth: in training, zeroes whole samples (dimension 0) with probability `p` and
/// scales the survivors by `1/(1−p)`; the identity otherwise.
pub fn drop_path(x: &Tensor, p: f64, train: bool, rng: &mut impl Rng) -> Result<Tensor> {
    check_prob(p, "drop_path")?;
    if !train || p == 0.0 || x.rank() == 0 {
        return Ok(x.clone());
    }
    let b = x.dim(0)?;
    let mask = drop_path_scales(b, p, rng);
    let mut shape = vec![1usize; x.rank()];
    shape[0] = b;
    let mask = Tensor::from_vec(mask, shape, x.device())?.to_dtype(x.dtype())?;
    Ok(x.broadcast_mul(&mask)?)
}

/// The per-sample factors of [`drop_path`] (`1/(1−p)` for a kept sample, 0 for a dropped one),
/// drawn as it draws them, for ops that apply stochastic depth inside their own kernels.
pub fn drop_path_scales(b: usize, p: f64, rng: &mut impl Rng) -> Vec<f32> {
    let keep = 1.0 - p;
    (0..b)
        .map(|_| {
            if rng.random::<f64>() < keep {
                (1.0 / keep) as f32
            } else {
                0.0
            }
        })
        .collect()
}

/// Dropout: in training, zeroes each element with probability `p` and scales the rest by
/// `1/(1−p)`; the identity otherwise.
pub fn dropout(x: &Tensor, p: f64, train: bool, rng: &mut impl Rng) -> Result<Tensor> {
    check_prob(p, "dropout")?;
    if !train || p == 0.0 {
        return Ok(x.clone());
    }
    let keep = 1.0 - p;
    let mask: Vec<f32> = (0..x.elem_count())
        .map(|_| {
            if rng.random::<f64>() < keep {
                (1.0 / keep) as f32
            } else {
                0.0
            }
        })
        .collect();
    let mask = Tensor::from_vec(mask, x.shape(), x.device())?.to_dtype(x.dtype())?;
    Ok((x * mask)?)
}

struct Relu;

impl CustomOp1 for Relu {
    fn name(&self) -> &'static str {
        "relu"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        Ok((
            CpuStorage::F32(x.iter().map(|&v| v.max(0.0)).collect()),
            l.shape().clone(),
        ))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        Ok(Some((grad * arg.gt(0.0)?.to_dtype(grad.dtype())?)?))
    }
}

/// `max(x, 0)` with PyTorch's gradient at 0 (zero; candle's `relu` passes it, as `x ≥ 0`).
/// One pass on f32 CPU tensors; other tensors use a masked product.
pub fn relu(x: &Tensor) -> Result<Tensor> {
    if is_cpu_f32(x) {
        return Ok(x.contiguous()?.apply_op1(Relu)?);
    }
    let mask = x.gt(0.0)?.to_dtype(x.dtype())?;
    Ok((x * mask)?)
}

/// An elementwise activation with vectorised kernels: `forward` runs in place on a copy of
/// the input, `backward(x, y, g)` turns the output gradient `g` into the input gradient in
/// place, with the input `x` and the output `y` at hand.
struct Pointwise {
    name: &'static str,
    forward: fn(&mut [f32]),
    backward: fn(&[f32], &[f32], &mut [f32]),
}

/// GELU (exact): `d/dx x·Φ(x) = Φ(x) + x·φ(x)` in one pass, `Φ(x)` read off the output.
const GELU: Pointwise = Pointwise {
    name: "gelu-erf",
    forward: gelu_in_place,
    backward: gelu_backward_in_place,
};

/// SiLU: `d/dx x·σ(x)` in one pass from the input alone.
const SILU: Pointwise = Pointwise {
    name: "silu",
    forward: silu_in_place,
    backward: |x, _, g| silu_backward_in_place(x, g),
};

impl CustomOp1 for Pointwise {
    fn name(&self) -> &'static str {
        self.name
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let mut out = f32_slice(s, l, self.name)?.to_vec();
        (self.forward)(&mut out);
        Ok((CpuStorage::F32(out), l.shape().clone()))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (arg, res, grad) = (arg.contiguous()?, res.contiguous()?, grad.contiguous()?);
        let mut out = with_f32(&grad, self.name, |g| g.to_vec())?;
        with_f32(&arg, self.name, |x| {
            with_f32(&res, self.name, |y| (self.backward)(x, y, &mut out))
        })??;
        Ok(Some(Tensor::from_vec(out, arg.shape(), arg.device())?))
    }
}

/// GELU in its exact form `x·Φ(x) = x/2·(1 + erf(x/√2))`, PyTorch's default `nn.GELU()`
/// (not the tanh approximation that candle's `gelu` computes). f32 CPU tensors take one
/// parallel pass each way; others candle's `gelu_erf`, whose backward is a dozen ops.
pub fn gelu(x: &Tensor) -> Result<Tensor> {
    if is_cpu_f32(x) {
        return Ok(x.contiguous()?.apply_op1(GELU)?);
    }
    Ok(x.gelu_erf()?)
}

/// SiLU `x·sigmoid(x)` (VMamba's SS2D activation). f32 CPU tensors take one parallel pass each
/// way; others candle's `silu`, whose backward is eight elementwise ops.
pub fn silu(x: &Tensor) -> Result<Tensor> {
    if is_cpu_f32(x) {
        return Ok(x.contiguous()?.apply_op1(SILU)?);
    }
    Ok(x.silu()?)
}

/// Softmax along `dim`, composed of differentiable ops (candle-nn's `softmax_last_dim` is
/// fused without a backward). The subtracted row maximum is detached: softmax does not depend
/// on it, so its gradient would be zero anyway.
pub fn softmax(x: &Tensor, dim: usize) -> Result<Tensor> {
    if dim >= x.rank() {
        return Err(Error::invalid(
            "softmax dim",
            dim,
            "must be below the tensor rank",
        ));
    }
    let max = x.max_keepdim(dim)?.detach();
    let e = x.broadcast_sub(&max)?.exp()?;
    let sum = e.sum_keepdim(dim)?;
    Ok(e.broadcast_div(&sum)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;
    use rand::SeedableRng;

    #[test]
    fn softplus_values_and_gradient() {
        let x = Tensor::new(&[-30f32, -1., 0., 2., 25.], &Device::Cpu).unwrap();
        let y: Vec<f32> = softplus(&x).unwrap().to_vec1().unwrap();
        assert!((y[0] - (-30f32).exp()).abs() < 1e-18);
        assert!((y[2] - 2f32.ln()).abs() < 1e-7);
        assert_eq!(y[4], 25.0);
        let x = Tensor::new(&[-3f32, -0.5, 0.3, 4.0, 19.0, 21.0], &Device::Cpu).unwrap();
        check_gradient(softplus, &x, 1e-2, 1e-3).unwrap();
    }

    #[test]
    fn gelu_matches_the_erf_formula_and_has_a_gradient() {
        // PyTorch: F.gelu(torch.tensor([-3., -1., 0., 0.5, 2.])) (approximate='none').
        let x = Tensor::new(&[-3f32, -1., 0., 0.5, 2.], &Device::Cpu).unwrap();
        let y: Vec<f32> = gelu(&x).unwrap().to_vec1().unwrap();
        let want = [
            -0.004_049_694f32,
            -0.158_655_25,
            0.,
            0.345_731_23,
            1.954_499_7,
        ];
        for (v, e) in y.iter().zip(want) {
            assert!((v - e).abs() < 1e-6, "{v} vs {e}");
        }
        let x = Tensor::new(&[-2.5f32, -0.7, 0.1, 1.3, 3.0], &Device::Cpu).unwrap();
        check_gradient(gelu, &x, 1e-2, 1e-3).unwrap();
        check_gradient(silu, &x, 1e-2, 1e-3).unwrap();
        let s: Vec<f32> = silu(&x).unwrap().to_vec1().unwrap();
        assert!((s[3] - 1.3 / (1.0 + (-1.3f32).exp())).abs() < 1e-6);
    }

    #[test]
    fn silu_matches_candles_composed_silu_and_its_gradient() {
        // More than one parallel chunk, both tails, and the f64 formula on a few points.
        let n = 40_000;
        let x = crate::ops::random::normal_var(4, 0.0, 6.0, n);
        let g = crate::ops::seeded_normal(5, 0f32, 1., n).unwrap();
        let fast = silu(&x).unwrap();
        let slow = x.silu().unwrap();
        let rel = |a: &Tensor, b: &Tensor| {
            let d = (a - b).unwrap().abs().unwrap();
            let scale = (b.abs().unwrap() + 1e-30).unwrap();
            (d / scale)
                .unwrap()
                .max_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap()
        };
        assert!(rel(&fast, &slow) < 1e-6, "silu {}", rel(&fast, &slow));
        let gf = (fast * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let gs = (slow * &g).unwrap().sum_all().unwrap().backward().unwrap();
        let (gf, gs) = (gf.get(&x).unwrap(), gs.get(&x).unwrap());
        let d = crate::testutil::max_abs(gf, gs);
        assert!(d < 2e-6, "silu gradient {d}");
        let pts = Tensor::new(&[-20f32, -1.5, 0.0, 0.75, 12.0], &Device::Cpu).unwrap();
        let y: Vec<f32> = silu(&pts).unwrap().to_vec1().unwrap();
        for (v, x) in y.iter().zip([-20f64, -1.5, 0.0, 0.75, 12.0]) {
            let want = x / (1.0 + (-x).exp());
            assert!(
                (*v as f64 - want).abs() <= 4e-7 * want.abs().max(1e-9),
                "silu({x}) = {v}"
            );
        }
    }

    #[test]
    fn softmax_values_and_gradient() {
        let dev = Device::Cpu;
        let x = Tensor::new(&[[1f32, 2., 3.], [1000., 1000., 1000.]], &dev).unwrap();
        let y: Vec<Vec<f32>> = softmax(&x, 1).unwrap().to_vec2().unwrap();
        let z = 1f32 + 1f32.exp() + 2f32.exp();
        for (v, e) in y[0].iter().zip([1. / z, 1f32.exp() / z, 2f32.exp() / z]) {
            assert!((v - e).abs() < 1e-6);
        }
        assert!(y[1].iter().all(|v| (v - 1. / 3.).abs() < 1e-6));
        let x = crate::ops::seeded_normal(1, 0f32, 1., (3, 4, 5)).unwrap();
        for dim in 0..3 {
            let s = softmax(&x, dim).unwrap().sum(dim).unwrap();
            assert!(
                (s - 1.0)
                    .unwrap()
                    .abs()
                    .unwrap()
                    .max_all()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
                    < 1e-6
            );
            check_gradient(|t| softmax(t, dim), &x, 1e-2, 2e-3).unwrap();
        }
        assert!(softmax(&x, 3).is_err());
    }

    #[test]
    fn relu_gradient_is_zero_at_zero() {
        let x = candle_core::Var::new(&[-1f32, 0., 2.], &Device::Cpu).unwrap();
        let y = relu(x.as_tensor()).unwrap();
        assert_eq!(y.to_vec1::<f32>().unwrap(), vec![0., 0., 2.]);
        let g = y.sum_all().unwrap().backward().unwrap();
        assert_eq!(
            g.get(x.as_tensor()).unwrap().to_vec1::<f32>().unwrap(),
            vec![0., 0., 1.]
        );
    }

    #[test]
    fn drop_path_and_dropout() {
        let mut rng = rand_chacha::ChaCha12Rng::seed_from_u64(3);
        let x = Tensor::ones((64, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        let y = drop_path(&x, 0.5, true, &mut rng).unwrap();
        let per: Vec<f32> = y.sum((1, 2)).unwrap().to_vec1().unwrap();
        assert!(per.iter().all(|&v| v == 0.0 || v == 8.0));
        assert!(per.contains(&0.0) && per.contains(&8.0));
        assert_eq!(
            drop_path(&x, 0.5, false, &mut rng)
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap(),
            256.0
        );
        let d = dropout(&x, 0.25, true, &mut rng).unwrap();
        let mean = d.mean_all().unwrap().to_scalar::<f32>().unwrap();
        assert!((mean - 1.0).abs() < 0.2);
        assert!(dropout(&x, 1.0, true, &mut rng).is_err());
    }
}
