//! The model assembled from YAML (encoder + heads in one store) and the learned detector,
//! against the reference XPoint CNN (fixtures/networks/xpoint_cnn): the same keypoints and
//! descriptors as the reference's extraction, and batch-norm statistics per spectrum.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use xpoint_nn::Mode;

use candle_core::{DType, Device, Tensor};
use xpoint_core::{BuildContext, Detector, Image};
use xpoint_model::{LearnedDetector, XPointModel};
use xpoint_tests as _;
use xpoint_train::config::ExperimentConfig;

fn networks(test: &str) -> Option<PathBuf> {
    Some(xpoint_core::testutil::shared_dir(test)?.join("fixtures/networks"))
}

fn load(path: impl AsRef<Path>) -> HashMap<String, Tensor> {
    candle_core::safetensors::load(path, &Device::Cpu).unwrap()
}

use xpoint_nn::testutil::max_abs;

const CNN: &str = "
model:
  encoder: { type: cnn }
  heads:
    interest_point: { type: cell65 }
    descriptor: { type: dense }
infer:
  detector: { type: learned }
";

fn config() -> ExperimentConfig {
    ExperimentConfig::from_yaml_str(CNN, "xpoint-cnn test").unwrap()
}

#[test]
fn the_model_from_yaml_has_every_reference_key_in_one_store() {
    let cfg = config();
    let model = XPointModel::build(cfg.model.as_ref().unwrap(), &BuildContext::default()).unwrap();
    let names = model.store().names().unwrap();
    assert!(names.iter().any(|n| n.starts_with("encoder.")));
    assert!(names
        .iter()
        .any(|n| n.starts_with("detector_head_convolutions.")));
    assert!(names
        .iter()
        .any(|n| n.starts_with("descriptor_head_convolutions.")));
    let Some(dir) = networks("model key set") else {
        return;
    };
    let weights = load(dir.join("xpoint_cnn").join("weights.safetensors"));
    let mut want: Vec<String> = weights
        .keys()
        .filter(|k| !k.ends_with("num_batches_tracked"))
        .cloned()
        .collect();
    want.sort();
    assert_eq!(names, want);
}

#[test]
fn learned_detector_matches_the_reference_extraction() {
    let Some(dir) = networks("learned detector parity") else {
        return;
    };
    let mut cfg = config();
    cfg.set_weights(&dir.join("xpoint_cnn").join("weights.safetensors"))
        .unwrap();
    let det = cfg.build_detector(&BuildContext::default()).unwrap();
    let io = load(dir.join("xpoint_cnn").join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let x = &io[&format!("input.{s}")];
        let (_, _, h, w) = x.dims4().unwrap();
        let img =
            Image::from_gray(w, h, x.flatten_all().unwrap().to_vec1::<f32>().unwrap()).unwrap();
        let f = det.detect(&img).unwrap();
        let want = io[&format!("{s}.keypoints_015")].to_vec2::<i64>().unwrap();
        let got: Vec<Vec<i64>> = f
            .keypoints
            .iter()
            .map(|k| vec![k.y as i64, k.x as i64])
            .collect();
        assert_eq!(got, want, "{s}");
        let d = f.descriptors.as_ref().unwrap();
        let got = Tensor::from_slice(d.as_slice(), (d.len(), d.dim()), &Device::Cpu).unwrap();
        let diff = max_abs(&got, &io[&format!("{s}.kp_desc_015")]);
        println!(
            "{s}: {} keypoints identical, descriptors max |Δ| {diff:e}",
            want.len()
        );
        assert!(diff <= 1e-5);
    }
}

#[test]
fn odd_sized_images_are_padded_and_keypoints_stay_inside() {
    let cfg = config();
    let model = XPointModel::build(cfg.model.as_ref().unwrap(), &BuildContext::default()).unwrap();
    let det = LearnedDetector::new(std::sync::Arc::new(model), Default::default());
    let (w, h) = (45, 37);
    let data: Vec<f32> = (0..w * h)
        .map(|i| ((i * 7919) % 251) as f32 / 250.0)
        .collect();
    let f = det.detect(&Image::from_gray(w, h, data).unwrap()).unwrap();
    assert!(!f.keypoints.is_empty());
    assert!(f
        .keypoints
        .iter()
        .all(|k| k.x >= 0.0 && k.y >= 0.0 && (k.x as usize) < w && (k.y as usize) < h));
    let tiny = Image::from_gray(5, 5, vec![0.5; 25]).unwrap();
    let err = det.detect(&tiny).unwrap_err().to_string();
    assert!(err.contains("too small"), "{err}");
}

#[test]
fn a_pair_runs_each_spectrum_with_its_own_batch_statistics() {
    let cfg = config();
    let model = XPointModel::build(cfg.model.as_ref().unwrap(), &BuildContext::default()).unwrap();
    let dev = Device::Cpu;
    let a = xpoint_nn::seeded_uniform(1, 0f32, 1.0, (2, 1, 32, 32)).unwrap();
    let b = (xpoint_nn::seeded_uniform(2, 0f32, 1.0, (2, 1, 32, 32)).unwrap() * 3.0).unwrap();
    let pair = model.forward_pair(&a, &b, Mode::train(0)).unwrap();
    let alone = model.forward_t(&b, Mode::train(0)).unwrap();
    // The second spectrum's outputs do not depend on the first's batch.
    assert!(max_abs(&pair.second.logits, &alone.logits) < 1e-5);
    let joint = model
        .forward_t(&Tensor::cat(&[&a, &b], 0).unwrap(), Mode::train(0))
        .unwrap()
        .logits
        .narrow(0, 2, 2)
        .unwrap();
    assert!(
        max_abs(&pair.second.logits, &joint) > 1e-3,
        "stats were shared"
    );
    assert!(pair.homography.is_none());
    let bad = Tensor::zeros((1, 1, 30, 32), DType::F32, &dev).unwrap();
    assert!(model.forward_t(&bad, Mode::Eval).is_err());
    assert!(model.forward_pair(&a, &bad, Mode::Eval).is_err());
}

#[test]
fn missing_weights_are_a_config_error() {
    let err = config()
        .build_detector(&BuildContext::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("infer.detector") && err.contains("weights"),
        "{err}"
    );
    // Weights are for the learned detector only.
    let mut classical = ExperimentConfig::from_yaml_str("", "default").unwrap();
    let err = classical
        .set_weights(Path::new("w.safetensors"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("rift2") && err.contains("w.safetensors"),
        "{err}"
    );
}

const SUPERPOINT: &str = "
model:
  encoder: { type: cnn, reflection_pad: false, batch_norm: false }
  heads:
    interest_point: { type: cell65, reflection_pad: false, batch_norm: false, final_batch_norm: false }
    descriptor: { type: dense, reflection_pad: false, batch_norm: false, final_batch_norm: false }
";

#[test]
fn superpoint_loads_through_its_key_table_and_matches() {
    use xpoint_nn::checkpoint::{import_into, read_checkpoint, KeyTable};
    let cfg = ExperimentConfig::from_yaml_str(SUPERPOINT, "superpoint test").unwrap();
    let model = XPointModel::build(cfg.model.as_ref().unwrap(), &BuildContext::default()).unwrap();
    let Some(shared) = xpoint_core::testutil::shared_dir("superpoint parity") else {
        return;
    };
    let dir = shared.join("fixtures/encoders/superpoint");
    let ckpt = read_checkpoint(&dir.join("weights.safetensors")).unwrap();
    let report = import_into(
        model.store(),
        &ckpt,
        &KeyTable::preset("superpoint").unwrap(),
    )
    .unwrap();
    assert!(
        report.missing.is_empty() && report.unused.is_empty(),
        "{report}"
    );
    assert_eq!(report.loaded.len(), 24);
    let io = load(dir.join("io.safetensors"));
    for mode in [Mode::Eval, Mode::train(0)] {
        let out = model.forward_t(&io["input"], mode).unwrap();
        let want = &io["output"];
        let logits = want.narrow(1, 0, 65).unwrap();
        let d = max_abs(&out.logits, &logits);
        let raw = max_abs(&out.descriptors, &io["act.convDb"]);
        let norm = max_abs(&out.descriptors, &want.narrow(1, 65, 256).unwrap());
        println!("superpoint ({mode:?}): logits |Δ| {d:e}, descriptors |Δ| {norm:e} (raw {raw:e})");
        assert!(d <= 1e-4, "logits {d}");
        assert!(norm <= 1e-4, "descriptors {norm}");
    }
}

/// `type: learned` without a `model` of its own runs the experiment's `model` section: the
/// same keypoints and descriptors as with that section written into the detector, bit for
/// bit, on the shipped thermal image with the shipped weights.
#[test]
fn the_learned_detector_runs_the_model_section() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let configs = root.join("configs");
    let shipped_path = configs.join("xpoint-visir.yaml");
    let shipped = ExperimentConfig::from_file(&shipped_path).unwrap();
    let doc: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&std::fs::read_to_string(&shipped_path).unwrap()).unwrap();
    let det = &doc["infer"]["detector"];
    let explicit = format!(
        "infer:\n  detector:\n    type: learned\n    model: {}\n    weights: {}\n    \
         detection_threshold: {}\n    nms_size: {}\n",
        serde_json::to_string(&doc["model"]).unwrap(),
        serde_json::to_string(&det["weights"]).unwrap(),
        serde_json::to_string(&det["detection_threshold"]).unwrap(),
        serde_json::to_string(&det["nms_size"]).unwrap(),
    );
    let explicit = ExperimentConfig::from_yaml_str_at(&explicit, configs.join("explicit.yaml"))
        .unwrap_or_else(|e| panic!("{e}\n{explicit}"));
    let ctx = BuildContext {
        base_dir: Some(configs.clone()),
        ..BuildContext::default()
    };
    let image = Image::load(root.join("data/thermal-optical/thermal.png")).unwrap();
    let a = shipped
        .build_detector(&ctx)
        .unwrap()
        .detect(&image)
        .unwrap();
    let b = explicit
        .build_detector(&ctx)
        .unwrap()
        .detect(&image)
        .unwrap();
    assert!(a.len() > 100, "{} keypoints", a.len());
    assert_eq!(a, b);
    // The registered form checks its own values.
    let bad = "infer:\n  detector: { type: learned, model: { encoder: { type: cnn }, heads: \
               { interest_point: { type: cell65 }, descriptor: { type: dense } } }, \
               weights: w.safetensors, detection_threshold: 2.0 }\n";
    let e = ExperimentConfig::from_yaml_str(bad, "bad.yaml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("infer.detector") && e.contains("detection_threshold"),
        "{e}"
    );
    // Without a model anywhere, the error says where one goes.
    let none = "infer:\n  detector: { type: learned, weights: w.safetensors }\n";
    let e = ExperimentConfig::from_yaml_str(none, "none.yaml")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("infer.detector") && e.contains("`model` section"),
        "{e}"
    );
}
