//! The shipped ablation rows (`configs/ablation/`): one file per row of the paper's table,
//! each with the components its row names (fidelity §8), loading under both presets.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use serde_yaml_ng::Value;
use xpoint_train::ablation::{discover_rows, load_row, Preset, PAPER_ROWS};
use xpoint_train::eval::EvalProtocol;
use xpoint_train::ExperimentConfig;

fn ablation_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/ablation")
}

fn type_of<T: serde::Serialize + ?Sized>(c: &T) -> String {
    serde_json::to_value(c).unwrap()["type"]
        .as_str()
        .unwrap()
        .to_string()
}

/// (acceptance, base detector, encoder or classical detector, homography head)
fn columns(cfg: &ExperimentConfig) -> (Option<String>, Option<String>, String, bool) {
    let labels = cfg.labels.as_ref();
    let encoder = match &cfg.model {
        Some(m) => type_of(&m.encoder),
        None => type_of(&cfg.infer.detector),
    };
    (
        labels.map(|l| type_of(&l.acceptance)),
        labels.map(|l| type_of(&l.detector)),
        encoder,
        cfg.model
            .as_ref()
            .is_some_and(|m| m.heads.homography.is_some()),
    )
}

#[test]
fn one_file_per_paper_row_with_the_rows_components() {
    let rows = discover_rows(&ablation_dir(), None).unwrap();
    let stems: Vec<&str> = rows.iter().map(|(s, _)| s.as_str()).collect();
    let paper: Vec<&str> = PAPER_ROWS.iter().map(|(s, _)| *s).collect();
    assert_eq!(stems, paper);
    let expected = [
        (None, None, "rift2", false),
        (Some("gaussian_product"), Some("surf"), "cnn", false),
        (Some("window"), Some("surf"), "cnn", false),
        (Some("proposed_window"), Some("surf"), "cnn", false),
        (Some("proposed_window"), Some("rift2"), "cnn", false),
        (Some("gaussian_product"), Some("surf"), "swin_v2", false),
        (Some("window"), Some("surf"), "swin_v2", false),
        (Some("window"), Some("surf"), "swin_v2", true),
        (Some("proposed_window"), Some("rift2"), "swin_v2", true),
        (Some("proposed_window"), Some("rift2"), "vmamba", true),
    ];
    for ((stem, path), (acc, det, enc, hom)) in rows.iter().zip(expected) {
        let cfg = load_row(path, &Preset::paper()).unwrap();
        let got = columns(&cfg);
        let want = (
            acc.map(String::from),
            det.map(String::from),
            enc.to_string(),
            hom,
        );
        assert_eq!(got, want, "row {stem}");
        // Measured as the reference's benchmark measures (spec §7.5).
        let protocol = cfg.eval.as_ref().map(|e| e.protocol);
        assert_eq!(protocol, Some(EvalProtocol::Reference), "row {stem}");
        if let Some(labels) = &cfg.labels {
            // The shipped export settings (fidelity §2.2), common to every learned row.
            assert_eq!(labels.num_homographies, 10, "row {stem}");
            assert_eq!(labels.detection_threshold, 0.015, "row {stem}");
        }
    }
}

#[test]
fn the_small_preset_resizes_training_and_the_homography_head_together() {
    for (stem, path) in discover_rows(&ablation_dir(), None).unwrap() {
        let cfg = load_row(&path, &Preset::small()).unwrap();
        let Some(model) = &cfg.model else {
            assert!(cfg.train.is_none(), "row {stem}");
            continue;
        };
        let train = cfg.train.as_ref().unwrap();
        assert_eq!(
            (train.steps, train.batch_size, train.crop),
            (Some(60), 2, [128, 128]),
            "row {stem}"
        );
        let labels = cfg.labels.as_ref().unwrap();
        assert_eq!((labels.num_homographies, labels.min_count), (3, 3));
        if let Some(head) = &model.heads.homography {
            let v: Value = serde_yaml_ng::to_value(head).unwrap();
            let crop: Vec<u64> = v["crop"]
                .as_sequence()
                .unwrap()
                .iter()
                .map(|x| x.as_u64().unwrap())
                .collect();
            assert_eq!(crop, [128, 128], "row {stem}");
        }
    }
}

#[test]
fn unknown_rows_and_bad_row_files_are_named() {
    let e = discover_rows(&ablation_dir(), Some(&["xp9".to_string()]))
        .unwrap_err()
        .to_string();
    assert!(e.contains("xp9") && e.contains("xpoint"), "{e}");
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("mine.yaml");
    std::fs::write(
        &p,
        "model:\n  encoder: { type: cnn }\n  heads:\n    interest_point: { type: cell65 }\n    \
         descriptor: { type: dense }\n",
    )
    .unwrap();
    let e = load_row(&p, &Preset::small()).unwrap_err().to_string();
    assert!(e.contains("mine.yaml") && e.contains("labels"), "{e}");
    std::fs::write(&p, "labels: { detector: { type: nope } }\n").unwrap();
    let e = load_row(&p, &Preset::small()).unwrap_err().to_string();
    assert!(e.contains("mine.yaml") && e.contains("nope"), "{e}");
}
