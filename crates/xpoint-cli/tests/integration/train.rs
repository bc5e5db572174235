//! `xpoint train` end to end on four roadscene pairs and a tiny CNN: a run stopped after N
//! steps resumes to 2N, continuing the step counter and the metrics log.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::Command;

const CONFIG: &str = "
model:
  encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
  heads:
    interest_point: { type: cell65, hidden: 16 }
    descriptor: { type: dense, hidden: 16, dim: 16 }
train: { batch_size: 2, crop: [64, 64], lr: 0.001, checkpoint_every: 2, keep_checkpoints: 2 }
";

fn train(dir: &Path, extra: &[&str]) -> String {
    let p = |s: &str| dir.join(s).to_str().unwrap().to_string();
    let mut args = vec![
        "train".to_string(),
        "--config".into(),
        p("config.yaml"),
        "--labels".into(),
        p("labels.jsonl"),
        "--data".into(),
        p("data"),
        "--out".into(),
        p("run"),
        "--quiet".into(),
    ];
    args.extend(extra.iter().map(|s| s.to_string()));
    let o = Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args(&args)
        .output()
        .unwrap();
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(o.status.success(), "xpoint train failed: {text}");
    text
}

fn steps_logged(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["step"]
                .as_u64()
                .unwrap()
        })
        .collect()
}

/// Four roadscene pairs with synthetic labels and the tiny config in `dir`.
fn setup(shared: &Path, dir: &Path) {
    let names = crate::common::pairs::copy_pairs(shared, dir, 4);
    crate::common::pairs::synthetic_labels(dir, &names);
    std::fs::write(dir.join("config.yaml"), CONFIG).unwrap();
}

/// A temporary folder set up by [`setup`]; `None` (skip) without the shared data.
fn prepared() -> Option<tempfile::TempDir> {
    let shared = xpoint_core::testutil::shared_dir("train CLI")?;
    let tmp = tempfile::tempdir().unwrap();
    setup(&shared, tmp.path());
    Some(tmp)
}

#[test]
fn a_stopped_run_resumes_and_continues_its_steps_and_metrics() {
    let Some(tmp) = prepared() else {
        return;
    };
    let (dir, run) = (tmp.path(), tmp.path().join("run"));

    let out = train(dir, &["--steps", "3"]);
    assert!(out.contains("step 3 of 3"), "{out}");
    assert_eq!(steps_logged(&run), vec![1, 2, 3]);
    assert!(run.join("config.yaml").is_file() && run.join("final.safetensors").is_file());
    assert!(run.join("checkpoints/step-00000003/state.json").is_file());

    let out = train(dir, &["--steps", "6", "--resume"]);
    assert!(out.contains("step 6 of 6 (from 3)"), "{out}");
    assert_eq!(steps_logged(&run), vec![1, 2, 3, 4, 5, 6]);
    assert!(run.join("loss.png").is_file());
    let kept: Vec<_> = std::fs::read_dir(run.join("checkpoints"))
        .unwrap()
        .collect();
    assert_eq!(kept.len(), 2);
    let resolved = std::fs::read_to_string(run.join("config.yaml")).unwrap();
    assert!(resolved.contains("steps: 6"), "{resolved}");
}

#[test]
fn ctrl_c_checkpoints_and_the_run_resumes_from_there() {
    let Some(tmp) = prepared() else {
        return;
    };
    let (dir, run) = (tmp.path(), tmp.path().join("run"));
    let p = |s: &str| dir.join(s).to_str().unwrap().to_string();
    let child = Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args([
            "train",
            "--config",
            &p("config.yaml"),
            "--labels",
            &p("labels.jsonl"),
        ])
        .args([
            "--data",
            &p("data"),
            "--out",
            &p("run"),
            "--quiet",
            "--steps",
            "100000",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let started = std::time::Instant::now();
    // Complete lines only: the log may be mid-write.
    let lines = || {
        std::fs::read_to_string(run.join("metrics.jsonl")).map_or(0, |t| t.matches('\n').count())
    };
    while lines() < 2 {
        assert!(
            started.elapsed().as_secs() < 120,
            "no training steps logged"
        );
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
    let sent = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(sent.success());
    let o = child.wait_with_output().unwrap();
    let text = String::from_utf8_lossy(&o.stderr).to_string();
    assert_eq!(o.status.code(), Some(130), "{text}");
    assert!(
        text.contains("interrupted") && text.contains("stopped: step"),
        "{text}"
    );
    let done = steps_logged(&run).len();
    let ckpt = run.join(format!("checkpoints/step-{done:08}/state.json"));
    assert!(ckpt.is_file(), "no checkpoint at step {done}: {text}");
    assert!(!run.join("final.safetensors").exists());

    let out = train(dir, &["--steps", &(done + 1).to_string(), "--resume"]);
    assert!(out.contains(&format!("(from {done})")), "{out}");
    assert_eq!(steps_logged(&run).len(), done + 1);
}
