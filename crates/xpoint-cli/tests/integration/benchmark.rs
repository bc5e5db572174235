//! `xpoint make-benchmark` and `xpoint eval --benchmark` end to end on three RoadScene pairs
//! with the default pipeline: the benchmark's files, the report's headline numbers, plot and
//! examples, a resumed rerun, `--compare`, and clear failures on bad input.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{assert_clear_failure, s, text, xpoint};

use std::path::Path;

fn default_config() -> std::path::PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/default.yaml")
}

/// `eval --config CFG --benchmark BENCH --out OUT`.
fn eval_args<'a>(cfg: &'a Path, bench: &'a Path, out: &'a Path) -> [&'a str; 7] {
    [
        "eval",
        "--config",
        s(cfg),
        "--benchmark",
        s(bench),
        "--out",
        s(out),
    ]
}

#[test]
fn make_benchmark_then_eval_resume_and_compare() {
    let Some(shared) = xpoint_core::testutil::shared_dir("make_benchmark_then_eval") else {
        return;
    };
    let data = shared.join("data/roadscene/train");
    let dir = tempfile::tempdir().unwrap();
    let bench = dir.path().join("bench");
    let make = ["make-benchmark", "--data", s(&data), "--out", s(&bench)];
    let o = xpoint(&[&make[..], &["--pairs", "3", "--seed", "2"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let pairs: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(bench.join("pairs.json")).unwrap()).unwrap();
    let pairs = pairs.as_array().unwrap();
    assert_eq!(pairs.len(), 3);
    for p in pairs {
        for key in ["first", "second"] {
            assert!(bench.join(p[key].as_str().unwrap()).is_file(), "{p}");
        }
        assert_eq!(p["H"].as_array().unwrap().len(), 3);
    }

    let out = dir.path().join("run");
    let cfg = default_config();
    let eval = eval_args(&cfg, &bench, &out);
    let o = xpoint(&[&eval[..], &["--quiet", "--label", "rift2"]].concat());
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for needle in ["successes <10px", "median err", "rift2"] {
        assert!(t.contains(needle), "{needle} missing:\n{t}");
    }
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let b = &report["benchmark"];
    assert_eq!(b["pairs"], 3);
    let successes = b["successes"].as_u64().unwrap();
    assert!(successes <= 3);
    assert_eq!(report["rows"].as_array().unwrap().len(), 3);
    for key in ["mean_rmse_success", "median_rmse"] {
        assert!(b.get(key).is_some(), "{key} missing: {b}");
    }
    assert!(out.join("accuracy.png").is_file());
    assert!(out.join("examples").read_dir().unwrap().count() >= 3);

    // A rerun takes every pair from the cache and reports the same; --compare adds a column.
    let cmp = out.join("report.json");
    let again_out = dir.path().join("again");
    let o = xpoint(&[&eval[..], &["--quiet", "--label", "again"]].concat());
    assert!(o.status.success(), "{}", text(&o));
    let rerun: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    assert_eq!(rerun["rows"], report["rows"]);
    let eval2 = eval_args(&cfg, &bench, &again_out);
    let o = xpoint(
        &[
            &eval2[..],
            &["--quiet", "--label", "second", "--compare", s(&cmp)],
        ]
        .concat(),
    );
    let t = text(&o);
    assert!(
        o.status.success() && t.contains("second") && t.contains("again"),
        "{t}"
    );
}

#[test]
fn bad_benchmark_input_fails_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = default_config();
    let out = dir.path().join("out");
    let missing = dir.path().join("nowhere");
    let eval = [
        "eval",
        "--config",
        s(&cfg),
        "--out",
        s(&out),
        "--benchmark",
        s(&missing),
    ];
    let o = xpoint(&eval);
    assert_clear_failure(&o, &["nowhere", "pairs.json"]);
    // A pairs.json that names a missing image.
    std::fs::create_dir_all(&missing).unwrap();
    std::fs::write(
        missing.join("pairs.json"),
        r#"[{"name": "a", "first": "a.png", "second": "b.png", "H": [[1,0,0],[0,1,0],[0,0,1]]}]"#,
    )
    .unwrap();
    let o = xpoint(&eval);
    assert_clear_failure(&o, &["a.png", "does not exist"]);
    // Both inputs, or neither, is a usage error.
    let o = xpoint(&[&eval[..], &["--test-set", "set.json"]].concat());
    assert!(!o.status.success());
    let o = xpoint(&["eval", "--config", s(&cfg), "--out", s(&out)]);
    assert!(
        !o.status.success() && text(&o).contains("--benchmark"),
        "{}",
        text(&o)
    );
    // Too many pairs names the count.
    let Some(shared) = xpoint_core::testutil::shared_dir("bad_benchmark_input_fails_clearly")
    else {
        return;
    };
    let data = shared.join("data/tno");
    let make = [
        "make-benchmark",
        "--data",
        s(&data),
        "--out",
        s(&out),
        "--pairs",
        "1000",
    ];
    assert_clear_failure(&xpoint(&make), &["1000", "offers 46 pairs"]);
    let bad_range = [
        "make-benchmark",
        "--data",
        s(&data),
        "--out",
        s(&out),
        "--scale",
        "1.2",
        "0.8",
    ];
    assert_clear_failure(&xpoint(&bad_range), &["scale"]);
}
