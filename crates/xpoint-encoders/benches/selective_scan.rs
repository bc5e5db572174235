//! Selective scan (Mamba, arXiv 2312.00752, as in VMamba's SS2D, arXiv 2401.10166) at
//! VMamba-T-like sizes: B 1, K 4, D 192, N 1, L 64·64 (the custom kernels), and the plain
//! tensor-op reference (a loop over L) for the ratio; forward and forward + backward.
//! The reference's backward is quadratic in L (every per-token `narrow` back-propagates a
//! full-length zero-padded gradient), about a minute per iteration at L 4096, so its
//! forward + backward runs at L 32·32 only.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use candle_core::{Device, Tensor, Var};
use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_encoders::vmamba::scan::{selective_scan, selective_scan_reference};

type Scan = fn(
    &Tensor,
    &Tensor,
    &Tensor,
    &Tensor,
    &Tensor,
    &Tensor,
    &Tensor,
    bool,
) -> xpoint_core::Result<Tensor>;

/// The seven inputs (as variables, so the backward computes all seven gradients).
fn inputs(batch: usize, k: usize, d: usize, n: usize, l: usize) -> Vec<Var> {
    let dev = Device::Cpu;
    let kd = k * d;
    let r = |s: f32, shape: &[usize]| Tensor::randn(0f32, s, shape, &dev).unwrap();
    [
        r(1.0, &[batch, kd, l]),
        r(0.5, &[batch, kd, l]),
        r(0.5, &[kd, n]).exp().unwrap().neg().unwrap(),
        r(1.0, &[batch, k, n, l]),
        r(1.0, &[batch, k, n, l]),
        r(1.0, &[kd]),
        (r(0.5, &[kd]) - 2.0).unwrap(),
    ]
    .iter()
    .map(|t| Var::from_tensor(t).unwrap())
    .collect()
}

fn forward(scan: Scan, v: &[Var]) -> Tensor {
    let t: Vec<&Tensor> = v.iter().map(|v| v.as_tensor()).collect();
    scan(t[0], t[1], t[2], t[3], t[4], t[5], t[6], true).unwrap()
}

fn bench(c: &mut Criterion) {
    let (batch, k, d, n) = (1, 4, 192, 1);
    let mut group = c.benchmark_group("selective_scan");
    group
        .sample_size(10)
        .warm_up_time(Duration::from_secs(1))
        .measurement_time(Duration::from_secs(3));
    for side in [64usize, 32] {
        let l = side * side;
        let v = inputs(batch, k, d, n, l);
        let w = Tensor::randn(0f32, 1., (batch, k * d, l), &Device::Cpu).unwrap();
        for (name, scan) in [
            ("kernel", selective_scan as Scan),
            ("reference", selective_scan_reference as Scan),
        ] {
            group.bench_function(format!("{name}_fwd_L{l}"), |b| {
                b.iter(|| forward(scan, std::hint::black_box(&v)))
            });
            if name == "reference" && l > 1024 {
                continue;
            }
            group.bench_function(format!("{name}_fwd_bwd_L{l}"), |b| {
                b.iter(|| {
                    let y = forward(scan, std::hint::black_box(&v));
                    (y * &w).unwrap().sum_all().unwrap().backward().unwrap()
                })
            });
        }
    }
    group.finish();
}

criterion_group!(benches, bench);
criterion_main!(benches);
