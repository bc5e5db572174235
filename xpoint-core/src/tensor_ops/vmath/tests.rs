#![allow(clippy::unwrap_used)]
use super::*;
use candle_core::cpu::erf::erfc_f64;

/// Distance in representable f32 values (finite, same sign).
fn ulps(a: f32, b: f32) -> u32 {
    (a.to_bits() as i64 - b.to_bits() as i64).unsigned_abs() as u32
}

/// A compiled variant's name, `exp` and GELU.
type Variant = (&'static str, fn(&mut [f32]), fn(&mut [f32]));

/// Both compiled variants of a slice body, where the CPU has the second.
fn variants() -> Vec<Variant> {
    let mut v: Vec<Variant> = vec![("baseline", exp_body::<false>, gelu_body::<false>)];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        // SAFETY (of the calls below): the CPU has the features.
        v.push((
            "avx2+fma",
            |x| unsafe { exp_fma(x) },
            |x| unsafe { gelu_fma(x) },
        ));
    }
    v
}

fn sweep(lo: f32, hi: f32, n: usize) -> Vec<f32> {
    (0..=n)
        .map(|i| lo + (hi - lo) * i as f32 / n as f32)
        .collect()
}

#[test]
fn exp_is_within_two_ulp_over_the_whole_range() {
    let xs = sweep(-103.9, 88.72, 400_000);
    for (name, exp, _) in variants() {
        let mut y = xs.clone();
        exp(&mut y);
        for (&x, &v) in xs.iter().zip(&y) {
            let want = (x as f64).exp() as f32;
            assert!(ulps(v, want) <= 2, "{name}: exp({x}) = {v}, want {want}");
        }
    }
}

#[test]
fn exp_handles_the_ends_and_nan() {
    let xs = [
        f32::NEG_INFINITY,
        -1e30,
        -104.5,
        0.0,
        -0.0,
        88.8,
        1e30,
        f32::INFINITY,
    ];
    let want = [
        0.0,
        0.0,
        0.0,
        1.0,
        1.0,
        f32::INFINITY,
        f32::INFINITY,
        f32::INFINITY,
    ];
    for (name, exp, _) in variants() {
        let mut y = xs.to_vec();
        exp(&mut y);
        assert_eq!(y, want, "{name}");
        let mut nan = [f32::NAN, 1.0];
        exp(&mut nan);
        assert!(
            nan[0].is_nan() && nan[1] == std::f32::consts::E,
            "{name}: {nan:?}"
        );
    }
    // The smallest results are subnormal, not flushed.
    let mut y = [-100.0f32];
    exp_run(&mut y);
    assert!(y[0] > 0.0 && y[0] < f32::MIN_POSITIVE);
}

#[test]
fn exp_shifted_sum_returns_the_softmax_denominator() {
    let mut x: Vec<f32> = (0..37).map(|i| (i as f32 * 0.37).sin() * 5.0).collect();
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let want: Vec<f64> = x.iter().map(|&v| ((v - max) as f64).exp()).collect();
    let sum = exp_shifted_sum(&mut x, max);
    for (v, w) in x.iter().zip(&want) {
        assert!((*v as f64 - w).abs() < 1e-7 * w.max(1e-30), "{v} vs {w}");
    }
    assert!((sum as f64 - want.iter().sum::<f64>()).abs() < 1e-5);
}

fn normal_cdf_f64(x: f64) -> f64 {
    0.5 * erfc_f64(-x / std::f64::consts::SQRT_2)
}

#[test]
fn gelu_matches_the_exact_formula_in_both_tails() {
    let xs = sweep(-13.0, 13.0, 200_001);
    for (name, _, gelu) in variants() {
        let mut y = xs.clone();
        gelu(&mut y);
        for (&x, &v) in xs.iter().zip(&y) {
            let cdf = normal_cdf_f64(x as f64);
            let want = x as f64 * cdf;
            // Absolute accuracy of Φ everywhere, relative accuracy in the lower tail.
            let tol = (x as f64).abs() * (3e-7 + 2e-6 * cdf) + 1e-38;
            assert!(
                (v as f64 - want).abs() <= tol,
                "{name}: gelu({x}) = {v}, want {want}"
            );
        }
    }
    let mut y = [f32::NEG_INFINITY, f32::INFINITY, f32::NAN];
    gelu_in_place(&mut y);
    assert!(y[0].is_nan() || y[0] == 0.0, "{y:?}");
    assert_eq!(y[1], f32::INFINITY);
    assert!(y[2].is_nan());
}

#[test]
fn gelu_backward_matches_the_derivative() {
    // Both tails, and the points where Φ = GELU(x)/x loses its digits.
    let mut xs = sweep(-15.0, 15.0, 50_000);
    xs.extend([0.0, -0.0, 1e-30, -1e-25, 1e-10, f32::MIN_POSITIVE]);
    let mut y = xs.clone();
    gelu_in_place(&mut y);
    let mut g = vec![1.5f32; xs.len()];
    gelu_backward_in_place(&xs, &y, &mut g);
    for (&x, &v) in xs.iter().zip(&g) {
        let x = x as f64;
        let pdf = (-0.5 * x * x).exp() / (2.0 * std::f64::consts::PI).sqrt();
        let want = 1.5 * (normal_cdf_f64(x) + x * pdf);
        assert!(
            (v as f64 - want).abs() < 2e-6,
            "gelu'({x}) = {v}, want {want}"
        );
    }
}
