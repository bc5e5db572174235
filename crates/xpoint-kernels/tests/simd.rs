//! The vector and scalar paths of the kernels agree: each kernel runs with vectors on and
//! off (`xpoint_kernels::simd::set_enabled`) on the same inputs. A process of its own, since
//! the switch is process-wide; the tests here take turns.
#![allow(clippy::unwrap_used)]

use std::sync::Mutex;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xpoint_kernels::layer_norm::{last_backward, last_forward};
use xpoint_kernels::{
    exp_in_place, gelu_backward_in_place, gelu_in_place, layer_norm_rows, matmul_small,
    sigmoid_in_place, simd, softplus_in_place,
};

static SWITCH: Mutex<()> = Mutex::new(());

/// `f` with vectors off, then on.
fn both<T>(f: impl Fn() -> T) -> (T, T) {
    let _turn = SWITCH.lock().unwrap_or_else(|e| e.into_inner());
    simd::set_enabled(false);
    let scalar = f();
    simd::set_enabled(true);
    (scalar, f())
}

fn values(n: usize, seed: u64, lo: f32, hi: f32) -> Vec<f32> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn assert_close(a: &[f32], b: &[f32], tol: f32, what: &str) {
    assert_eq!(a.len(), b.len(), "{what}");
    let worst = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs() / (1.0 + x.abs().max(y.abs())))
        .fold(0f32, f32::max);
    assert!(
        worst <= tol,
        "{what}: scalar and vector differ by {worst:e} (relative)"
    );
}

#[test]
fn the_switch_turns_every_feature_off() {
    let _turn = SWITCH.lock().unwrap_or_else(|e| e.into_inner());
    simd::set_enabled(false);
    assert!(!simd::enabled());
    assert!(!simd::avx2() && !simd::avx2_fma() && !simd::avx512f() && !simd::avx512bw());
    simd::set_enabled(true);
    assert!(simd::enabled());
}

#[test]
fn layer_norm_rows_agree() {
    let (rows, c) = (37, 96);
    let x = values(rows * c, 1, -3.0, 3.0);
    let w = values(c, 2, 0.5, 1.5);
    let b = values(c, 3, -0.2, 0.2);
    let res = values(rows * c, 4, -1.0, 1.0);
    let g = values(rows * c, 5, -1.0, 1.0);
    let (s, v) = both(|| last_forward(&x, &w, &b, c, 1e-5));
    assert_close(&s, &v, 1e-5, "layer norm forward");
    let (s, v) = both(|| layer_norm_rows(x.clone(), Some(&res), &w, &b, 1e-5).unwrap());
    assert_close(&s, &v, 1e-5, "layer norm with residual");
    let (s, v) = both(|| last_backward(&x, &w, &g, c, 1e-5));
    assert_close(&s.0, &v.0, 1e-5, "layer norm input gradient");
    assert_close(&s.1, &v.1, 1e-4, "layer norm weight gradient");
    assert_close(&s.2, &v.2, 1e-4, "layer norm bias gradient");
}

#[test]
fn small_products_agree() {
    let (m, n, k) = (13, 17, 29);
    let a = values(m * k, 6, -1.0, 1.0);
    let b = values(k * n, 7, -1.0, 1.0);
    let (s, v) = both(|| {
        let mut out = vec![0f32; m * n];
        matmul_small(&mut out, &a, &b, (m, n, k)).unwrap();
        out
    });
    assert_close(&s, &v, 1e-5, "small matmul");
}

#[test]
fn pointwise_maths_agree() {
    let x = values(1003, 8, -20.0, 20.0);
    for (name, f) in [
        ("exp", exp_in_place as fn(&mut [f32])),
        ("gelu", gelu_in_place),
        ("softplus", softplus_in_place),
        ("sigmoid", sigmoid_in_place),
    ] {
        let run = || {
            let mut y = x.clone();
            f(&mut y);
            y
        };
        let (s, v) = both(run);
        assert_close(&s, &v, 1e-5, name);
    }
    let g = values(1003, 9, -1.0, 1.0);
    let (s, v) = both(|| {
        let mut y = x.clone();
        gelu_in_place(&mut y);
        let mut d = g.clone();
        gelu_backward_in_place(&x, &y, &mut d);
        d
    });
    assert_close(&s, &v, 1e-5, "gelu backward");
}
