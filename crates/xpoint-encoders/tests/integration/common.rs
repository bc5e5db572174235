//! Helpers shared by the encoder parity tests.
#![allow(clippy::unwrap_used)] // test helpers: a failure should stop the test

use std::collections::HashMap;
use std::path::Path;
use xpoint_nn::Mode;

use candle_core::{Device, Tensor};
use xpoint_nn::testutil::max_abs;
use xpoint_nn::traits::Encoder;
use xpoint_nn::ParamStore;

/// Every tensor of a safetensors file.
pub fn load(path: &Path) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap()
}

/// Max |a − b| and max |a − b| / max |b|.
pub fn errors(a: &Tensor, b: &Tensor) -> (f32, f32) {
    let d = max_abs(a, b);
    let m: f32 = b.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
    (d, d / m.max(1e-12))
}

/// Two train-mode forwards and backwards of `enc` on `x` (loss Σ y²): each step's output and
/// the gradient of every trainable variable of `store`, as plain vectors.
pub fn training_steps(enc: &dyn Encoder, store: &ParamStore, x: &Tensor) -> Vec<Vec<f32>> {
    let mut out = Vec::new();
    for step in 0..2 {
        let y = enc.forward_t(x, Mode::train(step)).unwrap();
        let grads = y.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        out.push(y.flatten_all().unwrap().to_vec1::<f32>().unwrap());
        for (_, var) in store.trainable().unwrap() {
            let g = grads.get(var.as_tensor()).map(|g| g.flatten_all().unwrap());
            out.push(g.map(|g| g.to_vec1::<f32>().unwrap()).unwrap_or_default());
        }
    }
    out
}

/// Runs `run` twice and asserts that both give the same values, bit for bit.
pub fn assert_repeats_bit_for_bit(run: impl Fn() -> Vec<Vec<f32>>) {
    let (a, b) = (run(), run());
    assert_eq!(a.len(), b.len());
    for (i, (a, b)) in a.iter().zip(&b).enumerate() {
        let same = a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        assert!(same, "tensor {i} differs between two runs from one seed");
    }
}
