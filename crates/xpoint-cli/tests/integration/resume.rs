//! Kill and resume: `xpoint label`, `train`, `eval` and `ablate`, killed with SIGKILL at seeded
//! moments (at least three per command, some before the job's first durable output and some
//! after) and rerun, end with the files of an uninterrupted run: labels and reports equal,
//! weights and checkpoints bit-identical, no torn or temporary file left. One training test
//! uses a stochastic model (SwinV2 with drop path, the homography head with dropout).
//!
//! Every run of a test writes to the same path (the reference run's folder is moved aside),
//! so that paths recorded inside the outputs agree. What may differ is named in
//! [`normalise`]: timings, and the order of label lines.
#![cfg(unix)]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use crate::common::kill::{
    assert_same_outputs, json_without, kill_at_seeded_moments, run_killed, run_ok, sorted_lines,
    Ending, Trial,
};
use crate::common::pairs::{copy_pairs, synthetic_labels};
use crate::common::{root, s};

/// Kills per command.
const KILLS: usize = 3;

/// Runs `first` uninterrupted into `out` and keeps that as the reference; then, for seeded
/// moments, runs `first` afresh, kills it, reruns `again` (the command's resume) to the end
/// and compares `out` with the reference. `late` tells from a killed run's output whether the
/// kill came after its first durable output.
fn kill_and_resume(
    what: &str,
    seed: u64,
    out: &Path,
    first: &[String],
    again: &[String],
    late: &dyn Fn(&Path) -> bool,
) {
    let reference = out.with_file_name(format!("{what}-reference"));
    let span = run_ok(first);
    std::fs::rename(out, &reference).unwrap();
    let landed = kill_at_seeded_moments(what, seed, span, KILLS, |delay| {
        let _ = std::fs::remove_dir_all(out);
        if let Ending::Finished(took) = run_killed(first, delay) {
            return Trial::Finished(took);
        }
        let landed_late = late(out);
        run_ok(again);
        assert_same_outputs(&reference, out, &normalise);
        Trial::Landed(landed_late)
    });
    assert!(landed.len() >= KILLS);
}

/// What may differ between a resumed and an uninterrupted run, dropped: label lines are in
/// completion order (pairs finish in any order on parallel workers), so they compare as sorted
/// sets; `seconds` (metrics log, checkpoint state, ablation table) and the `*_ms` stage times
/// of reports are timings; `stages.json` holds only timings, and the last column of
/// `ablation.md` is the time.
fn normalise(rel: &Path, bytes: Vec<u8>) -> Vec<u8> {
    let name = rel.file_name().unwrap().to_string_lossy();
    match name.as_ref() {
        "metrics.jsonl" | "state.json" | "ablation.json" => json_without(&bytes, &["seconds"]),
        "report.json" => json_without(
            &bytes,
            &["detect_ms", "match_ms", "estimate_ms", "total_ms"],
        ),
        "report.pairs.jsonl" => json_without(&bytes, &["timings_ms"]),
        "stages.json" => Vec::new(),
        "ablation.md" => String::from_utf8(bytes)
            .unwrap()
            .lines()
            .map(|l| match l.trim_end_matches('|').rfind('|') {
                Some(i) => &l[..i],
                None => l,
            })
            .collect::<Vec<_>>()
            .join("\n")
            .into_bytes(),
        n if n.ends_with(".jsonl") => sorted_lines(&bytes),
        _ => bytes,
    }
}

/// Complete lines of a file (0 when absent).
fn lines(path: &Path) -> usize {
    std::fs::read(path).map_or(0, |b| b.iter().filter(|&&c| c == b'\n').count())
}

/// Whether a run folder holds a complete checkpoint.
fn has_checkpoint(run: &Path) -> bool {
    std::fs::read_dir(run.join("checkpoints")).is_ok_and(|d| {
        d.flatten().any(|e| {
            let p = e.path();
            p.extension().is_none_or(|x| x != "tmp") && p.join("state.json").is_file()
        })
    })
}

fn args(list: &[&str]) -> Vec<String> {
    list.iter().map(|a| a.to_string()).collect()
}

#[test]
fn label_killed_and_rerun_gives_the_same_labels() {
    let Some(shared) = xpoint_core::testutil::shared_dir("label kill and resume") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    copy_pairs(&shared, dir, 6);
    let config = dir.join("labels.yaml");
    std::fs::write(
        &config,
        "labels:\n  detector: { type: surf, hessian_threshold: 1500.0, fallback_threshold: 300.0 }\n  \
         acceptance: { type: gaussian_product, kernel_size: 3 }\n  num_homographies: 3\n  min_count: 2\n",
    )
    .unwrap();
    let out = dir.join("out");
    let labels = out.join("labels.jsonl");
    let cmd = args(&[
        "label",
        "--config",
        s(&config),
        "--data",
        s(&dir.join("data")),
        "--out",
        s(&labels),
        "--quiet",
    ]);
    // Late: at least one pair written after the header.
    kill_and_resume("label", 1, &out, &cmd, &cmd, &|o| {
        lines(&o.join("labels.jsonl")) > 1
    });
}

/// A `train` run killed and resumed with `--resume`; `late`: after the first checkpoint.
fn train_kill_and_resume(what: &str, seed: u64, config: &str, steps: usize) {
    let Some(shared) = xpoint_core::testutil::shared_dir(what) else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let names = copy_pairs(&shared, dir, 4);
    synthetic_labels(dir, &names);
    std::fs::write(dir.join("config.yaml"), config).unwrap();
    let out = dir.join("run");
    let p = |name: &str| dir.join(name).to_str().unwrap().to_string();
    let first: Vec<String> = [
        "train",
        "--config",
        &p("config.yaml"),
        "--labels",
        &p("labels.jsonl"),
        "--data",
        &p("data"),
        "--out",
        &p("run"),
        "--steps",
        &steps.to_string(),
        "--quiet",
    ]
    .iter()
    .map(|a| a.to_string())
    .collect();
    let mut again = first.clone();
    again.push("--resume".into());
    kill_and_resume(what, seed, &out, &first, &again, &|o| has_checkpoint(o));
    assert!(dir
        .join(format!("{what}-reference/final.safetensors"))
        .is_file());
}

#[test]
fn train_killed_and_resumed_gives_bit_identical_weights() {
    let config = "
model:
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 2, crop: [64, 64], lr: 0.001, checkpoint_every: 10, keep_checkpoints: 2 }
";
    train_kill_and_resume("train", 2, config, 40);
}

/// SwinV2 with drop path, the hard label assignment and the homography head's dropout: every
/// stochastic part of a training pass.
#[test]
fn a_stochastic_model_killed_and_resumed_gives_bit_identical_weights() {
    let config = "
model:
  encoder:
    type: swin_v2
    embed_dim: 16
    depths: [2, 2]
    num_heads: [2, 4]
    window_size: 4
    drop_path_rate: 0.3
  heads:
    interest_point: { type: cell65, hidden: 16, assignment: hard }
    descriptor: { type: dense, hidden: 16, dim: 16 }
    homography: { type: cost_volume, channels: [8, 8], hidden: 16, dropout: 0.5, crop: [64, 64] }
train: { batch_size: 4, crop: [64, 64], lr: 0.001, checkpoint_every: 2, keep_checkpoints: 2 }
";
    train_kill_and_resume("stochastic", 3, config, 16);
}

#[test]
fn eval_killed_and_rerun_gives_the_same_report() {
    let Some(shared) = xpoint_core::testutil::shared_dir("eval kill and resume") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let set = dir.join("set.json");
    let data = shared.join("data/roadscene/train");
    run_ok(&args(&[
        "make-test-set",
        "--data",
        s(&data),
        "--out",
        s(&set),
        "--count",
        "16",
        "--seed",
        "1",
        "--skip-small",
    ]));
    let surf = root().join("configs/surf-magsac.yaml");
    let out = dir.join("eval");
    let cmd = args(&[
        "eval",
        "--config",
        s(&surf),
        "--test-set",
        s(&set),
        "--out",
        s(&out),
        "--quiet",
    ]);
    // Late: a pair's result in the cache after its header.
    kill_and_resume("eval", 4, &out, &cmd, &cmd, &|o| {
        lines(&o.join("report.pairs.jsonl")) > 1
    });
}

#[test]
fn ablate_killed_and_rerun_gives_the_same_rows() {
    let Some(shared) = xpoint_core::testutil::shared_dir("ablate kill and resume") else {
        return;
    };
    let tmp = tempfile::tempdir().unwrap();
    let dir = tmp.path();
    let src = shared.join("data/roadscene/train");
    let data = dir.join("data");
    // Pairs at least 256 px high, so that test crops fit (as in ablate.rs).
    for m in ["vis", "ir"] {
        std::fs::create_dir_all(data.join(m)).unwrap();
        for n in [
            "FLIR_00006.jpg",
            "FLIR_00018.jpg",
            "FLIR_00060.jpg",
            "FLIR_00233.jpg",
            "FLIR_00288.jpg",
        ] {
            std::fs::copy(src.join(m).join(n), data.join(m).join(n)).unwrap();
        }
    }
    // The Base row with a tiny CNN: all three stages in seconds.
    let rows = dir.join("rows");
    std::fs::create_dir_all(&rows).unwrap();
    std::fs::write(
        rows.join("base.yaml"),
        "labels:
  detector: { type: surf, hessian_threshold: 1500.0, fallback_threshold: 300.0, truncate_input: true }
  acceptance: { type: gaussian_product, kernel_size: 3 }
model:
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { lr: 1.0e-3, checkpoint_every: 4, keep_checkpoints: 2 }
infer:
  detector: { type: learned, detection_threshold: 0.015, nms_size: 8 }
  matcher: { type: mnn, metric: l2, cross_check: true }
  rejector: { type: magsac, threshold: 2.0, plausible: null }
",
    )
    .unwrap();
    let out: PathBuf = dir.join("runs");
    let cmd = args(&[
        "ablate",
        s(&rows),
        "--data",
        s(&data),
        "--out",
        s(&out),
        "--rows",
        "base",
        "--steps",
        "12",
        "--train-pairs",
        "3",
        "--views",
        "2",
        "--test-fraction",
        "0.4",
        "--quiet",
    ]);
    // Late: training has checkpointed (labels done); early: labels or the first steps.
    kill_and_resume("ablate", 5, &out, &cmd, &cmd, &|o| {
        has_checkpoint(&o.join("base/train"))
    });
}
