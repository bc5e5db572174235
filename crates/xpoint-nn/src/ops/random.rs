//! Reproducible random tensors: f32 CPU tensors drawn from a seeded generator, so that a test
//! or benchmark sees the same numbers on every run (candle's `Tensor::rand` and `randn` draw
//! from the thread's generator, which nothing can seed).

use candle_core::{Device, Shape, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha12Rng;

use crate::{Error, Result};

/// Uniform in `[lo, hi)`, from `seed`.
pub fn seeded_uniform(seed: u64, lo: f32, hi: f32, shape: impl Into<Shape>) -> Result<Tensor> {
    if !(lo.is_finite() && hi.is_finite() && lo < hi) {
        return Err(Error::msg(format!(
            "seeded_uniform: the range [{lo}, {hi}) is empty or not finite"
        )));
    }
    let shape = shape.into();
    let mut rng = ChaCha12Rng::seed_from_u64(seed);
    let data: Vec<f32> = (0..shape.elem_count())
        .map(|_| rng.random_range(lo..hi))
        .collect();
    Ok(Tensor::from_vec(data, shape, &Device::Cpu)?)
}

/// Normal with mean `mean` and standard deviation `std`, from `seed` (Box–Muller in f64).
pub fn seeded_normal(seed: u64, mean: f32, std: f32, shape: impl Into<Shape>) -> Result<Tensor> {
    if !(mean.is_finite() && std.is_finite() && std >= 0.0) {
        return Err(Error::msg(format!(
            "seeded_normal: mean {mean} and standard deviation {std} must be finite, std ≥ 0"
        )));
    }
    let shape = shape.into();
    let n = shape.elem_count();
    let mut rng = ChaCha12Rng::seed_from_u64(seed);
    let mut data = Vec::with_capacity(n + 1);
    while data.len() < n {
        // 1 − u is in (0, 1], so the logarithm is finite.
        let u: f64 = 1.0 - rng.random::<f64>();
        let v: f64 = rng.random();
        for z in xpoint_kernels::box_muller(u, v) {
            data.push((f64::from(mean) + f64::from(std) * z) as f32);
        }
    }
    data.truncate(n);
    Ok(Tensor::from_vec(data, shape, &Device::Cpu)?)
}

/// A variable of [`seeded_normal`] values, for the network crates' gradient tests.
#[cfg(any(test, feature = "testutil"))]
#[allow(clippy::unwrap_used)]
pub fn normal_var(seed: u64, mean: f32, std: f32, shape: impl Into<Shape>) -> candle_core::Var {
    candle_core::Var::from_tensor(&seeded_normal(seed, mean, std, shape).unwrap()).unwrap()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_numbers_other_seed_others() {
        let a = seeded_uniform(3, -1.0, 1.0, (4, 5)).unwrap();
        let b = seeded_uniform(3, -1.0, 1.0, (4, 5)).unwrap();
        let c = seeded_uniform(4, -1.0, 1.0, (4, 5)).unwrap();
        let (a, b, c): (Vec<f32>, Vec<f32>, Vec<f32>) = (
            a.flatten_all().unwrap().to_vec1().unwrap(),
            b.flatten_all().unwrap().to_vec1().unwrap(),
            c.flatten_all().unwrap().to_vec1().unwrap(),
        );
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert!(a.iter().all(|v| (-1.0..1.0).contains(v)));
    }

    #[test]
    fn moments_are_those_asked_for() {
        let n = 200_000;
        let v: Vec<f32> = seeded_normal(7, 0.5, 2.0, n).unwrap().to_vec1().unwrap();
        let mean = v.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
        let var = v
            .iter()
            .map(|&x| (f64::from(x) - mean).powi(2))
            .sum::<f64>()
            / n as f64;
        // Standard errors: 2/√n ≈ 0.0045 for the mean, about 0.018 for the variance.
        assert!((mean - 0.5).abs() < 0.02, "mean {mean}");
        assert!((var - 4.0).abs() < 0.08, "variance {var}");
        let u: Vec<f32> = seeded_uniform(8, 2.0, 4.0, n).unwrap().to_vec1().unwrap();
        let mu = u.iter().map(|&x| f64::from(x)).sum::<f64>() / n as f64;
        assert!((mu - 3.0).abs() < 0.01, "uniform mean {mu}");
        // An odd count takes half of the last pair.
        assert_eq!(seeded_normal(1, 0.0, 1.0, 7).unwrap().dims(), &[7]);
    }

    #[test]
    fn bad_ranges_are_errors() {
        assert!(seeded_uniform(0, 1.0, 1.0, 3).is_err());
        assert!(seeded_uniform(0, f32::NAN, 1.0, 3).is_err());
        assert!(seeded_normal(0, 0.0, -1.0, 3).is_err());
        assert!(seeded_normal(0, f32::INFINITY, 1.0, 3).is_err());
    }
}
