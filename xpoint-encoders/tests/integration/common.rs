//! Helpers shared by the encoder parity tests.
#![allow(clippy::unwrap_used)] // test helpers: a failure should stop the test

use std::collections::HashMap;
use std::path::Path;

use candle_core::{Device, Tensor};
use xpoint_core::testutil::max_abs;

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
