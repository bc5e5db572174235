//! The exponential learning-rate schedule: its rate per optimiser step (one decay per epoch by
//! default, as the reference's `ExponentialLR`), exact resumption, and its validation.

use super::*;
use crate::config::LrScheduleConfig;

fn names(n: usize) -> Vec<String> {
    (0..n).map(|i| i.to_string()).collect()
}

fn exponential(gamma: f64, every: Option<usize>) -> LrScheduleConfig {
    LrScheduleConfig::Exponential { gamma, every }
}

/// The rate of optimiser step `step` (0-based) of a trainer over `n` pairs.
fn rates(cfg: &TrainConfig, n: usize, steps: &[usize]) -> Vec<f64> {
    let names = names(n);
    let data = Synthetic(names.clone());
    let labels = synthetic_labels(&names, 96, 80);
    let m = model(1);
    let t = Trainer::new(&m, cfg, &data, &labels).unwrap();
    let s = t.schedule();
    steps
        .iter()
        .map(|&k| s.lr_at(cfg.lr, k, cfg.warmup_steps))
        .collect()
}

fn close(got: &[f64], want: &[f64]) {
    assert_eq!(got.len(), want.len());
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-15, "{got:?} vs {want:?}");
    }
}

#[test]
fn exponential_decays_once_per_epoch_unless_told_otherwise() {
    // 5 pairs at batch 2: 3 optimiser steps per epoch.
    let cfg = TrainConfig {
        lr_schedule: exponential(0.5, None),
        lr: 1e-3,
        ..tiny_cfg(20)
    };
    let steps = [0, 2, 3, 5, 6, 10];
    close(
        &rates(&cfg, 5, &steps),
        &[1e-3, 1e-3, 5e-4, 5e-4, 2.5e-4, 1.25e-4],
    );
    // Accumulating 2 passes: ceil(5 / 4) = 2 steps per epoch.
    let acc = TrainConfig {
        accumulate: 2,
        ..cfg.clone()
    };
    close(
        &rates(&acc, 5, &steps),
        &[1e-3, 5e-4, 5e-4, 2.5e-4, 1.25e-4, 3.125e-5],
    );
    // An explicit interval, after a warm-up of 2 steps.
    let every = TrainConfig {
        lr_schedule: exponential(0.5, Some(4)),
        warmup_steps: 2,
        ..cfg
    };
    close(
        &rates(&every, 5, &[0, 1, 2, 5, 6, 13]),
        &[5e-4, 1e-3, 1e-3, 1e-3, 5e-4, 2.5e-4],
    );
}

#[test]
fn the_reference_factor_is_the_default() {
    let t: TrainConfig = serde_yaml_ng::from_str("lr_schedule: { type: exponential }").unwrap();
    assert_eq!(t.lr_schedule, exponential(0.89, None));
    let t: TrainConfig =
        serde_yaml_ng::from_str("lr_schedule: { type: exponential, gamma: 0.5, every: 7 }")
            .unwrap();
    assert_eq!(t.lr_schedule, exponential(0.5, Some(7)));
    let e =
        serde_yaml_ng::from_str::<TrainConfig>("lr_schedule: { type: exponential, step_size: 2 }")
            .unwrap_err();
    assert!(e.to_string().contains("step_size"), "{e}");
}

#[test]
fn schedule_values_are_validated() {
    let bad = [
        (exponential(0.0, None), "lr_schedule.gamma"),
        (exponential(-0.5, None), "lr_schedule.gamma"),
        (exponential(1.5, None), "lr_schedule.gamma"),
        (exponential(f64::NAN, None), "lr_schedule.gamma"),
        (exponential(f64::INFINITY, None), "lr_schedule.gamma"),
        (exponential(0.9, Some(0)), "lr_schedule.every"),
        (
            LrScheduleConfig::Step {
                step_size: 0,
                gamma: 0.5,
            },
            "lr_schedule.step_size",
        ),
        (
            LrScheduleConfig::Step {
                step_size: 2,
                gamma: f64::NAN,
            },
            "lr_schedule.gamma",
        ),
        (
            LrScheduleConfig::Cosine { min_lr: -1.0 },
            "lr_schedule.min_lr",
        ),
    ];
    for (s, key) in bad {
        let cfg = TrainConfig {
            lr_schedule: s.clone(),
            ..Default::default()
        };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains(key), "{s:?}: {e}");
    }
    for ok in [exponential(1.0, None), exponential(0.89, Some(3))] {
        TrainConfig {
            lr_schedule: ok,
            ..Default::default()
        }
        .validate()
        .unwrap();
    }
}

/// Stopped after 3 of 6 steps and resumed, the run logs the uninterrupted run's rates, which
/// halve every epoch (4 pairs at batch 2: 2 steps).
#[test]
fn a_resumed_run_keeps_the_uninterrupted_rates() {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let cfg = |steps| TrainConfig {
        checkpoint_every: 1,
        lr_schedule: exponential(0.5, None),
        ..tiny_cfg(steps)
    };
    run(&model(1), &cfg(6), &a, false);
    run(&model(1), &cfg(3), &b, false);
    let s = run(&model(99), &cfg(6), &b, true);
    assert_eq!((s.resumed_from, s.steps), (3, 6));
    let rates = |p: &Path| -> Vec<(usize, f64)> {
        std::fs::read_to_string(p.join("metrics.jsonl"))
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str::<MetricsRecord>(l).unwrap())
            .map(|r| (r.step, r.lr))
            .collect()
    };
    let want: Vec<(usize, f64)> = (1..=6)
        .map(|k| (k, 1e-3 * 0.5f64.powi(((k - 1) / 2) as i32)))
        .collect();
    assert_eq!(rates(&a), want);
    assert_eq!(rates(&b), want);
}
