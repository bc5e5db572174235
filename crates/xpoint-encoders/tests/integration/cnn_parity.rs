//! Parity of the `cnn` encoder with the reference XPoint module (fixtures `networks/xpoint_cnn`
//! and `networks/xpoint_cnn_train`): eval-mode activations at 1e-4, and the batch-norm running
//! statistics after a train-mode pass over the optical then the thermal batch at 1e-5.

#![allow(clippy::unwrap_used)] // test helpers: a failure should stop the test

use std::collections::HashMap;
use std::path::PathBuf;
use xpoint_nn::Mode;

use candle_core::{Device, Tensor};
use xpoint_core::registry::BuildContext;
use xpoint_core::testutil::shared_dir;
use xpoint_encoders::{CnnEncoder, CnnEncoderConfig};
use xpoint_nn::traits::Encoder;
use xpoint_nn::ParamStore;

fn fixture(name: &str) -> Option<PathBuf> {
    Some(shared_dir(name)?.join("fixtures").join("networks"))
}

/// Loads every tensor of a safetensors file, bools as f32 0/1 (candle reads no bool).
fn load(path: PathBuf) -> HashMap<String, Tensor> {
    use safetensors::Dtype;
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let (dtype, bool_) = match view.dtype() {
            Dtype::F32 => (candle_core::DType::F32, false),
            Dtype::F16 => (candle_core::DType::F16, false),
            Dtype::I64 => (candle_core::DType::I64, false),
            Dtype::BOOL | Dtype::U8 => (candle_core::DType::U8, view.dtype() == Dtype::BOOL),
            other => panic!("{name}: unexpected dtype {other:?}"),
        };
        let mut t = Tensor::from_raw_buffer(view.data(), dtype, &shape, &Device::Cpu).unwrap();
        if bool_ {
            t = t.to_dtype(candle_core::DType::F32).unwrap();
        }
        out.insert(name, t);
    }
    out
}

fn max_abs(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar()
        .unwrap()
}

fn encoder(dir: &std::path::Path) -> (CnnEncoder, ParamStore) {
    let store = ParamStore::new(0);
    let enc = CnnEncoder::new(
        &CnnEncoderConfig::default(),
        &store.scope("encoder"),
        store.clone(),
    )
    .unwrap();
    store
        .load(&dir.join("xpoint_cnn").join("weights.safetensors"))
        .unwrap();
    (enc, store)
}

#[test]
fn eval_forward_matches_reference() {
    let Some(dir) = fixture("cnn eval parity") else {
        return;
    };
    let (enc, _) = encoder(&dir);
    let io = load(dir.join("xpoint_cnn").join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let out = enc
            .forward_t(&io[&format!("input.{s}")], Mode::Eval)
            .unwrap();
        let d = max_abs(&out, &io[&format!("{s}.encoder_output")]);
        println!("{s}: encoder output max |Δ| = {d:e}");
        assert!(d <= 1e-4, "{s}: {d}");
    }
    assert_eq!(enc.out_channels(), 128);
    assert_eq!(enc.stride(), 8);
}

#[test]
fn train_mode_running_statistics_match_reference() {
    let Some(dir) = fixture("cnn train parity") else {
        return;
    };
    let (enc, store) = encoder(&dir);
    let io = load(dir.join("xpoint_cnn_train").join("io.safetensors"));
    enc.forward_t(&io["input.optical"], Mode::train(0)).unwrap();
    enc.forward_t(&io["input.thermal"], Mode::train(0)).unwrap();
    let mut checked = 0;
    for name in store.names().unwrap() {
        if !(name.ends_with("running_mean") || name.ends_with("running_var")) {
            continue;
        }
        let want = &io[&format!("bn_after.{name}")];
        let got = store.tensor(&name).unwrap().unwrap();
        let d = max_abs(&got, want);
        assert!(d <= 1e-5, "{name}: {d}");
        checked += 1;
    }
    assert_eq!(checked, 16);
}

#[test]
fn config_validation_and_registry() {
    let ctx = BuildContext::default();
    use xpoint_nn::registry::EncoderConfig;
    let bad = CnnEncoderConfig {
        channels: vec![1],
        ..Default::default()
    };
    let e = bad.validate(&ctx).unwrap_err().to_string();
    assert!(e.contains("channels"), "{e}");
    let cfg: Box<dyn EncoderConfig> =
        serde_yaml_ng::from_str("type: cnn\nchannels: [1, 8, 16]\n").unwrap();
    let enc = cfg.build(&ctx).unwrap();
    assert_eq!((enc.out_channels(), enc.stride()), (16, 2));
    let x = Tensor::zeros((1, 1, 8, 8), candle_core::DType::F32, &Device::Cpu).unwrap();
    assert_eq!(
        enc.forward_t(&x, Mode::Eval).unwrap().dims(),
        &[1, 16, 4, 4]
    );
    assert!(enc
        .forward_t(
            &Tensor::zeros((1, 1, 7, 8), candle_core::DType::F32, &Device::Cpu).unwrap(),
            Mode::Eval
        )
        .is_err());
    assert!(
        serde_yaml_ng::from_str::<Box<dyn EncoderConfig>>("type: cnn\nchanels: [1, 8]\n").is_err()
    );
    for info in xpoint_core::registry::catalog() {
        if info.name == "cnn" {
            xpoint_core::registry::check_example(info).unwrap();
        }
    }
}
