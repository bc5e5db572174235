//! `xpoint make-test-set` and `xpoint eval` end to end on four RoadScene pairs with SURF:
//! report, plot and examples exist, the numbers are fractions, a rerun resumes, and bad
//! input fails with a message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{assert_clear_failure, s, text, xpoint};

use std::path::{Path, PathBuf};

fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/surf-magsac.yaml")
}

fn fraction(v: &serde_json::Value, what: &str) {
    let x = v.as_f64().unwrap_or_else(|| panic!("{what} is {v}"));
    assert!((0.0..=1.0).contains(&x), "{what} = {x}");
}

#[test]
fn make_test_set_then_eval_and_compare() {
    let Some(shared) = xpoint_core::testutil::shared_dir("make_test_set_then_eval_and_compare")
    else {
        return;
    };
    let data = shared.join("data/roadscene/train");
    let surf = config();
    let dir = tempfile::tempdir().unwrap();
    let set = dir.path().join("set.json");
    let args = ["make-test-set", "--data", s(&data), "--out", s(&set)];
    let more = ["--count", "4", "--seed", "1", "--skip-small"];
    let o = xpoint(&[&args[..], &more[..]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let parsed: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&set).unwrap()).unwrap();
    assert_eq!(parsed["pairs"].as_array().unwrap().len(), 4);
    assert_eq!(parsed["pairs"][0]["crop"]["width"], 256);

    let out = dir.path().join("run");
    let eval = [
        "eval",
        "--config",
        s(&surf),
        "--test-set",
        s(&set),
        "--out",
        s(&out),
    ];
    let o = xpoint(&[&eval[..], &["--quiet", "--label", "surf"]].concat());
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for needle in [
        "repeatability@5",
        "M-score@5",
        "HE accuracy@3",
        "keypoints",
        "ms",
        "surf",
    ] {
        assert!(t.contains(needle), "missing {needle} in:\n{t}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(report["pairs"], 4);
    let table = report["table"].as_array().unwrap();
    assert_eq!(table.len(), 10);
    for row in table {
        for key in [
            "matching_score",
            "homography_accuracy",
            "homography_accuracy_per_corner",
            "nn_map",
            "precision",
            "recall",
        ] {
            fraction(&row[key], key);
        }
        if !row["repeatability"].is_null() {
            fraction(&row["repeatability"], "repeatability");
        }
    }
    assert!(report["means"]["keypoints_first"].as_f64().unwrap() > 0.0);
    let pr = &report["precision_recall"];
    assert_eq!(pr["threshold_px"].as_f64(), Some(5.0), "{pr}");
    assert!(!pr["first"].as_array().unwrap().is_empty(), "{pr}");
    for f in [
        "accuracy.png",
        "precision-recall.png",
        "config.yaml",
        "report.pairs.jsonl",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let examples: Vec<String> = std::fs::read_dir(out.join("examples"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert_eq!(
        examples
            .iter()
            .filter(|n| n.ends_with("_matches.png"))
            .count(),
        3,
        "{examples:?}"
    );
    let png = image::open(out.join("accuracy.png")).unwrap();
    assert!(png.width() > 200 && png.height() > 150);

    // A rerun takes every pair from the cache and reports the same numbers.
    let o = xpoint(&[&eval[..], &["--quiet", "--label", "surf"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let again: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(again["table"], report["table"]);
    let lines = std::fs::read_to_string(out.join("report.pairs.jsonl")).unwrap();
    assert_eq!(lines.lines().count(), 5, "header + 4 pairs");

    // Compare against the first run: two columns and two curves.
    let out2 = dir.path().join("cmp");
    let first = out.join("report.json");
    let cmp = [
        "--quiet",
        "--label",
        "again",
        "--examples",
        "0",
        "--compare",
        s(&first),
    ];
    let eval2 = [
        "eval",
        "--config",
        s(&surf),
        "--test-set",
        s(&set),
        "--out",
        s(&out2),
    ];
    let o = xpoint(&[&eval2[..], &cmp[..]].concat());
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("again") && t.contains("surf"), "{t}");
    assert!(out2.join("accuracy.png").is_file());
}

#[test]
fn bad_input_fails_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let surf = config();
    let missing = dir.path().join("nope.json");
    let out = dir.path().join("out");
    let eval = [
        "eval",
        "--config",
        s(&surf),
        "--test-set",
        s(&missing),
        "--out",
        s(&out),
    ];
    let o = xpoint(&eval);
    assert!(!o.status.success());
    assert!(text(&o).contains("nope.json"), "{}", text(&o));
    // A learned config whose weights do not exist names the file.
    let cfg = dir.path().join("model.yaml");
    let model = "model:\n  encoder: { type: cnn }\n  heads:\n    interest_point: { type: cell65 }\n    descriptor: { type: dense }\ninfer:\n  detector: { type: learned }\n";
    std::fs::write(&cfg, model).unwrap();
    let eval = [
        "eval",
        "--config",
        s(&cfg),
        "--test-set",
        s(&missing),
        "--out",
        s(&out),
    ];
    let o = xpoint(&[&eval[..], &["--weights", "w.safetensors"]].concat());
    assert_clear_failure(&o, &["w.safetensors"]);
    for cmd in ["make-test-set", "eval"] {
        let o = xpoint(&[cmd, "--help"]);
        assert!(
            o.status.success() && text(&o).contains("Usage"),
            "{}",
            text(&o)
        );
    }
}

/// Without `--test-set`, the config's `eval.test_set` is evaluated (relative to the config's
/// folder); `--test-set` overrides it; neither is a clear error. The config also asks for the
/// reference protocol, which the report records.
#[test]
fn the_configs_test_set_is_used_unless_the_flag_overrides_it() {
    let Some(shared) = xpoint_core::testutil::shared_dir("eval.test_set from the config") else {
        return;
    };
    let data = shared.join("data/roadscene/train");
    let dir = tempfile::tempdir().unwrap();
    let sets = dir.path().join("sets");
    for (name, count) in [("two.json", "2"), ("one.json", "1")] {
        let set = sets.join(name);
        let o = xpoint(&[
            "make-test-set",
            "--data",
            s(&data),
            "--out",
            s(&set),
            "--count",
            count,
            "--seed",
            "1",
            "--skip-small",
        ]);
        assert!(o.status.success(), "{}", text(&o));
    }
    let cfg_dir = dir.path().join("cfg");
    std::fs::create_dir_all(&cfg_dir).unwrap();
    let cfg = cfg_dir.join("surf.yaml");
    let surf = std::fs::read_to_string(config()).unwrap();
    let eval_section = "eval: { test_set: ../sets/two.json, examples: 0, protocol: reference }\n";
    std::fs::write(&cfg, format!("{surf}{eval_section}")).unwrap();
    let report = |out: &Path| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap()
    };

    let out = dir.path().join("from-config");
    let o = xpoint(&["eval", "--config", s(&cfg), "--out", s(&out), "--quiet"]);
    assert!(o.status.success(), "{}", text(&o));
    let r = report(&out);
    assert_eq!(r["pairs"], 2);
    assert!(
        r["test_set"].as_str().unwrap().ends_with("two.json"),
        "{}",
        r["test_set"]
    );
    assert_eq!(r["protocol"], "reference");

    let out = dir.path().join("from-flag");
    let one = sets.join("one.json");
    let args = [
        "eval",
        "--config",
        s(&cfg),
        "--test-set",
        s(&one),
        "--out",
        s(&out),
    ];
    let o = xpoint(&[&args[..], &["--quiet"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let r = report(&out);
    assert_eq!(r["pairs"], 1);
    assert!(
        r["test_set"].as_str().unwrap().ends_with("one.json"),
        "{}",
        r["test_set"]
    );

    let plain = config();
    let out = dir.path().join("none");
    let o = xpoint(&["eval", "--config", s(&plain), "--out", s(&out), "--quiet"]);
    assert_clear_failure(&o, &["--test-set", "eval.test_set", "surf-magsac.yaml"]);
}
