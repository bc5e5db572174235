//! SwinV2-T encoder (arXiv 2111.09883) timings: forward at 1×3×256×256 and 1×3×512×640, and
//! forward + backward at 4×3×256×256; Swin-T (arXiv 2103.14030) forward at 1×3×224×224. The
//! PyTorch figures to compare with come from `benches/reference_timings.py` (timm), run on the
//! same machine.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_encoders::{SwinEncoder, SwinEncoderConfig, SwinV2EncoderConfig};
use xpoint_nn::traits::Encoder;
use xpoint_nn::Mode;
use xpoint_nn::ParamStore;

/// SwinV2-T as configured by default (stochastic depth 0.2, as the reference trains), or with
/// `drop_path_rate` instead.
fn encoder(drop_path_rate: Option<f64>) -> SwinEncoder {
    let store = ParamStore::new(0);
    let mut cfg = SwinV2EncoderConfig::default();
    if let Some(p) = drop_path_rate {
        cfg.drop_path_rate = p;
    }
    SwinEncoder::new(&cfg.spec(), &store.scope("encoder"), store.clone()).unwrap()
}

fn bench(c: &mut Criterion) {
    // As the `xpoint` binary runs (criterion calls every target, this one first).
    xpoint_kernels::threads::elementwise_ops_on_caller();
    let enc = encoder(None);
    let mut g = c.benchmark_group("swin_v2_t");
    g.sample_size(10);
    for (h, w) in [(256, 256), (512, 640)] {
        let x = Tensor::rand(0f32, 1., (1, 3, h, w), &Device::Cpu).unwrap();
        g.bench_function(format!("forward_1x3x{h}x{w}"), |b| {
            b.iter(|| enc.forward_t(&x, Mode::Eval).unwrap())
        });
    }
    let x = Tensor::rand(0f32, 1., (4, 3, 256, 256), &Device::Cpu).unwrap();
    // As `xpoint train` runs: freed tensors are reused without fresh page faults.
    xpoint_kernels::memory::reuse_freed_memory();
    let no_drop = encoder(Some(0.0));
    for (name, enc) in [
        ("forward_backward_4x3x256x256", &enc),
        ("forward_backward_4x3x256x256_no_drop_path", &no_drop),
    ] {
        g.bench_function(name, |b| {
            b.iter(|| {
                let y = enc.forward_t(&x, Mode::train(0)).unwrap();
                y.sqr().unwrap().mean_all().unwrap().backward().unwrap()
            })
        });
    }
    g.finish();
    let store = ParamStore::new(0);
    let spec = SwinEncoderConfig::default().spec();
    let v1 = SwinEncoder::new(&spec, &store.scope("encoder"), store.clone()).unwrap();
    let x = Tensor::rand(0f32, 1., (1, 3, 224, 224), &Device::Cpu).unwrap();
    let mut g = c.benchmark_group("swin_t");
    g.sample_size(10);
    g.bench_function("forward_1x3x224x224", |b| {
        b.iter(|| v1.forward_t(&x, Mode::Eval).unwrap())
    });
    g.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
