//! RIFT2 detect + describe (fidelity §3.2) on a 500×500 and the 640×512 thermal sample.
//! Reference: about 3 s per 512×640 image on 2 cores (fixture README).
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_core::{Detector, Image};
use xpoint_detectors::rift2::phase_congruency::build_filter_bank;
use xpoint_detectors::rift2::{compute_maps, Rift2Config, Rift2Detector};

fn bench(c: &mut Criterion) {
    // Prints why and skips when the shared data folder is absent.
    let Some(dir) = xpoint_core::testutil::shared_dir("rift2 bench") else {
        return;
    };
    let Ok(det) = Rift2Detector::new(Rift2Config::default()) else {
        eprintln!("rift2 bench: the default config was rejected");
        return;
    };
    for (name, file) in [
        ("rift2_500x500_day_night", "day-night/pair1.jpg"),
        ("rift2_640x512_thermal", "thermal-optical-mp/pair1.png"),
    ] {
        let img = match Image::load(dir.join("data/samples").join(file)) {
            Ok(img) => img,
            Err(e) => {
                eprintln!("skipping {name}: {e}");
                continue;
            }
        };
        c.bench_function(name, |b| {
            b.iter(|| det.detect(std::hint::black_box(&img)).map(|f| f.len()))
        });
        // The one-off cost of a new image size: the log-Gabor filter bank, built uncached.
        let params = det.config().pc_params();
        let (w, h) = (img.width(), img.height());
        c.bench_function(&format!("{name}_filter_bank"), |b| {
            b.iter(|| build_filter_bank(std::hint::black_box(w), h, &params))
        });
        // The phase-congruency part alone (FFTs, filter bank from the cache, MIM).
        c.bench_function(&format!("{name}_maps_only"), |b| {
            b.iter(|| compute_maps(std::hint::black_box(&img), det.config()).map(|m| m.width))
        });
        // The rest: FAST, orientation and the descriptors, on maps computed once.
        let Some(maps) = compute_maps(&img, det.config()) else {
            eprintln!("skipping {name}: the image has no structure");
            continue;
        };
        c.bench_function(&format!("{name}_describe_only"), |b| {
            b.iter(|| {
                det.describe_maps(std::hint::black_box(&maps))
                    .map(|f| f.len())
            })
        });
    }
}

criterion_group! {
    name = benches;
    // Each iteration takes a fraction of a second: a few samples suffice.
    config = Criterion::default().sample_size(10);
    targets = bench
}
criterion_main!(benches);
