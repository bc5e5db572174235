//! Config parsing end to end: every shipped config validates, and bad input gives errors that
//! name the file, the key path and the valid choices.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use xpoint_core::registry::{catalog, check_example};
use xpoint_tests as _;
use xpoint_train::ExperimentConfig;

fn configs_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("..")
        .join("configs")
}

fn write(dir: &Path, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn err_of(text: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let p = write(dir.path(), "exp.yaml", text);
    let e = ExperimentConfig::from_file(&p)
        .expect_err("config should be rejected")
        .to_string();
    assert!(e.contains("exp.yaml"), "error does not name the file: {e}");
    e
}

#[test]
fn every_shipped_config_parses_and_validates() {
    let mut n = 0;
    for entry in walk(&configs_dir()) {
        let cfg = ExperimentConfig::from_file(&entry)
            .unwrap_or_else(|e| panic!("{}: {e}", entry.display()));
        // The resolved config is itself a valid config that resolves to the same thing.
        let yaml = cfg.to_yaml().unwrap();
        let again = ExperimentConfig::from_yaml_str(&yaml, &entry).unwrap();
        assert_eq!(
            again.to_yaml().unwrap(),
            yaml,
            "{} does not round-trip",
            entry.display()
        );
        n += 1;
    }
    assert!(n >= 3, "expected the shipped configs, found {n}");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else if p.extension().is_some_and(|x| x == "yaml" || x == "yml") {
            out.push(p);
        }
    }
    out.sort();
    out
}

#[test]
fn every_catalog_example_round_trips() {
    let all = catalog();
    assert!(
        all.iter().any(|c| c.name == "mnn"),
        "component crates are not linked"
    );
    for info in all {
        check_example(info).unwrap_or_else(|e| panic!("{}: {e}", info.name));
    }
}

#[test]
fn empty_config_is_the_embedded_default_pipeline() {
    let cfg = ExperimentConfig::from_yaml_str("", "<test>").unwrap();
    let yaml = cfg.to_yaml().unwrap();
    assert!(
        yaml.contains("rift2") && yaml.contains("mnn") && yaml.contains("magsac"),
        "{yaml}"
    );
}

#[test]
fn partial_component_settings_keep_the_default_type() {
    let cfg = ExperimentConfig::from_yaml_str("infer:\n  rejector: { threshold: 2.0 }\n", "<test>")
        .unwrap();
    let yaml = cfg.to_yaml().unwrap();
    assert!(
        yaml.contains("type: magsac") && yaml.contains("threshold: 2.0"),
        "{yaml}"
    );
}

#[test]
fn unknown_key_names_file_key_path_and_field() {
    let e = err_of("infer:\n  matcher: { type: mnn, metrc: l2 }\n");
    assert!(e.contains("infer.matcher"), "{e}");
    assert!(e.contains("metrc"), "{e}");
    assert!(
        e.contains("metric"),
        "the valid fields should be listed: {e}"
    );
}

#[test]
fn unknown_section_is_an_error() {
    let e = err_of("inference: {}\n");
    assert!(e.contains("inference"), "{e}");
}

#[test]
fn unknown_type_lists_the_choices() {
    let e = err_of("infer:\n  matcher: { type: flann }\n");
    assert!(e.contains("infer.matcher"), "{e}");
    assert!(e.contains("flann"), "{e}");
    assert!(
        e.contains("mnn"),
        "the registered matchers should be listed: {e}"
    );
}

/// An unknown `type` is recognised by the error's kind, at any slot.
#[test]
fn unknown_types_are_an_error_kind_of_their_own() {
    for (yaml, key, name) in [
        ("infer:\n  matcher: { type: flann }\n", "infer.matcher", "flann"),
        ("infer:\n  rejector: { threshold: 2.0, type: lmeds }\n", "infer.rejector", "lmeds"),
        (
            "model:\n  encoder: { type: resnet }\n  heads:\n    interest_point: { type: cell65 }\n    descriptor: { type: dense }\n",
            "model.encoder",
            "resnet",
        ),
        (
            "labels:\n  detector: { type: orb }\n  acceptance: { type: gaussian_product }\n",
            "labels.detector",
            "orb",
        ),
    ] {
        match ExperimentConfig::from_yaml_str(yaml, "exp.yaml") {
            Err(xpoint_core::Error::UnknownComponent(u)) => {
                assert_eq!((u.key.as_str(), u.name.as_str()), (key, name));
                assert!(!u.choices.is_empty(), "{key}: no choices listed");
            }
            other => panic!("{key}: expected an unknown component, got {other:?}"),
        }
    }
}

#[test]
fn wrong_value_type_names_the_key() {
    let e = err_of("infer:\n  min_inliers: many\n");
    assert!(e.contains("infer.min_inliers"), "{e}");
}

/// The detection threshold and the NMS box have one name in every section: the learned
/// detector's keys; `infer` has none of its own any more; the labels' NMS reads its earlier
/// name as an alias.
#[test]
fn detection_threshold_and_nms_size_have_one_name() {
    let learned =
        "model:\n  encoder: { type: cnn }\n  heads:\n    interest_point: { type: cell65 }\n    \
                   descriptor: { type: dense }\ninfer:\n  detector: { type: learned, \
                   detection_threshold: 0.02, nms_size: 4 }\n";
    let cfg = ExperimentConfig::from_yaml_str(learned, "learned.yaml").unwrap();
    let text = cfg.to_yaml().unwrap();
    assert!(
        text.contains("detection_threshold: 0.02") && text.contains("nms_size: 4"),
        "{text}"
    );
    let e = err_of("infer:\n  detection_threshold: 0.02\n");
    assert!(e.contains("detection_threshold"), "{e}");
    let labels = "labels:\n  detector: { type: rift2 }\n  acceptance: { type: window }\n  nms: 6\n";
    let cfg = ExperimentConfig::from_yaml_str(labels, "labels.yaml").unwrap();
    assert_eq!(cfg.labels.unwrap().nms_size, 6);
}

#[test]
fn out_of_range_value_names_the_key() {
    let e = err_of("infer:\n  rejector: { type: magsac, threshold: -1.0 }\n");
    assert!(
        e.contains("infer.rejector") && e.contains("threshold"),
        "{e}"
    );
}

#[test]
fn syntax_error_names_the_file() {
    let e = err_of("infer: [unclosed\n");
    assert!(e.contains("exp.yaml"), "{e}");
}

#[test]
fn missing_file_names_the_path() {
    let e = ExperimentConfig::from_file("does/not/exist.yaml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("does/not/exist.yaml"), "{e}");
}

#[test]
fn shipped_default_config_equals_the_embedded_default() {
    let shipped = ExperimentConfig::from_file(configs_dir().join("default.yaml")).unwrap();
    let embedded = ExperimentConfig::default_pipeline().unwrap();
    assert_eq!(shipped.to_yaml().unwrap(), embedded.to_yaml().unwrap());
}
