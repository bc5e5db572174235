//! Parity of the `swin_v2` / `swin` encoders with their PyTorch references (fixtures
//! `encoders/swinv2_xpoint`, the reference XPoint's SwinV2 in its 2-stage configuration, and
//! timm's `swinv2_t_small` / `swin_t_small` with their classifier heads), at the fixtures'
//! tolerance 1e-4; gradients reaching every variable; the pretrained import report.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::PathBuf;
use xpoint_nn::Mode;

use candle_core::Tensor;
use xpoint_core::registry::BuildContext;
use xpoint_core::testutil::shared_dir;
use xpoint_encoders::swin::{import_pretrained, SwinKeyLayout, SwinSpec};
use xpoint_encoders::{SwinEncoder, SwinV2EncoderConfig};
use xpoint_nn::registry::EncoderConfig;
use xpoint_nn::traits::Encoder;
use xpoint_nn::ParamStore;

use crate::common::{assert_repeats_bit_for_bit, errors, load, training_steps};

const TOL: f32 = 1e-4;

fn fixture(test: &str, name: &str) -> Option<PathBuf> {
    Some(shared_dir(test)?.join("fixtures/encoders").join(name))
}

fn check(what: &str, a: &Tensor, b: &Tensor) {
    let (d, r) = errors(a, b);
    eprintln!("{what}: max |Δ| {d:.3e}, relative {r:.3e}");
    assert!(
        d <= TOL && r <= TOL,
        "{what}: max |Δ| {d:e}, relative {r:e}"
    );
}

fn spec(v2: bool, embed: usize, depths: &[usize], heads: &[usize], window: usize) -> SwinSpec {
    SwinSpec {
        v2,
        patch_size: 4,
        in_chans: 3,
        embed_dim: embed,
        depths: depths.to_vec(),
        num_heads: heads.to_vec(),
        window_size: window,
        mlp_ratio: 4.0,
        drop_path_rate: 0.2,
        key_layout: SwinKeyLayout::Reference,
    }
}

/// Builds at the root scope (fixture names) and sets every variable from `weights`.
fn build(spec: &SwinSpec, weights: &HashMap<String, Tensor>) -> SwinEncoder {
    let store = ParamStore::new(0);
    let enc = SwinEncoder::new(spec, &store.scope(""), store.clone()).unwrap();
    store.set_from(weights, "fixture").unwrap();
    enc
}

#[test]
fn swinv2_xpoint_output() {
    let Some(dir) = fixture("swinv2_xpoint_output", "swinv2_xpoint") else {
        return;
    };
    let w = load(&dir.join("weights.safetensors"));
    let io = load(&dir.join("io.safetensors"));
    let enc = build(&spec(true, 96, &[2, 2], &[3, 6, 12, 24], 8), &w);
    assert_eq!((enc.out_channels(), enc.stride()), (12, 2));
    let y = enc.forward_t(&io["input"], Mode::Eval).unwrap();
    check("swinv2_xpoint output", &y, &io["output"]);
    // Grey input is repeated to three channels, as the reference does.
    let grey = io["input"].narrow(1, 0, 1).unwrap();
    let rgb = grey.repeat((1, 3, 1, 1)).unwrap();
    let a = enc.forward_t(&grey, Mode::Eval).unwrap();
    let b = enc.forward_t(&rgb, Mode::Eval).unwrap();
    assert_eq!(errors(&a, &b).0, 0.0);
}

/// timm's forward: features → final norm → mean over tokens → `head.fc`.
fn timm_parity(name: &str, v2: bool) {
    let Some(dir) = fixture(name, name) else {
        return;
    };
    let w = load(&dir.join("weights.safetensors"));
    let io = load(&dir.join("io.safetensors"));
    let mut s = spec(v2, 24, &[2, 2, 2, 2], &[1, 2, 4, 8], 4);
    s.key_layout = SwinKeyLayout::Timm;
    let enc = build(&s, &w);
    let f = enc.forward_features(&io["input"], Mode::Eval).unwrap();
    check(
        &format!("{name} act.patch_embed"),
        &f.patch_embed,
        &io["act.patch_embed"],
    );
    for (i, t) in f.layers.iter().enumerate() {
        check(
            &format!("{name} act.layers.{i}"),
            t,
            &io[&format!("act.layers.{i}")],
        );
    }
    let pooled = f.norm.mean(2).unwrap().mean(1).unwrap();
    let logits = pooled
        .matmul(&w["head.fc.weight"].t().unwrap())
        .unwrap()
        .broadcast_add(&w["head.fc.bias"])
        .unwrap();
    check(&format!("{name} output"), &logits, &io["output"]);
}

#[test]
fn swinv2_timm_small_parity() {
    timm_parity("swinv2_t_small", true);
}

#[test]
fn swin_v1_timm_small_parity() {
    timm_parity("swin_t_small", false);
}

/// Every trainable variable gets a non-zero gradient through a train-mode forward with shifted
/// and padded windows (stage 1 is 6×… with window 4).
fn gradients_reach_everything(v2: bool) {
    let store = ParamStore::new(3);
    let mut s = spec(v2, 16, &[2, 2], &[1, 2], 4);
    s.drop_path_rate = 0.0;
    let enc = SwinEncoder::new(&s, &store.scope("encoder"), store.clone()).unwrap();
    // Random values everywhere (v2's res-post-norm init zeroes the block norms, which would
    // block the attention gradients).
    let entries = store.trainable_shapes().unwrap();
    for (i, (name, dims)) in entries.iter().enumerate() {
        let r = xpoint_nn::seeded_uniform(100 + i as u64, -0.5f32, 0.5, dims.as_slice()).unwrap();
        store.set(name, &r).unwrap();
    }
    let x = xpoint_nn::seeded_uniform(2, 0f32, 1., (2, 1, 32, 48)).unwrap();
    let y = enc.forward_t(&x, Mode::train(0)).unwrap();
    assert_eq!(y.dims(), &[2, 2, 16, 24]);
    let proj = xpoint_nn::seeded_uniform(3, -1f32, 1., y.dims()).unwrap();
    let grads = (y * proj).unwrap().sum_all().unwrap().backward().unwrap();
    assert!(entries.len() > 20);
    let named = store.named_grads(&grads).unwrap();
    assert_eq!(
        named.iter().map(|(n, _)| n).collect::<Vec<_>>(),
        entries.iter().map(|(n, _)| n).collect::<Vec<_>>()
    );
    for (name, g) in &named {
        let m: f32 = g.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
        assert!(m > 0.0 && m.is_finite(), "{name}: gradient {m}");
    }
}

/// Two train-mode forwards and backwards from one seed agree bit for bit: the kernels' sums
/// over threads (the attention's bias and scale gradients among them) follow a fixed order.
#[test]
fn training_steps_repeat_bit_for_bit_from_one_seed() {
    assert_repeats_bit_for_bit(|| {
        let store = ParamStore::new(4);
        // Drop path on; grids that are window multiples, so the whole-block op runs.
        let s = spec(true, 16, &[2, 2], &[2, 4], 4);
        let enc = SwinEncoder::new(&s, &store.scope("encoder"), store.clone()).unwrap();
        for (i, (name, dims)) in store.trainable_shapes().unwrap().iter().enumerate() {
            let r =
                xpoint_nn::seeded_uniform(200 + i as u64, -0.5f32, 0.5, dims.as_slice()).unwrap();
            store.set(name, &r).unwrap();
        }
        let x = xpoint_nn::seeded_uniform(5, 0f32, 1., (4, 1, 64, 64)).unwrap();
        training_steps(&enc, &store, &x)
    });
}

#[test]
fn v2_gradients_reach_every_variable() {
    gradients_reach_everything(true);
}

#[test]
fn v1_gradients_reach_every_variable() {
    gradients_reach_everything(false);
}

#[test]
fn pretrained_import_report_and_config_build() {
    let Some(dir) = fixture("pretrained_import_report", "swinv2_xpoint") else {
        return;
    };
    let path = dir.join("weights.safetensors");
    let s = spec(true, 96, &[2, 2], &[3, 6, 12, 24], 8);
    let store = ParamStore::new(0);
    let _enc = SwinEncoder::new(&s, &store.scope("encoder"), store.clone()).unwrap();
    let report = import_pretrained(&store, "encoder", &path).unwrap();
    eprintln!("{report}");
    assert!(report.missing.is_empty(), "{report}");
    assert!(report.unused.is_empty(), "{report}");
    assert_eq!(report.loaded.len(), store.names().unwrap().len());
    // 4 blocks × (index, coords table) + 2 shifted blocks' masks.
    assert_eq!(report.skipped.len(), 10, "{report}");
    assert!(report
        .skipped
        .iter()
        .all(|k| k.ends_with("relative_position_index")
            || k.ends_with("relative_coords_table")
            || k.ends_with("attn_mask")));

    // The same through the registered config, checked against the fixture's output.
    let yaml = format!(
        "type: swin_v2\ndepths: [2, 2]\npretrained: {}\n",
        path.display()
    );
    let cfg: Box<dyn EncoderConfig> = serde_yaml_ng::from_str(&yaml).unwrap();
    let enc = cfg.build(&BuildContext::default()).unwrap();
    let io = load(&dir.join("io.safetensors"));
    let y = enc.forward_t(&io["input"], Mode::Eval).unwrap();
    check("swin_v2 config build output", &y, &io["output"]);
    assert!(import_pretrained(&ParamStore::new(0), "encoder", &path).is_err());
}

#[test]
fn defaults_are_swinv2_t() {
    let enc = SwinV2EncoderConfig::default()
        .build(&BuildContext::default())
        .unwrap();
    assert_eq!(
        (
            enc.out_channels(),
            enc.stride(),
            enc.in_channels(),
            enc.input_multiple()
        ),
        (48, 8, 3, 32)
    );
    let x = xpoint_nn::seeded_uniform(4, 0f32, 1., (1, 1, 64, 96)).unwrap();
    assert_eq!(
        enc.forward_t(&x, Mode::Eval).unwrap().dims(),
        &[1, 48, 8, 12]
    );
    assert!(enc
        .forward_t(&x.narrow(3, 0, 80).unwrap(), Mode::Eval)
        .is_err());
    let bad: serde_yaml_ng::Result<Box<dyn EncoderConfig>> =
        serde_yaml_ng::from_str("type: swin\nwindow: 7\n");
    assert!(bad.is_err());
    let v1: Box<dyn EncoderConfig> = serde_yaml_ng::from_str("type: swin\n").unwrap();
    let enc = v1.build(&BuildContext::default()).unwrap();
    assert_eq!(
        enc.forward_t(&x, Mode::Eval).unwrap().dims(),
        &[1, 48, 8, 12]
    );
}
