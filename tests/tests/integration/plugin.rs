//! A third-party crate (`tests/plugin-example`) adds a matcher; it is built from YAML through the
//! normal config path and used in a pipeline, without any change to xpoint's crates.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::registry::{catalog, check_example, ComponentKind};
use xpoint_core::{BuildContext, Descriptors, Features, Keypoint};
use xpoint_tests as _;
use xpoint_train::ExperimentConfig;

#[test]
fn plugin_matcher_is_listed_and_its_example_round_trips() {
    let info = catalog()
        .into_iter()
        .find(|c| c.name == "l1_ratio")
        .expect("plugin is registered");
    assert_eq!(info.kind, ComponentKind::Matcher);
    check_example(info).unwrap();
}

#[test]
fn plugin_matcher_builds_from_yaml_and_matches() {
    let cfg = ExperimentConfig::from_yaml_str(
        "infer:\n  matcher: { type: l1_ratio, ratio: 0.8 }\n",
        "<plugin test>",
    )
    .unwrap();
    let matcher = cfg.infer.matcher.build(&BuildContext::default()).unwrap();
    let kp = |n: usize| {
        (0..n)
            .map(|i| Keypoint::new(i as f32, 0.0, 1.0))
            .collect::<Vec<_>>()
    };
    let a = Features::new(
        kp(2),
        Some(Descriptors::new(2, vec![1.0, 0.0, 0.0, 1.0]).unwrap()),
    )
    .unwrap();
    let b = Features::new(
        kp(2),
        Some(Descriptors::new(2, vec![0.0, 0.9, 1.0, 0.1]).unwrap()),
    )
    .unwrap();
    let m = matcher.match_features(&a, &b).unwrap();
    let pairs: Vec<_> = m.matches.iter().map(|m| (m.query, m.train)).collect();
    assert_eq!(pairs, vec![(0, 1), (1, 0)]);
}

#[test]
fn plugin_config_errors_name_the_key() {
    let e = ExperimentConfig::from_yaml_str(
        "infer:\n  matcher: { type: l1_ratio, ratio: 3.0 }\n",
        "<plugin test>",
    )
    .unwrap_err();
    let s = e.to_string();
    assert!(s.contains("infer.matcher") && s.contains("ratio"), "{s}");
}
