#![allow(clippy::unwrap_used)]
use super::*;
use libm::erfc as erfc_f64;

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

/// A slice body in place.
type Body = fn(&mut [f32]);

/// Both compiled variants of a slice body (the second where the CPU has it).
fn both(base: Body, fma: Body) -> Vec<(&'static str, Body)> {
    let mut v = vec![("baseline", base)];
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
        v.push(("avx2+fma", fma));
    }
    v
}

fn softplus_f64(x: f64) -> f64 {
    if x > 20.0 {
        x
    } else {
        x.max(0.0) + (-x.abs()).exp().ln_1p()
    }
}

#[test]
fn softplus_is_within_three_ulp_and_exact_above_the_threshold() {
    // SAFETY (of the wrapped call): `both` offers it only where the CPU has the features.
    let fma: Body = |x| unsafe { softplus_fma(x) };
    // Through the subnormal tail, both branches of `1 + z = 2ᵉ·m`, and past the threshold.
    let mut xs = sweep(-110.0, 30.0, 400_000);
    xs.extend(sweep(-1.0, 0.0, 100_000));
    xs.extend([-0.881_373_6, -0.881_373_5, 20.0, 20.000_002, 1e-30, -1e-30]);
    for (name, softplus) in both(softplus_body::<false>, fma) {
        let mut y = xs.clone();
        softplus(&mut y);
        let mut worst = 0;
        for (&x, &v) in xs.iter().zip(&y) {
            let want = softplus_f64(x as f64) as f32;
            if want >= f32::MIN_POSITIVE {
                worst = worst.max(ulps(v, want));
                assert!(
                    ulps(v, want) <= 3,
                    "{name}: softplus({x}) = {v}, want {want}"
                );
            } else {
                assert!(
                    (v - want).abs() <= 2.0 * f32::from_bits(1),
                    "{name}: softplus({x}) = {v}"
                );
            }
            if x > 20.0 {
                assert_eq!(v, x, "{name}: the identity above the threshold");
            }
        }
        eprintln!("{name}: softplus within {worst} ulp");
        let mut ends = [f32::NEG_INFINITY, f32::INFINITY, f32::NAN, 0.0];
        softplus(&mut ends);
        assert_eq!(ends[..2], [0.0, f32::INFINITY], "{name}");
        assert!(ends[2].is_nan(), "{name}: {ends:?}");
        assert_eq!(ends[3], std::f32::consts::LN_2, "{name}");
    }
}

#[test]
fn sigmoid_matches_the_logistic_function() {
    // SAFETY (of the wrapped call): `both` offers it only where the CPU has the features.
    let fma: Body = |x| unsafe { sigmoid_fma(x) };
    let xs = sweep(-120.0, 120.0, 200_000);
    for (name, sigmoid) in both(sigmoid_body::<false>, fma) {
        let mut y = xs.clone();
        sigmoid(&mut y);
        for (&x, &v) in xs.iter().zip(&y) {
            let want = 1.0 / (1.0 + (-(x as f64)).exp());
            // Three roundings after an exp within 2 ulp: relative, down to the subnormal
            // results, which may flush to 0.
            let tol = 4e-7 * want + f32::MIN_POSITIVE as f64;
            assert!(
                (v as f64 - want).abs() <= tol,
                "{name}: sigmoid({x}) = {v}, want {want}"
            );
        }
        let mut ends = [f32::NEG_INFINITY, f32::INFINITY, f32::NAN];
        sigmoid(&mut ends);
        assert_eq!(ends[..2], [0.0, 1.0], "{name}");
        assert!(ends[2].is_nan(), "{name}");
    }
    let mut e = [1.0f32, -2.5];
    exp_in_place(&mut e);
    assert_eq!(e[0], std::f32::consts::E);
    assert!(ulps(e[1], (-2.5f64).exp() as f32) <= 2);
}
