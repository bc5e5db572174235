#![allow(clippy::unwrap_used, clippy::expect_used)]

use super::*;
use xpoint_encoders as _;
use xpoint_heads as _;

fn model(encoder: &str) -> ModelConfig {
    let yaml = format!(
        "encoder: {encoder}\nheads:\n  interest_point: {{ type: cell65 }}\n  descriptor: {{ type: dense }}\n"
    );
    serde_yaml_ng::from_str(&yaml).unwrap()
}

fn train(batch_size: usize) -> TrainConfig {
    TrainConfig {
        batch_size,
        ..Default::default()
    }
}

const MB: f64 = 1024.0 * 1024.0;

/// Peak RSS in MiB (`/usr/bin/time -f %M`) of two-step `xpoint train` runs (release build,
/// default heads) and the models' parameters: every estimate must cover its run without being
/// wildly above it.
#[test]
fn estimates_cover_the_calibration_runs() {
    let runs: [(&str, usize, usize, usize, f64); 11] = [
        ("{ type: cnn }", 1_310_000, 2, 128, 207.1),
        ("{ type: cnn }", 1_310_000, 8, 128, 607.8),
        ("{ type: cnn }", 1_310_000, 4, 256, 1179.7),
        (
            "{ type: cnn, channels: [1, 32, 64, 96, 128] }",
            1_190_000,
            8,
            256,
            1471.9,
        ),
        ("{ type: swin_v2 }", 27_890_000, 1, 64, 1693.4),
        ("{ type: swin_v2 }", 27_890_000, 8, 128, 1721.3),
        ("{ type: swin_v2 }", 27_890_000, 4, 256, 1884.8),
        ("{ type: swin_v2 }", 27_890_000, 8, 256, 3159.1),
        ("{ type: vmamba }", 20_410_000, 2, 128, 768.2),
        ("{ type: vmamba }", 20_410_000, 4, 128, 1063.8),
        ("{ type: vmamba }", 20_410_000, 4, 256, 2850.9),
    ];
    for (encoder, params, b, crop, measured) in runs {
        let e = MemoryEstimate::of(&model(encoder), params, &train(b), (crop, crop)).unwrap();
        let est = e.total_bytes / MB;
        assert!(
            est >= measured && est <= 2.0 * measured,
            "{encoder} batch {b} crop {crop}: estimate {est:.0} MB, measured {measured:.0} MB"
        );
    }
}

#[test]
fn a_bigger_batch_crop_or_encoder_needs_more() {
    let cnn = model("{ type: cnn }");
    let at = |m: &ModelConfig, b: usize, crop: usize| {
        MemoryEstimate::of(m, 1_000_000, &train(b), (crop, crop))
            .unwrap()
            .activation_bytes
    };
    assert!(at(&cnn, 4, 128) > at(&cnn, 2, 128));
    assert!(at(&cnn, 2, 256) > at(&cnn, 2, 128));
    // Activations grow with the batch at least in proportion (the descriptor loss grows
    // faster with the crop).
    let (one, eight) = (at(&cnn, 1, 256), at(&cnn, 8, 256));
    assert!((eight / one - 8.0).abs() < 1e-9, "{one} {eight}");
    assert!(at(&cnn, 1, 512) > 4.0 * at(&cnn, 1, 256));
    let narrow = model("{ type: cnn, channels: [1, 8, 16, 32, 64] }");
    assert!(at(&narrow, 4, 256) < at(&cnn, 4, 256));
    let wide = model("{ type: swin_v2, embed_dim: 192 }");
    assert!(at(&wide, 4, 256) > at(&model("{ type: swin_v2 }"), 4, 256));
    // More parameters: more state.
    let state = |p: usize| {
        MemoryEstimate::of(&cnn, p, &train(2), (128, 128))
            .unwrap()
            .state_bytes
    };
    assert!(state(2_000_000) > state(1_000_000));
}

#[test]
fn a_step_too_big_is_refused_with_the_numbers_and_the_ways_out() {
    let m = model("{ type: cnn }");
    let cfg = train(16);
    let crop = (256, 256);
    let e = MemoryEstimate::of(&m, 1_310_000, &cfg, crop).unwrap();
    // About 5 GB: refused on a machine with 2 GB available, started with 64 GB or when the
    // available memory is unknown.
    let gb = 1_000_000_000u64;
    let err = e.check(&cfg, crop, Some(2 * gb)).unwrap_err().to_string();
    for needle in [
        "train.batch_size 16",
        "train.crop [256, 256]",
        &format!("{:.1} GB per training step", e.total_bytes / 1e9),
        "2.0 GB available",
        "batch_size: 8, accumulate: 2",
        "train.memory_check: false",
    ] {
        assert!(err.contains(needle), "no {needle:?} in: {err}");
    }
    e.check(&cfg, crop, Some(64 * gb)).unwrap();
    e.check(&cfg, crop, None).unwrap();
    // The check as a run makes it, and its override.
    assert!(check_training_memory(&m, 1_310_000, &cfg, crop, Some(2 * gb)).is_err());
    let off = TrainConfig {
        memory_check: false,
        ..cfg
    };
    assert_eq!(
        check_training_memory(&m, 1_310_000, &off, crop, Some(1)).unwrap(),
        None
    );
}

#[test]
fn the_override_is_a_config_key_written_only_when_off() {
    let on: TrainConfig = serde_yaml_ng::from_str("batch_size: 2").unwrap();
    assert!(on.memory_check);
    assert!(!serde_yaml_ng::to_string(&on)
        .unwrap()
        .contains("memory_check"));
    let off: TrainConfig = serde_yaml_ng::from_str("memory_check: false").unwrap();
    assert!(!off.memory_check);
    let text = serde_yaml_ng::to_string(&off).unwrap();
    assert!(text.contains("memory_check: false"), "{text}");
    assert!(serde_yaml_ng::from_str::<TrainConfig>("memory_check: 3").is_err());
}

#[test]
fn mem_available_is_read_from_meminfo() {
    let text =
        "MemTotal:       16318352 kB\nMemFree:         1020000 kB\nMemAvailable:    8159176 kB\n";
    assert_eq!(parse_mem_available(text), Some(8_159_176 * 1024));
    assert_eq!(parse_mem_available("MemTotal: 1 kB\n"), None);
    assert_eq!(parse_mem_available("MemAvailable: lots\n"), None);
}
