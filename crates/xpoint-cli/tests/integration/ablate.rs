//! `xpoint ablate` end to end with the shipped RIFT2 and Base rows on five RoadScene pairs and
//! a tiny preset: the table beside the paper's numbers, the outputs, a rerun that skips every
//! stage, and a folder that refuses a different run.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

use crate::common::{root, s, text, xpoint};

fn ablate(data: &Path, out: &Path, extra: &[&str]) -> std::process::Output {
    let configs = root().join("configs/ablation");
    let mut args = vec![
        "ablate",
        s(&configs),
        "--data",
        s(data),
        "--out",
        s(out),
        "--rows",
        "rift2,base",
        "--steps",
        "2",
        "--train-pairs",
        "3",
        "--views",
        "2",
        "--test-fraction",
        "0.4",
        "--quiet",
    ];
    args.extend_from_slice(extra);
    xpoint(&args)
}

#[test]
fn rows_run_once_then_skip_and_the_table_has_the_papers_numbers() {
    let Some(shared) = xpoint_core::testutil::shared_dir("ablate CLI") else {
        return;
    };
    let src = shared.join("data/roadscene/train");
    let tmp = tempfile::tempdir().unwrap();
    let data = tmp.path().join("data");
    // Pairs at least 256 px high, so that test crops fit.
    let names = [
        "FLIR_00006.jpg",
        "FLIR_00018.jpg",
        "FLIR_00060.jpg",
        "FLIR_00233.jpg",
        "FLIR_00288.jpg",
    ];
    for m in ["vis", "ir"] {
        std::fs::create_dir_all(data.join(m)).unwrap();
        for n in names {
            std::fs::copy(src.join(m).join(n), data.join(m).join(n)).unwrap();
        }
    }
    let out = tmp.path().join("runs");

    let o = ablate(&data, &out, &[]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("3 training pairs, 2 test pairs"), "{t}");
    let rift2 = t.lines().find(|l| l.starts_with("| RIFT2 |")).expect(&t);
    assert!(
        rift2.contains("(0.534)") && rift2.contains("(0.006)"),
        "{rift2}"
    );
    let base = t.lines().find(|l| l.starts_with("| Base |")).expect(&t);
    assert!(
        base.contains("| gaussian_product | surf | cnn | ✗ |"),
        "{base}"
    );
    assert!(base.contains("(0.286)"), "{base}");
    for f in [
        "run.json",
        "test-set.json",
        "ablation.md",
        "ablation.json",
        "accuracy.png",
        "rift2/eval/report.json",
        "base/config.yaml",
        "base/train/final.safetensors",
        "base/eval/report.json",
    ] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let resolved = std::fs::read_to_string(out.join("base/config.yaml")).unwrap();
    assert!(resolved.contains("steps: 2"), "{resolved}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("ablation.json")).unwrap()).unwrap();
    assert_eq!(json.as_array().unwrap().len(), 2);
    assert_eq!(json[1]["pairs"], 2);
    // Each row is measured with its `eval` section: the shipped rows ask for the reference's.
    let report_of = |row: &str| -> serde_json::Value {
        let p = out.join(row).join("eval/report.json");
        serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
    };
    for row in ["rift2", "base"] {
        assert_eq!(report_of(row)["protocol"], "reference", "row {row}");
    }

    let o = ablate(&data, &out, &[]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    for done in [
        "RIFT2: evaluated (",
        "Base: labels done",
        "Base: trained (",
        "Base: evaluated (",
    ] {
        assert!(t.contains(done), "rerun did not skip `{done}`: {t}");
    }

    // A report measured under the other protocol is measured again.
    let mut old = report_of("rift2");
    old["protocol"] = "native".into();
    let path = out.join("rift2/eval/report.json");
    std::fs::write(&path, serde_json::to_string(&old).unwrap()).unwrap();
    let o = ablate(&data, &out, &[]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(t.contains("RIFT2: re-evaluating"), "{t}");
    assert_eq!(report_of("rift2")["protocol"], "reference");

    let o = ablate(&data, &out, &["--test-pairs", "1"]);
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(t.contains("was made by another run"), "{t}");

    let o = ablate(&data, &out, &["--rows", "xp9"]);
    let t = text(&o);
    assert!(
        !o.status.success() && t.contains("xp9") && t.contains("xpoint"),
        "{t}"
    );
}

/// Rows share one dataset, so they must read it alike: a row whose `data` section differs
/// from the others' is refused, naming both, before anything runs.
#[test]
fn rows_that_read_the_dataset_differently_are_refused() {
    let tmp = tempfile::tempdir().unwrap();
    let rows = tmp.path().join("rows");
    std::fs::create_dir_all(&rows).unwrap();
    let rift2 = std::fs::read_to_string(root().join("configs/ablation/rift2.yaml")).unwrap();
    std::fs::write(rows.join("rift2.yaml"), &rift2).unwrap();
    let raw = format!("{rift2}data: {{ raw_thermal: true }}\n");
    std::fs::write(rows.join("base.yaml"), raw).unwrap();
    let out = tmp.path().join("runs");
    let o = xpoint(&[
        "ablate",
        s(&rows),
        "--data",
        s(tmp.path()),
        "--out",
        s(&out),
        "--quiet",
    ]);
    let t = text(&o);
    assert!(!o.status.success(), "{t}");
    assert!(
        t.contains("data") && t.contains("rift2") && t.contains("base"),
        "{t}"
    );
    assert!(!out.exists(), "nothing may be written: {t}");
}
