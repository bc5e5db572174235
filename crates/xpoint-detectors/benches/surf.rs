//! SURF detect + describe (OpenCV defaults) on the 640×512 thermal sample, beside RIFT2's
//! bench. OpenCV 4.10's single-run time on the same image is 0.158 s (opencv_default) and
//! 0.061 s (threshold 1500) per the SURF fixture index.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use criterion::{criterion_group, criterion_main, Criterion};
use xpoint_core::{Detector, Image};
use xpoint_detectors::surf::{SurfConfig, SurfDetector};

fn bench(c: &mut Criterion) {
    // Prints why and skips when the shared data folder is absent.
    let Some(dir) = xpoint_core::testutil::shared_dir("surf bench") else {
        return;
    };
    let img = match Image::load(dir.join("data/samples/thermal-optical-mp/pair1.png")) {
        Ok(img) => img,
        Err(e) => {
            eprintln!("skipping surf bench: {e}");
            return;
        }
    };
    for (name, threshold) in [
        ("surf_640x512_thermal_default", 100.0),
        ("surf_640x512_thermal_t1500", 1500.0),
    ] {
        let cfg = SurfConfig {
            hessian_threshold: threshold,
            ..SurfConfig::default()
        };
        let Ok(det) = SurfDetector::new(cfg) else {
            eprintln!("surf bench: config rejected");
            return;
        };
        report_cpu_time(name, &det, &img);
        c.bench_function(name, |b| {
            b.iter(|| det.detect(std::hint::black_box(&img)).map(|f| f.len()))
        });
    }
}

/// Process CPU time (user + system, all threads) in seconds, from `/proc/self/stat` (Linux;
/// clock ticks assumed at the usual 100 Hz). `None` elsewhere.
fn cpu_seconds() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/self/stat").ok()?;
    let rest = stat.rsplit_once(')')?.1;
    let fields: Vec<&str> = rest.split_whitespace().collect();
    let utime: f64 = fields.get(11)?.parse().ok()?;
    let stime: f64 = fields.get(12)?.parse().ok()?;
    Some((utime + stime) / 100.0)
}

/// Prints the CPU time one detect costs, summed over threads: unlike wall time it hardly
/// depends on how many cores other processes leave free.
fn report_cpu_time(name: &str, det: &SurfDetector, img: &Image) {
    const RUNS: u32 = 20;
    let (Some(c0), t0) = (cpu_seconds(), std::time::Instant::now()) else {
        return;
    };
    for _ in 0..RUNS {
        let _ = std::hint::black_box(det.detect(std::hint::black_box(img)));
    }
    let wall = t0.elapsed().as_secs_f64() / f64::from(RUNS);
    if let Some(c1) = cpu_seconds() {
        let cpu = (c1 - c0) / f64::from(RUNS);
        eprintln!(
            "{name}: {:.1} ms CPU (all threads) and {:.1} ms wall per detect over {RUNS} runs",
            cpu * 1e3,
            wall * 1e3
        );
    }
}

criterion_group!(benches, bench);
criterion_main!(benches);
