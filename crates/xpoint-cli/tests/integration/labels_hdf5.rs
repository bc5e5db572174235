//! Labels in the reference's HDF5 layout, both ways, on the h5py-made fixtures of
//! `tests/fixtures/reference-hdf5`: `xpoint label --out LABELS.h5` writes and resumes it, and
//! `xpoint train` trains from the reference's label file on the reference's pair file.
#![cfg(feature = "hdf5")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use crate::common::{assert_clear_failure, root, s, text, xpoint};
use xpoint_train::labels::read_labels;

fn fixture(name: &str) -> PathBuf {
    root().join("tests/fixtures/reference-hdf5").join(name)
}

const LABELS: &str = "labels:
  detector: { type: surf, hessian_threshold: 50.0 }
  acceptance: { type: proposed_window }
  num_homographies: 2
  min_count: 1
";

fn label(config: &Path, out: &Path, extra: &[&str]) -> String {
    let data = fixture("pairs.h5");
    let mut args = vec![
        "label",
        "--config",
        s(config),
        "--data",
        s(&data),
        "--out",
        s(out),
        "--quiet",
    ];
    args.extend(extra);
    let o = xpoint(&args);
    assert!(o.status.success(), "{}", text(&o));
    text(&o)
}

#[test]
fn label_writes_the_reference_layout_and_resumes_it() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let config = dir.join("labels.yaml");
    std::fs::write(&config, LABELS).unwrap();
    std::fs::write(dir.join("later.txt"), "scene_002\n").unwrap();
    let h5 = dir.join("out/labels.h5");
    let t = label(&config, &h5, &["--exclude", s(&dir.join("later.txt"))]);
    assert!(t.contains("2 labelled"), "{t}");
    assert_eq!(read_labels(&h5).unwrap().len(), 2);
    // The rerun over the whole set adds the third pair and skips the two in the file.
    let t = label(&config, &h5, &[]);
    assert!(
        t.contains("1 labelled") && t.contains("2 already done"),
        "{t}"
    );
    // Same labels as the JSON-lines output of the same settings, sizes included.
    let jsonl = dir.join("out/labels.jsonl");
    label(&config, &jsonl, &[]);
    let (a, b) = (read_labels(&h5).unwrap(), read_labels(&jsonl).unwrap());
    assert_eq!(a.header(), b.header());
    assert_eq!(a.iter().collect::<Vec<_>>(), b.iter().collect::<Vec<_>>());
    assert!(a.iter().any(|p| !p.first.is_empty()), "no labels at all");
    let mut left: Vec<String> = std::fs::read_dir(dir.join("out"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    left.sort();
    let want = [
        "labels.h5",
        "labels.h5.config.yaml",
        "labels.jsonl",
        "labels.jsonl.config.yaml",
    ];
    assert_eq!(left, want);
    // Other settings are refused rather than mixed into the file.
    std::fs::write(&config, format!("{LABELS}  seed: 7\n")).unwrap();
    let o = xpoint(&[
        "label",
        "--config",
        s(&config),
        "--data",
        s(&fixture("pairs.h5")),
        "--out",
        s(&h5),
        "--quiet",
    ]);
    assert_clear_failure(&o, &["labels.h5", "other settings"]);
}

const TRAIN: &str = "
model:
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 2, crop: [64, 64], lr: 0.001, checkpoint_every: 2, keep_checkpoints: 1 }
";

fn train(dir: &Path, config: &str, labels: &Path, data: &Path) -> std::process::Output {
    let cfg = dir.join("train.yaml");
    std::fs::write(&cfg, config).unwrap();
    let run = dir.join("run");
    let _ = std::fs::remove_dir_all(&run);
    xpoint(&[
        "train",
        "--config",
        s(&cfg),
        "--labels",
        s(labels),
        "--data",
        s(data),
        "--out",
        s(&run),
        "--steps",
        "2",
        "--quiet",
    ])
}

#[test]
fn train_runs_on_the_reference_label_and_pair_files() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let (labels, pairs) = (fixture("labels.h5"), fixture("pairs.h5"));
    let o = train(dir, TRAIN, &labels, &pairs);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("step 2 of 2"), "{}", text(&o));
    assert!(dir.join("run/final.safetensors").is_file());
    // The dataset options: raw thermal images, one image per sample, short sides upscaled.
    let more = TRAIN.replace(
        "keep_checkpoints: 1 }",
        "keep_checkpoints: 1, single_image: true, upscale_to: 96 }\ndata: { raw_thermal: true }",
    );
    let o = train(dir, &more, &labels, &pairs);
    assert!(o.status.success(), "{}", text(&o));
    let resolved = std::fs::read_to_string(dir.join("run/config.yaml")).unwrap();
    assert!(resolved.contains("raw_thermal: true") && resolved.contains("upscale_to: 96"));
}

#[test]
fn labels_of_other_images_are_a_clear_error() {
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    // The fixture's names on 40 × 30 images: labels at columns up to 87 cannot belong to them.
    let small = dir.join("small.h5");
    let img = xpoint_core::Image::filled(40, 30, 0.5).unwrap();
    let pairs: Vec<_> = ["scene_000", "scene_001", "scene_002"]
        .iter()
        .map(|n| xpoint_train::data::ImagePair {
            name: n.to_string(),
            first: img.clone(),
            second: img.clone(),
        })
        .collect();
    xpoint_train::data::Hdf5Pairs::create(&small, &pairs).unwrap();
    let o = train(dir, TRAIN, &fixture("labels.h5"), &small);
    assert_clear_failure(&o, &["pair scene_00", "outside", "40x30"]);
}
