//! CPU speed of the XPoint CNN model (encoder + interest-point + descriptor heads) against the
//! PyTorch numbers of `../shared/fixtures/networks/README.md`:
//!
//! * `forward_512x640`: eval forward of 1×1×512×640 (PyTorch 2 threads: 0.54–0.62 s).
//! * `train_step_<B>x256`: one training step on a pair of B×1×256×256 batches (optical and
//!   thermal through the shared model, both detector losses and the descriptor loss, backward,
//!   Adam). `XPOINT_BENCH_BATCH` sets B (default 8; the README's loaded-machine PyTorch number
//!   is for 16).
//!
//! Run: `cargo bench -p xpoint-model --bench cnn_model`.

#![allow(clippy::unwrap_used)] // a benchmark: a failure should stop it loudly

use candle_core::{DType, Device, Tensor};
use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_core::BuildContext;
use xpoint_encoders as _;
use xpoint_model::{ModelConfig, XPointModel};
use xpoint_nn::{Adam, AdamConfig, Mode};

/// The CNN model of the parity tests: the `cnn` encoder with the default heads.
const CNN: &str = "
encoder: { type: cnn }
heads:
  interest_point: { type: cell65 }
  descriptor: { type: dense }
";

fn model() -> XPointModel {
    let cfg: ModelConfig = serde_yaml_ng::from_str(CNN).unwrap();
    XPointModel::build(&cfg, &BuildContext::default()).unwrap()
}

fn forward(c: &mut Criterion) {
    // As the `xpoint` binary runs (criterion calls every target, this one first).
    xpoint_kernels::threads::elementwise_ops_on_caller();
    let m = model();
    let x = Tensor::rand(0f32, 1., (1, 1, 512, 640), &Device::Cpu).unwrap();
    let mut g = c.benchmark_group("cnn_model");
    g.sample_size(10);
    g.bench_function("forward_512x640", |b| {
        b.iter(|| {
            let f = m.encoder().forward_t(&x, Mode::Eval).unwrap();
            let p = m
                .interest_point()
                .probabilities(&m.interest_point().forward_t(&f, Mode::Eval).unwrap())
                .unwrap();
            let d = m.descriptor().forward_t(&f, Mode::Eval).unwrap();
            (p, d)
        })
    });
    g.finish();
}

fn train_step(c: &mut Criterion) {
    // As `xpoint train` runs: freed tensors are reused without fresh page faults.
    xpoint_kernels::memory::reuse_freed_memory();
    let b: usize = std::env::var("XPOINT_BENCH_BATCH")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(8);
    let m = model();
    let dev = Device::Cpu;
    let opt_vars = m
        .store()
        .trainable()
        .unwrap()
        .into_iter()
        .map(|(_, v)| v)
        .collect();
    let mut opt = Adam::new(
        opt_vars,
        AdamConfig {
            lr: 1e-4,
            ..Default::default()
        },
    )
    .unwrap();
    let img = |s: f64| (Tensor::rand(0f32, 1., (b, 1, 256, 256), &dev).unwrap() * s).unwrap();
    let (xo, xt) = (img(1.0), img(0.9));
    let labels = Tensor::rand(0f32, 1., (b, 256, 256), &dev)
        .unwrap()
        .ge(0.995)
        .unwrap()
        .to_dtype(DType::F32)
        .unwrap();
    let valid = Tensor::ones((b, 256, 256), DType::F32, &dev).unwrap();
    let eye = Tensor::eye(3, DType::F32, &dev)
        .unwrap()
        .unsqueeze(0)
        .unwrap()
        .repeat((b, 1, 1))
        .unwrap();
    let mut g = c.benchmark_group("cnn_model");
    g.sample_size(10);
    g.bench_function(format!("train_step_{b}x256"), |bench| {
        bench.iter(|| {
            let fo = m.encoder().forward_t(&xo, Mode::train(0)).unwrap();
            let ft = m.encoder().forward_t(&xt, Mode::train(0)).unwrap();
            let (lo, lt) = (
                m.interest_point().forward_t(&fo, Mode::train(0)).unwrap(),
                m.interest_point().forward_t(&ft, Mode::train(0)).unwrap(),
            );
            let (d_o, d_t) = (
                m.descriptor().forward_t(&fo, Mode::train(0)).unwrap(),
                m.descriptor().forward_t(&ft, Mode::train(0)).unwrap(),
            );
            let loss = (m
                .interest_point()
                .loss(&lo, &labels, &valid, Mode::train(1))
                .unwrap()
                + m.interest_point()
                    .loss(&lt, &labels, &valid, Mode::train(2))
                    .unwrap())
            .unwrap();
            let desc = m
                .descriptor()
                .loss(&d_o, &d_t, &eye, &eye, &valid, &valid)
                .unwrap();
            let loss = (loss + desc.total).unwrap();
            opt.step(&loss.backward().unwrap()).unwrap();
        })
    });
    g.finish();
}

criterion_group!(benches, forward, train_step);
criterion_main!(benches);
