//! Benchmarks of the hot paths: MNN on 2000 × 2000 216-D unit descriptors, and MAGSAC++ (with
//! RANSAC for reference) on the `N1000_s0.5_o0.5` fixture with OpenCV's settings (threshold 2,
//! confidence 0.999; OpenCV 5.1 USAC_MAGSAC: 0.79 ms median on the reference machine).

// A benchmark's setup has nobody to report an error to: failing loudly is the right outcome.
#![allow(clippy::unwrap_used)]

use std::hint::black_box;
use std::path::Path;

use criterion::{criterion_group, criterion_main, Criterion};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Descriptors, Features, Keypoint, Matcher, Point, Rejector};
use xpoint_matchers::mnn::{MnnConfig, MnnMatcher};
use xpoint_matchers::ransac::{MagsacConfig, MagsacRejector, RansacConfig, RansacRejector};

fn unit_features(rng: &mut ChaCha8Rng, n: usize, dim: usize) -> Features {
    let mut data: Vec<f32> = (0..n * dim)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    for row in data.chunks_exact_mut(dim) {
        let norm = row.iter().map(|v| v * v).sum::<f32>().sqrt();
        row.iter_mut().for_each(|v| *v /= norm);
    }
    let kps = (0..n).map(|i| Keypoint::new(i as f32, 0.0, 1.0)).collect();
    Features::new(kps, Some(Descriptors::new(dim, data).unwrap())).unwrap()
}

fn points(path: &Path) -> Vec<Point> {
    let v = xpoint_core::testutil::read_npy(path).data;
    v.chunks(2).map(|c| Point::new(c[0], c[1])).collect()
}

fn bench_mnn(c: &mut Criterion) {
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let a = unit_features(&mut rng, 2000, 216);
    let b = unit_features(&mut rng, 2000, 216);
    let m = MnnMatcher::new(MnnConfig::default()).unwrap();
    c.bench_function("mnn_2000x2000_d216", |bench| {
        bench.iter(|| m.match_features(black_box(&a), black_box(&b)).unwrap())
    });
}

fn bench_rejectors(c: &mut Criterion) {
    let dir = xpoint_core::testutil::project_fixtures()
        .join("magsac")
        .join("N1000_s0.5_o0.5");
    let src = points(&dir.join("src.npy"));
    let dst = points(&dir.join("dst.npy"));
    let magsac = MagsacRejector::new(MagsacConfig {
        threshold: 2.0,
        confidence: 0.999,
        ..MagsacConfig::default()
    })
    .unwrap();
    let ransac = RansacRejector::new(RansacConfig {
        threshold: 2.0,
        confidence: 0.999,
        ..RansacConfig::default()
    })
    .unwrap();
    c.bench_function("magsac_N1000_s0.5_o0.5", |bench| {
        bench.iter(|| magsac.estimate(black_box(&src), black_box(&dst)).unwrap())
    });
    c.bench_function("ransac_N1000_s0.5_o0.5", |bench| {
        bench.iter(|| ransac.estimate(black_box(&src), black_box(&dst)).unwrap())
    });
}

criterion_group!(benches, bench_mnn, bench_rejectors);
criterion_main!(benches);
