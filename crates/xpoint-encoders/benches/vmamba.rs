//! CPU speed of the VMamba encoder (default sizes: EMBED_DIM 96, depths 2-2-2-2). The baseline
//! is the reference's pure-PyTorch path, timed on the same machine by
//! `python xpoint-encoders/benches/reference_vmamba.py time` (same cases, 2 threads; the
//! fixture README's figures, 0.55–0.69 s for the 256² forward, come from another machine):
//!
//! * `forward_256x256`, `forward_512x640`: eval forward of one 3-channel image;
//! * `forward_backward_4x256x256`: train-mode forward of 4×3×256×256, a scalar loss, backward.
//!
//! Run: `cargo bench -p xpoint-encoders --bench vmamba -- --warm-up-time 1 --measurement-time 5`.

#![allow(clippy::unwrap_used)] // a benchmark: a failure should stop it loudly

use candle_core::{Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_encoders::{VmambaEncoder, VmambaEncoderConfig};
use xpoint_nn::traits::Encoder;
use xpoint_nn::Mode;
use xpoint_nn::ParamStore;

fn encoder() -> VmambaEncoder {
    let store = ParamStore::new(0);
    VmambaEncoder::new(&VmambaEncoderConfig::default(), &store, "encoder").unwrap()
}

fn forward(c: &mut Criterion) {
    // As the `xpoint` binary runs (criterion calls every target, this one first).
    xpoint_kernels::threads::elementwise_ops_on_caller();
    let enc = encoder();
    let mut g = c.benchmark_group("vmamba");
    g.sample_size(10);
    for (h, w) in [(256, 256), (512, 640)] {
        let x = Tensor::rand(0f32, 1., (1, 3, h, w), &Device::Cpu).unwrap();
        g.bench_function(format!("forward_{h}x{w}"), |b| {
            b.iter(|| enc.forward_t(&x, Mode::Eval).unwrap())
        });
    }
    g.finish();
}

fn forward_backward(c: &mut Criterion) {
    // As `xpoint train` runs: freed tensors are reused without fresh page faults.
    xpoint_kernels::memory::reuse_freed_memory();
    let enc = encoder();
    let x = Tensor::rand(0f32, 1., (4, 3, 256, 256), &Device::Cpu).unwrap();
    let mut g = c.benchmark_group("vmamba");
    g.sample_size(10);
    g.bench_function("forward_backward_4x256x256", |b| {
        b.iter(|| {
            let y = enc.forward_t(&x, Mode::train(0)).unwrap();
            y.sqr().unwrap().mean_all().unwrap().backward().unwrap()
        })
    });
    g.finish();
}

criterion_group!(benches, forward, forward_backward);
criterion_main!(benches);
