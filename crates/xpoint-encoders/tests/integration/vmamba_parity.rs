//! Parity of the `vmamba` encoder with the reference VSSM (fixture `encoders/vmamba_xpoint_small`),
//! gradients reaching every variable, and the `pretrained` import report. The whole XPoint
//! model on this encoder is checked in `xpoint-model`.

#![allow(clippy::unwrap_used, clippy::expect_used)] // test helpers: a failure should stop the test

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use xpoint_nn::Mode;

use candle_core::{DType, Device, Tensor};
use xpoint_core::registry::BuildContext;
use xpoint_core::testutil::shared_dir;
use xpoint_encoders::{VmambaEncoder, VmambaEncoderConfig};
use xpoint_nn::registry::EncoderConfig;
use xpoint_nn::traits::Encoder;
use xpoint_nn::ParamStore;

fn fixtures(what: &str) -> Option<PathBuf> {
    Some(shared_dir(what)?.join("fixtures"))
}

use crate::common::{assert_repeats_bit_for_bit, errors, load, training_steps};

fn small_config() -> VmambaEncoderConfig {
    VmambaEncoderConfig {
        embed_dim: 16,
        ..Default::default()
    }
}

fn small_encoder(weights: &Path) -> VmambaEncoder {
    let store = ParamStore::new(0);
    let enc = VmambaEncoder::new(&small_config(), &store, "encoder").unwrap();
    store.load_prefixed(weights, "encoder").unwrap_or_else(|_| {
        // The encoder fixture has unprefixed keys: load them under `encoder.`.
        let t: HashMap<String, Tensor> = load(weights)
            .into_iter()
            .map(|(k, v)| (format!("encoder.{k}"), v))
            .collect();
        store.set_from(&t, "fixture").unwrap();
    });
    enc
}

fn check_acts(enc: &VmambaEncoder, io: &HashMap<String, Tensor>, input: &str, act: &str) -> Tensor {
    let (out, acts) = enc.forward_traced(&io[input], Mode::Eval).unwrap();
    for (name, t) in &acts {
        let Some(want) = io.get(&format!("{act}{name}")) else {
            continue;
        };
        let (d, r) = errors(t, want);
        println!("{act}{name}: max |Δ| = {d:e} (rel {r:e})");
        assert!(d <= 1e-3 && r <= 1e-3, "{act}{name}: {d} {r}");
    }
    out
}

#[test]
fn encoder_matches_reference_fixture() {
    let Some(dir) = fixtures("vmamba encoder parity") else {
        return;
    };
    let dir = dir.join("encoders").join("vmamba_xpoint_small");
    let enc = small_encoder(&dir.join("weights.safetensors"));
    let io = load(&dir.join("io.safetensors"));
    let out = check_acts(&enc, &io, "input", "act.");
    let (d, r) = errors(&out, &io["output"]);
    println!("output: max |Δ| = {d:e} (rel {r:e})");
    assert!(d <= 1e-4 && r <= 1e-4, "output: {d} {r}");
    assert_eq!(
        (enc.out_channels(), enc.stride(), enc.input_multiple()),
        (8, 8, 32)
    );
    assert_eq!(enc.params().names().unwrap().len(), 164);
}

#[test]
fn every_variable_gets_a_gradient_in_training() {
    // Drop path off: a dropped branch would (correctly) leave its block without a gradient.
    let cfg = VmambaEncoderConfig {
        drop_path_rate: 0.0,
        ..small_config()
    };
    let store = ParamStore::new(3);
    let enc = VmambaEncoder::new(&cfg, &store, "encoder").unwrap();
    let x = xpoint_nn::seeded_uniform(1, 0f32, 1f32, (2, 3, 64, 32)).unwrap();
    let y = enc.forward_t(&x, Mode::train(0)).unwrap();
    assert_eq!(y.dims(), &[2, 8, 8, 4]);
    let w = xpoint_nn::seeded_uniform(2, -1f32, 1f32, y.shape()).unwrap();
    let loss = (y.sqr().unwrap() * w).unwrap().sum_all().unwrap();
    let grads = loss.backward().unwrap();
    let vars = store.trainable().unwrap();
    assert_eq!(vars.len(), 164);
    for (name, var) in vars {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("{name}: no gradient"));
        let m: f32 = g.abs().unwrap().max_all().unwrap().to_scalar().unwrap();
        assert!(m > 0.0 && m.is_finite(), "{name}: gradient max {m}");
    }
}

#[test]
fn training_steps_repeat_bit_for_bit_from_one_seed() {
    // Drop path on, batch large enough that the kernels split their work over threads.
    assert_repeats_bit_for_bit(|| {
        let store = ParamStore::new(5);
        let enc = VmambaEncoder::new(&small_config(), &store, "encoder").unwrap();
        let x = xpoint_nn::seeded_uniform(3, 0f32, 1f32, (4, 3, 64, 64)).unwrap();
        training_steps(&enc, &store, &x)
    });
}

#[test]
fn pretrained_import_reports_loaded_missing_and_unused() {
    let Some(dir) = fixtures("vmamba pretrained import") else {
        return;
    };
    let dir = dir.join("encoders").join("vmamba_xpoint_small");
    let weights = load(&dir.join("weights.safetensors"));
    let mut ckpt: HashMap<String, Tensor> = weights
        .iter()
        .filter(|(k, _)| k.as_str() != "layers.0.blocks.0.op.Ds")
        .map(|(k, v)| (format!("backbone.{k}"), v.clone()))
        .collect();
    let one = Tensor::ones(4, DType::F32, &Device::Cpu).unwrap();
    ckpt.insert("backbone.layers.3.blocks.2.norm.weight".into(), one.clone());
    ckpt.insert("backbone.outnorm3.weight".into(), one.clone());
    ckpt.insert("decode_head.conv_seg.weight".into(), one);
    let tmp = std::env::temp_dir().join(format!("xpoint-vmamba-pre-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    let path = tmp.join("upernet.safetensors");
    candle_core::safetensors::save(&ckpt, &path).unwrap();

    let store = ParamStore::new(0);
    let mut enc = VmambaEncoder::new(&small_config(), &store, "encoder").unwrap();
    let report = enc.import_pretrained(&path).unwrap();
    println!("{report}");
    assert_eq!(report.loaded.len(), 163);
    assert_eq!(report.missing, ["encoder.layers.0.blocks.0.op.Ds"]);
    assert_eq!(report.unused, ["encoder.layers.3.blocks.2.norm.weight"]);
    assert_eq!(
        report.skipped,
        ["backbone.outnorm3.weight", "decode_head.conv_seg.weight"]
    );
    assert_eq!(enc.import_report(), Some(&report));
    let got = store
        .tensor("encoder.patch_embed.5.weight")
        .unwrap()
        .unwrap();
    assert_eq!(errors(&got, &weights["patch_embed.5.weight"]).0, 0.0);

    // Through the config: `pretrained` is imported at build time.
    let yaml = format!(
        "type: vmamba\nembed_dim: 16\npretrained: {}\n",
        path.display()
    );
    let cfg: Box<dyn EncoderConfig> = serde_yaml_ng::from_str(&yaml).unwrap();
    let built = cfg.build(&BuildContext::default()).unwrap();
    assert_eq!(built.out_channels(), 8);
    std::fs::remove_dir_all(&tmp).unwrap();
}

#[test]
fn config_validation_and_registry() {
    let ctx = BuildContext::default();
    let cfg: Box<dyn EncoderConfig> =
        serde_yaml_ng::from_str("type: vmamba\nembed_dim: 16\ndt_rank: 2\n").unwrap();
    let enc = cfg.build(&ctx).unwrap();
    assert_eq!(enc.in_channels(), 3);
    let x = Tensor::zeros((1, 3, 32, 64), DType::F32, &Device::Cpu).unwrap();
    assert_eq!(enc.forward_t(&x, Mode::Eval).unwrap().dims(), &[1, 8, 4, 8]);
    let bad = Tensor::zeros((1, 3, 48, 64), DType::F32, &Device::Cpu).unwrap();
    assert!(enc.forward_t(&bad, Mode::Eval).is_err());
    for bad in [
        "embed_dim: 7",
        "depths: [2]",
        "d_state: 0",
        "dt_rank: fast",
        "drop_path_rate: 1.0",
    ] {
        let r =
            serde_yaml_ng::from_str::<Box<dyn EncoderConfig>>(&format!("type: vmamba\n{bad}\n"))
                .map_err(|e| e.to_string())
                .and_then(|c| c.validate(&ctx).map_err(|e| e.to_string()));
        assert!(r.is_err(), "{bad} accepted");
    }
    assert!(
        serde_yaml_ng::from_str::<Box<dyn EncoderConfig>>("type: vmamba\ndepth: [2]\n").is_err()
    );
    let info = xpoint_core::registry::catalog()
        .into_iter()
        .find(|i| i.name == "vmamba")
        .expect("registered");
    xpoint_core::registry::check_example(info).unwrap();
}
