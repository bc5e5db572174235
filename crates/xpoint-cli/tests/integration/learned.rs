//! The learned pipeline from the command line: `configs/xpoint-cnn.yaml` with `--weights`
//! (the reference CNN's fixture weights) in `detect` and `register`, and its errors.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{root, s, text, xpoint};

use std::path::PathBuf;

fn weights(test: &str) -> Option<PathBuf> {
    Some(
        xpoint_core::testutil::shared_dir(test)?
            .join("fixtures/networks/xpoint_cnn/weights.safetensors"),
    )
}

#[test]
fn detect_and_register_with_the_cnn_model() {
    let Some(w) = weights("learned detect/register") else {
        return;
    };
    let cfg = root().join("configs/xpoint-cnn.yaml");
    let dir = tempfile::tempdir().unwrap();
    // A 160×128 crop keeps the debug-build forward passes short.
    let img = dir.path().join("crop.png");
    image::open(root().join("data/thermal-optical/visible.png"))
        .unwrap()
        .crop_imm(200, 150, 160, 128)
        .save(&img)
        .unwrap();
    let out = dir.path().join("f.json");
    let o = xpoint(&[
        "detect",
        s(&img),
        "--out",
        s(&out),
        "--config",
        s(&cfg),
        "--weights",
        s(&w),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(&out).unwrap()).unwrap();
    assert_eq!(v["descriptor_dim"], 256);
    let kps = v["keypoints"].as_array().unwrap();
    assert!(kps.len() > 50, "{} keypoints", kps.len());
    assert!(kps[0]["x"].is_number() && kps[0]["y"].is_number());

    // The fixture weights are a seeded random initialisation: every cell fires and the
    // descriptors are nearly constant, so registration may fail; the outputs must be there.
    let reg = dir.path().join("reg");
    let o = xpoint(&[
        "register",
        s(&img),
        s(&img),
        "--out",
        s(&reg),
        "--config",
        s(&cfg),
        "--weights",
        s(&w),
    ]);
    assert!(matches!(o.status.code(), Some(0 | 2)), "{}", text(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(reg.join("homography.json")).unwrap()).unwrap();
    assert!(v["matches"].as_u64().unwrap() > 50, "{v}");
    assert!(v["H"].is_array() || v["reason"].is_string(), "{v}");
    for f in ["matches.png", "config.yaml"] {
        assert!(reg.join(f).is_file(), "{f}");
    }
}

#[test]
fn weights_errors_name_the_problem() {
    let img = root().join("data/thermal-optical/visible.png");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("f.json");
    // --weights with the classical default.
    let o = xpoint(&[
        "detect",
        s(&img),
        "--out",
        s(&out),
        "--weights",
        "w.safetensors",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("type: learned"), "{}", text(&o));
    // A model config without weights.
    let cfg = root().join("configs/xpoint-cnn.yaml");
    let o = xpoint(&["detect", s(&img), "--out", s(&out), "--config", s(&cfg)]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("infer.detector") && t.contains("--weights"),
        "{t}"
    );
    // A missing weights file.
    let missing = dir.path().join("nope.safetensors");
    let o = xpoint(&[
        "detect",
        s(&img),
        "--out",
        s(&out),
        "--config",
        s(&cfg),
        "--weights",
        s(&missing),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("nope.safetensors"), "{}", text(&o));
    assert!(!text(&o).contains("panicked"), "{}", text(&o));
}

#[test]
fn eval_runs_the_learned_pipeline() {
    let Some(w) = weights("learned eval") else {
        return;
    };
    let shared = xpoint_core::testutil::shared_dir("learned eval").unwrap();
    let data = shared.join("data/roadscene/train");
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("set.json");
    let o = xpoint(&[
        "make-test-set",
        "--data",
        s(&data),
        "--out",
        s(&set),
        "--count",
        "2",
        "--seed",
        "3",
        "--skip-small",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let cfg = root().join("configs/xpoint-cnn.yaml");
    let out = dir.path().join("run");
    let o = xpoint(&[
        "eval",
        "--config",
        s(&cfg),
        "--test-set",
        s(&set),
        "--out",
        s(&out),
        "--weights",
        s(&w),
        "--quiet",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("report.json")).unwrap()).unwrap();
    assert!(r.to_string().contains("repeatability"), "{r}");
    assert!(out.join("accuracy.png").is_file());
}

#[test]
fn the_shipped_visir_config_runs_the_learned_pipeline_with_no_other_argument() {
    let dir = tempfile::tempdir().unwrap();
    // 256² crops keep the debug-build forward passes short.
    let crop = |name: &str| {
        let p = dir.path().join(format!("{name}.png"));
        image::open(
            root()
                .join("data/infrared-optical")
                .join(format!("{name}.jpg")),
        )
        .unwrap()
        .crop_imm(100, 60, 256, 256)
        .save(&p)
        .unwrap();
        p
    };
    let (a, b) = (crop("infrared"), crop("optical"));
    let out = dir.path().join("reg");
    let cfg = root().join("configs/xpoint-visir.yaml");
    let o = xpoint(&[
        "register",
        s(&a),
        s(&b),
        "--out",
        s(&out),
        "--config",
        s(&cfg),
    ]);
    assert!(matches!(o.status.code(), Some(0 | 2)), "{}", text(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(out.join("homography.json")).unwrap()).unwrap();
    // The trained detector fires on structure, not on every cell (1024 cells here).
    let kps = v["keypoints"][0].as_u64().unwrap();
    assert!((50..1024).contains(&kps), "{v}");
    assert!(v["matches"].as_u64().unwrap() > 20, "{v}");
    let resolved = std::fs::read_to_string(out.join("config.yaml")).unwrap();
    assert!(resolved.contains("xpoint-visir.safetensors"), "{resolved}");
}

/// A tiny model with an encoder per spectrum, trained with same- and cross-spectrum pairs.
const MULTISPECTRAL: &str = "
model:
  multispectral: true
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 2, crop: [64, 64], lr: 0.001, random_pairs: true }
";

/// `model.multispectral: true` end to end: a step of training, then `register` with its
/// weights (the first image through the optical encoder, the second through the thermal
/// one), `detect --thermal`; the same weights under a shared-encoder config are refused,
/// naming the keys.
#[test]
fn train_and_register_with_a_multispectral_model() {
    let Some(shared) = xpoint_core::testutil::shared_dir("multispectral register") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let names = crate::common::pairs::copy_pairs(&shared, dir, 2);
    crate::common::pairs::synthetic_labels(dir, &names);
    let cfg = dir.join("config.yaml");
    std::fs::write(&cfg, MULTISPECTRAL).unwrap();
    let (labels, data, run) = (dir.join("labels.jsonl"), dir.join("data"), dir.join("run"));
    let o = xpoint(&[
        "train",
        "--config",
        s(&cfg),
        "--labels",
        s(&labels),
        "--data",
        s(&data),
        "--out",
        s(&run),
        "--quiet",
        "--steps",
        "1",
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let w = run.join("final.safetensors");
    let a = data.join("vis").join(&names[0]);
    let b = data.join("ir").join(&names[0]);
    let register = |cfg: &std::path::Path, out: &std::path::Path| {
        xpoint(&[
            "register",
            s(&a),
            s(&b),
            "--out",
            s(out),
            "--config",
            s(cfg),
            "--weights",
            s(&w),
        ])
    };
    let reg = dir.join("reg");
    let o = register(&cfg, &reg);
    assert!(matches!(o.status.code(), Some(0 | 2)), "{}", text(&o));
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(reg.join("homography.json")).unwrap()).unwrap();
    assert!(v["H"].is_array() || v["reason"].is_string(), "{v}");
    let resolved = std::fs::read_to_string(reg.join("config.yaml")).unwrap();
    assert!(resolved.contains("multispectral: true"), "{resolved}");

    // `detect --thermal` runs the thermal encoder, by default the optical one.
    let detect = |extra: &[&str], out: &std::path::Path| {
        let mut args = vec!["detect", s(&b), "--out", s(out), "--config", s(&cfg)];
        args.extend(["--weights", s(&w)]);
        args.extend(extra);
        let o = xpoint(&args);
        assert!(o.status.success(), "{}", text(&o));
        let v: serde_json::Value = serde_json::from_slice(&std::fs::read(out).unwrap()).unwrap();
        v["descriptors"].clone()
    };
    let optical = detect(&[], &dir.join("optical.json"));
    let thermal = detect(&["--thermal"], &dir.join("thermal.json"));
    assert!(optical.is_array() && optical != thermal);

    let single = dir.join("single.yaml");
    let text_of = MULTISPECTRAL.replace("multispectral: true", "multispectral: false");
    std::fs::write(&single, text_of).unwrap();
    let o = register(&single, &dir.join("reg-single"));
    common::assert_clear_failure(&o, &["encoder.", "encoder_optical.", "multispectral: true"]);
}
