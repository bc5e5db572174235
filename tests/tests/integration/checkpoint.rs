//! PyTorch checkpoint import on real `torch.save` archives (`tests/fixtures/pth/`, written by
//! `make_pth.py` from the reference XPoint CNN weights): every tensor bit-exact against the
//! safetensors original, the import report, and the errors for bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use candle_core::{DType, Tensor};
use xpoint_core::testutil::{project_fixtures, shared_dir};
use xpoint_core::Error;
use xpoint_nn::checkpoint::{import_into, map_names, read_checkpoint, Checkpoint, KeyTable};
use xpoint_nn::ParamStore;
use xpoint_tests as _;

const F16_NAME: &str = "detector_head_convolutions.5.weight";

fn pth(name: &str) -> PathBuf {
    project_fixtures().join("pth").join(name)
}

fn names(c: &Checkpoint) -> Vec<&str> {
    c.tensors.iter().map(|(n, _)| n.as_str()).collect()
}

fn bits(t: &Tensor) -> Vec<u32> {
    let v = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v.into_iter().map(f32::to_bits).collect()
}

/// The encoder conv 1 and batch norm 3 of the reference CNN, plus conv 5 that no file holds.
fn cnn_store(bn_channels: usize) -> ParamStore {
    let store = ParamStore::new(0);
    store
        .scope("encoder")
        .pp(1)
        .conv2d(1, 64, 3, 1, true)
        .unwrap();
    store
        .scope("encoder")
        .pp(3)
        .batch_norm(bn_channels)
        .unwrap();
    store
        .scope("encoder")
        .pp(5)
        .conv2d(64, 64, 3, 1, true)
        .unwrap();
    store
}

const ENCODER_KEYS: [&str; 6] = [
    "encoder.1.bias",
    "encoder.1.weight",
    "encoder.3.bias",
    "encoder.3.running_mean",
    "encoder.3.running_var",
    "encoder.3.weight",
];

#[test]
fn plain_state_dict_with_module_prefixes() {
    let c = read_checkpoint(&pth("state_dict.pth")).unwrap();
    assert_eq!(c.root, None);
    let mut expected: Vec<String> = ENCODER_KEYS.iter().map(|k| format!("module.{k}")).collect();
    expected.insert(0, format!("module.{F16_NAME}"));
    assert_eq!(names(&c), expected);
    assert_eq!(c.skipped, ["module.encoder.3.num_batches_tracked"]);
    for (n, t) in &c.tensors {
        assert_eq!(t.dtype(), DType::F32, "{n}");
    }
    assert_eq!(
        c.get("module.encoder.1.weight").unwrap().dims(),
        [64, 1, 3, 3]
    );
    assert_eq!(c.get(&format!("module.{F16_NAME}")).unwrap().dims(), [65]);
}

#[test]
fn training_checkpoint_uses_model_state_dict_only() {
    let c = read_checkpoint(&pth("checkpoint.pth")).unwrap();
    assert_eq!(c.root.as_deref(), Some("model_state_dict"));
    assert_eq!(names(&c), ENCODER_KEYS);
    assert_eq!(c.skipped, ["encoder.3.num_batches_tracked"]);
}

#[test]
fn every_tensor_matches_the_reference_bit_for_bit() {
    let Some(shared) = shared_dir("every_tensor_matches_the_reference_bit_for_bit") else {
        return;
    };
    let weights = shared.join("fixtures/networks/xpoint_cnn/weights.safetensors");
    let reference = read_checkpoint(&weights).unwrap();
    assert_eq!(
        reference.skipped.len(),
        12,
        "num_batches_tracked of 12 batch norms"
    );
    let mut compared = 0;
    for file in ["state_dict.pth", "checkpoint.pth"] {
        let c = read_checkpoint(&pth(file)).unwrap();
        for (name, t) in &c.tensors {
            let ours = name.strip_prefix("module.").unwrap_or(name);
            let mut want = reference.get(ours).unwrap().clone();
            if ours == F16_NAME {
                want = want
                    .to_dtype(DType::F16)
                    .unwrap()
                    .to_dtype(DType::F32)
                    .unwrap();
            }
            assert_eq!(t.dims(), want.dims(), "{file}: {name}");
            assert_eq!(bits(t), bits(&want), "{file}: {name}");
            compared += 1;
        }
    }
    assert_eq!(compared, 13);
}

#[test]
fn import_reports_loaded_missing_unused_skipped() {
    let table = KeyTable::preset("xpoint").unwrap();
    let store = cnn_store(64);
    let c = read_checkpoint(&pth("state_dict.pth")).unwrap();
    let r = import_into(&store, &c, &table).unwrap();
    assert_eq!(r.loaded, ENCODER_KEYS);
    assert_eq!(r.missing, ["encoder.5.bias", "encoder.5.weight"]);
    assert_eq!(r.unused, [F16_NAME]);
    assert_eq!(r.skipped, ["module.encoder.3.num_batches_tracked"]);
    for k in ENCODER_KEYS {
        let got = store.tensor(k).unwrap().unwrap();
        assert_eq!(
            bits(&got),
            bits(c.get(&format!("module.{k}")).unwrap()),
            "{k}"
        );
    }
    let text = r.to_string();
    assert!(
        text.starts_with("6 loaded, 2 missing, 1 unused, 1 skipped"),
        "{text}"
    );

    let c = read_checkpoint(&pth("checkpoint.pth")).unwrap();
    let r = import_into(&cnn_store(64), &c, &table).unwrap();
    assert_eq!((r.loaded.len(), r.missing.len()), (6, 2));
    assert!(r.unused.is_empty(), "{r}");
}

#[test]
fn bad_input_errors_name_the_file_and_key() {
    let dir = tempfile::tempdir().unwrap();
    let e = read_checkpoint(&dir.path().join("absent.pth")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("absent.pth"), "{e}");

    let bytes = std::fs::read(pth("checkpoint.pth")).unwrap();
    let cut = dir.path().join("truncated.pth");
    std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
    let e = read_checkpoint(&cut).unwrap_err();
    assert!(matches!(e, Error::Checkpoint { .. }), "{e}");
    assert!(e.to_string().contains("truncated.pth"), "{e}");
    assert!(e.to_string().contains("truncated or corrupt"), "{e}");
    let legacy = dir.path().join("legacy.pth");
    std::fs::write(&legacy, b"\x80\x02\x8a\x0al\xfc\x9cF\xf9 j\xa8P\x19.").unwrap();
    let e = read_checkpoint(&legacy).unwrap_err();
    assert!(e.to_string().contains("torch < 1.6"), "{e}");

    let c = read_checkpoint(&pth("checkpoint.pth")).unwrap();
    let store = cnn_store(32);
    let e = import_into(&store, &c, &KeyTable::preset("xpoint").unwrap()).unwrap_err();
    let text = e.to_string();
    assert!(matches!(e, Error::SizeMismatch { .. }), "{text}");
    for needle in ["checkpoint.pth", "`encoder.3.bias`", "[64]", "[32]"] {
        assert!(text.contains(needle), "{needle} not in: {text}");
    }
    // Nothing was set: the batch norm keeps its initial weight of ones.
    let w = store.tensor("encoder.3.weight").unwrap().unwrap();
    assert_eq!(w.to_vec1::<f32>().unwrap(), vec![1.0; 32]);
}

#[test]
fn encoder_fixtures_pass_their_presets() {
    let Some(shared) = shared_dir("encoder_fixtures_pass_their_presets") else {
        return;
    };
    let enc = shared.join("fixtures/encoders");
    let swin = read_checkpoint(&enc.join("swinv2_xpoint/weights.safetensors")).unwrap();
    assert_eq!(swin.skipped.len(), 4, "{:?}", swin.skipped);
    let m = map_names(&swin, &KeyTable::preset("swinv2").unwrap()).unwrap();
    assert_eq!(
        m.skipped.len(),
        6,
        "index buffers and the two attention masks"
    );
    assert!(m
        .skipped
        .iter()
        .all(|k| k.ends_with("attn_mask") || k.ends_with("index")));
    assert!(m.tensors.iter().all(|(n, _)| swin.get(n).is_some()));

    // The segmentation checkpoint nests the encoder under `backbone.` beside its decode head.
    let vm = read_checkpoint(&enc.join("vmamba_xpoint_small/weights.safetensors")).unwrap();
    let mut wrapped = vm.clone();
    for (n, _) in &mut wrapped.tensors {
        *n = format!("backbone.{n}");
    }
    let head = vm.tensors[0].1.clone();
    wrapped
        .tensors
        .push(("decode_head.conv_seg.weight".into(), head));
    let m = map_names(&wrapped, &KeyTable::preset("vmamba").unwrap()).unwrap();
    assert_eq!(m.skipped, ["decode_head.conv_seg.weight"]);
    let mapped: Vec<&str> = m.tensors.iter().map(|(n, _)| n.as_str()).collect();
    assert_eq!(mapped, names(&vm));
}
