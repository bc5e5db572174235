//! Limits that protect the machine: `xpoint train` refuses a batch and crop whose step would
//! not fit in the available memory, before it writes anything, with the estimate and the way
//! out in its message.
//!
//! Linux only: elsewhere the available memory is unknown and the check is skipped.
#![cfg(target_os = "linux")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common::pairs::{copy_pairs, synthetic_labels};
use crate::common::{assert_clear_failure, s, xpoint};

/// A batch of 100 000 pairs of 512² crops: petabytes of activations, more than any machine.
#[test]
fn train_refuses_a_step_too_big_for_the_memory() {
    // Without it the check is skipped, and the test would start the enormous step.
    if xpoint_train::train::available_memory().is_none() {
        return;
    }
    let Some(shared) = xpoint_core::testutil::shared_dir("train memory check") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let names = copy_pairs(&shared, dir, 2);
    synthetic_labels(dir, &names);
    let config = dir.join("config.yaml");
    std::fs::write(
        &config,
        "model:
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 100000, crop: [512, 512], steps: 1 }
",
    )
    .unwrap();
    let run = dir.join("run");
    let o = xpoint(&[
        "train",
        "--config",
        s(&config),
        "--labels",
        s(&dir.join("labels.jsonl")),
        "--data",
        s(&dir.join("data")),
        "--out",
        s(&run),
    ]);
    assert_clear_failure(
        &o,
        &[
            "train.batch_size 100000",
            "train.crop [512, 512]",
            "GB per training step",
            "GB available",
            "train.accumulate",
            "train.memory_check: false",
        ],
    );
    assert!(!run.exists(), "a refused run wrote {}", run.display());
}
