#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use crate::ops::gradcheck::check_gradient;
use candle_core::{Device, Var};

use crate::testutil::max_abs;

fn params(c: usize) -> (Tensor, Tensor) {
    (
        crate::ops::seeded_normal(1, 1f32, 0.3, c).unwrap(),
        crate::ops::seeded_normal(2, 0f32, 0.2, c).unwrap(),
    )
}

#[test]
fn values_match_the_formula() {
    let dev = Device::Cpu;
    let x = Tensor::new(&[[1f32, 2., 3., 4.], [-2., 0., 0., 6.]], &dev).unwrap();
    let w = Tensor::new(&[1f32, 2., 0.5, -1.], &dev).unwrap();
    let b = Tensor::new(&[0f32, 0.1, 0., 1.], &dev).unwrap();
    let y: Vec<Vec<f32>> = layer_norm(&x, &w, &b, 1e-5).unwrap().to_vec2().unwrap();
    // Row 0: mean 2.5, biased variance 1.25; row 1: mean 1, variance 9.
    let (s0, s1) = ((1.25f32 + 1e-5).sqrt(), (9f32 + 1e-5).sqrt());
    let want = [
        [
            -1.5 / s0,
            2. * -0.5 / s0 + 0.1,
            0.5 * 0.5 / s0,
            -1.5 / s0 + 1.,
        ],
        [-3. / s1, -2. / s1 + 0.1, -0.5 / s1, -5. / s1 + 1.],
    ];
    for (r, wr) in y.iter().zip(want) {
        for (v, e) in r.iter().zip(wr) {
            assert!((v - e).abs() < 1e-6, "{v} vs {e}");
        }
    }
}

#[test]
fn fused_matches_composed_and_channel_last() {
    let (w, b) = params(7);
    let x = crate::ops::seeded_normal(3, 0.5f32, 2., (3, 5, 7)).unwrap();
    let fused = layer_norm(&x, &w, &b, 1e-5).unwrap();
    let composed = layer_norm_composed(&x, &w, &b, 1e-5, 2).unwrap();
    assert!(max_abs(&fused, &composed) < 1e-5);
    // Channel-first equals permute → last-dim norm → permute back.
    let x4 = crate::ops::seeded_normal(4, 0f32, 1.5, (2, 7, 3, 5)).unwrap();
    let cf = layer_norm2d(&x4, &w, &b, 1e-6).unwrap();
    let cl = layer_norm(&x4.permute((0, 2, 3, 1)).unwrap(), &w, &b, 1e-6)
        .unwrap()
        .permute((0, 3, 1, 2))
        .unwrap();
    assert!(max_abs(&cf, &cl) < 1e-5);
    assert!(layer_norm(&x, &w.narrow(0, 0, 6).unwrap(), &b, 1e-5).is_err());
    assert!(layer_norm2d(&x4, &w, &b.narrow(0, 0, 3).unwrap(), 1e-5).is_err());
}

#[test]
fn gradients_match_finite_differences() {
    let (w, b) = params(6);
    let x = crate::ops::seeded_normal(5, 0f32, 1., (4, 6)).unwrap();
    let x4 = crate::ops::seeded_normal(6, 0f32, 1., (2, 6, 3, 4)).unwrap();
    type Norm = fn(&Tensor, &Tensor, &Tensor, f64) -> Result<Tensor>;
    for (f, x) in [(layer_norm as Norm, &x), (layer_norm2d as Norm, &x4)] {
        let (wc, bc, xc) = (w.clone(), b.clone(), x.clone());
        check_gradient(|t| f(t, &wc, &bc, 1e-5), x, 1e-2, 5e-3).unwrap();
        check_gradient(|t| f(&xc, t, &bc, 1e-5), &w, 1e-2, 5e-3).unwrap();
        check_gradient(|t| f(&xc, &wc, t, 1e-5), &b, 1e-2, 5e-3).unwrap();
    }
}

#[test]
fn fused_backward_matches_composed_at_network_size() {
    for cf in [false, true] {
        let shape: &[usize] = if cf {
            &[2, 96, 16, 16]
        } else {
            &[2, 16, 16, 96]
        };
        let x = crate::ops::random::normal_var(7, 0.3f32, 1.5, shape);
        let (w0, b0) = params(96);
        let w = Var::from_tensor(&w0).unwrap();
        let b = Var::from_tensor(&b0).unwrap();
        let r = crate::ops::seeded_normal(8, 0f32, 1., shape).unwrap();
        let run = |fused: bool| {
            let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
            let y = match (fused, cf) {
                (true, false) => layer_norm(xt, wt, bt, 1e-5).unwrap(),
                (true, true) => layer_norm2d(xt, wt, bt, 1e-5).unwrap(),
                (false, _) => {
                    layer_norm_composed(xt, wt, bt, 1e-5, if cf { 1 } else { 3 }).unwrap()
                }
            };
            let g = (y * &r).unwrap().sum_all().unwrap().backward().unwrap();
            [xt, wt, bt].map(|v| g.get(v).unwrap().clone())
        };
        for (p, q) in run(true).iter().zip(run(false).iter()) {
            let scale: f32 = q
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .max(0)
                .unwrap()
                .to_scalar()
                .unwrap();
            let d = max_abs(p, q);
            assert!(d <= 1e-4 * scale.max(1.0), "|Δ| {d} scale {scale}");
        }
    }
}

/// Documents why this op exists: candle-nn's fused layer norm, RMS norm and last-dim softmax
/// return no gradient at all for their inputs.
#[test]
fn candle_fused_ops_detach() {
    let x = crate::ops::random::normal_var(9, 0f32, 1., (2, 8));
    let (w, b) = params(8);
    let ln = candle_nn::ops::layer_norm(x.as_tensor(), &w, &b, 1e-5).unwrap();
    let rms = candle_nn::ops::rms_norm(x.as_tensor(), &w, 1e-5).unwrap();
    let sm = candle_nn::ops::softmax_last_dim(x.as_tensor()).unwrap();
    for y in [ln, rms, sm] {
        let g = (y * &b.unsqueeze(0).unwrap().broadcast_as((2, 8)).unwrap())
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        assert!(g.get(x.as_tensor()).is_none());
    }
    let ours = layer_norm(x.as_tensor(), &w, &b, 1e-5).unwrap();
    let g = (ours * &b.unsqueeze(0).unwrap().broadcast_as((2, 8)).unwrap())
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    assert!(g.get(x.as_tensor()).is_some());
}

/// Forward + backward time, fused vs composed, at a VMamba stage-0 size
/// (`cargo test -p xpoint-core --lib layer_norm_timing -- --ignored --nocapture`).
#[test]
#[ignore = "timing, run by hand"]
fn layer_norm_timing() {
    for cf in [false, true] {
        let shape: &[usize] = if cf {
            &[2, 96, 64, 64]
        } else {
            &[2, 64, 64, 96]
        };
        let x = crate::ops::random::normal_var(10, 0f32, 1., shape);
        let (w0, b0) = params(96);
        let (w, b) = (
            Var::from_tensor(&w0).unwrap(),
            Var::from_tensor(&b0).unwrap(),
        );
        let r = crate::ops::seeded_normal(11, 0f32, 1., shape).unwrap();
        for fused in [true, false] {
            let run = || {
                let (xt, wt, bt) = (x.as_tensor(), w.as_tensor(), b.as_tensor());
                let y = match (fused, cf) {
                    (true, false) => layer_norm(xt, wt, bt, 1e-5).unwrap(),
                    (true, true) => layer_norm2d(xt, wt, bt, 1e-5).unwrap(),
                    (false, _) => {
                        layer_norm_composed(xt, wt, bt, 1e-5, if cf { 1 } else { 3 }).unwrap()
                    }
                };
                (y * &r).unwrap().sum_all().unwrap().backward().unwrap()
            };
            run();
            let t = std::time::Instant::now();
            for _ in 0..10 {
                run();
            }
            eprintln!(
                "layer norm {shape:?} channels_first={cf} fused={fused}: {:.2} ms fwd+bwd",
                t.elapsed().as_secs_f64() * 100.0
            );
        }
    }
}
