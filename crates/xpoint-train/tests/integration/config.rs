//! The `labels` config section: defaults of the shipped export config, partial overrides of the
//! homographies, and validation.

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_detectors as _;
use xpoint_train as _;
use xpoint_train::config::LabelsConfig;

#[test]
fn defaults_are_the_export_config_and_partial_homographies_keep_them() {
    let cfg: LabelsConfig = serde_yaml_ng::from_str(
        "detector: { type: rift2 }\nacceptance: { type: proposed_window }\nhomographies: { max_angle: 0.5 }\n",
    )
    .unwrap();
    assert_eq!(cfg.num_homographies, 10);
    assert_eq!(
        (cfg.erosion_radius, cfg.min_count, cfg.nms_size, cfg.top_k),
        (3, 5, 8, 0)
    );
    assert!(cfg.mask_border && cfg.reference_compat);
    assert_eq!(cfg.detection_threshold, 0.015);
    let h = &cfg.homographies;
    assert_eq!(h.max_angle, 0.5);
    assert_eq!(
        (h.perspective_amplitude_x, h.perspective_amplitude_y),
        (0.2, 0.2)
    );
    assert_eq!(
        (h.scaling_amplitude, h.patch_ratio, h.translation_overflow),
        (0.2, 0.85, 0.1)
    );
    let full: LabelsConfig =
        serde_yaml_ng::from_str("detector: { type: rift2 }\nacceptance: { type: window }\n")
            .unwrap();
    assert_eq!(full.homographies.max_angle, 1.57);
    // The resolved form parses back to the same values.
    let text = serde_yaml_ng::to_string(&cfg).unwrap();
    let again: LabelsConfig = serde_yaml_ng::from_str(&text).unwrap();
    assert_eq!(again.homographies, cfg.homographies);
}

#[test]
fn bad_keys_are_rejected_with_their_name() {
    let parse = |extra: &str| {
        let yaml = format!("detector: {{ type: rift2 }}\nacceptance: {{ type: window }}\n{extra}");
        serde_yaml_ng::from_str::<LabelsConfig>(&yaml)
            .unwrap_err()
            .to_string()
    };
    assert!(parse("homographies: { bogus: 1 }\n").contains("bogus"));
    assert!(parse("nms_radius: 3\n").contains("nms_radius"));
    assert!(parse("homographies: 3\n").contains("mapping"));
}

#[test]
fn the_data_section_and_the_dataset_keys_of_train_parse_and_validate() {
    // The default `infer` section names a matcher.
    use xpoint_matchers as _;
    use xpoint_train::ExperimentConfig;
    let cfg = ExperimentConfig::from_yaml_str(
        "data: { raw_thermal: true }\ntrain: { single_image: true, upscale_to: 256 }\n",
        "x.yaml",
    )
    .unwrap();
    assert!(cfg.data.unwrap().raw_thermal);
    let t = cfg.train.unwrap();
    assert!(t.single_image && !t.upscale_mixed_axes && t.upscale_to == 256);
    let e = ExperimentConfig::from_yaml_str("data: { raw_termal: true }\n", "x.yaml")
        .unwrap_err()
        .to_string();
    assert!(e.contains("x.yaml") && e.contains("raw_termal"), "{e}");
    let e = ExperimentConfig::from_yaml_str(
        "train: { single_image: true, random_pairs: true }\n",
        "x.yaml",
    )
    .unwrap_err()
    .to_string();
    assert!(
        e.contains("random_pairs") && e.contains("single_image"),
        "{e}"
    );
}

#[test]
fn extraction_keys_on_a_classical_detector_say_where_they_belong() {
    for (yaml, field) in [
        (
            "infer:\n  detector: { type: rift2, detection_threshold: 0.01 }\n",
            "detection_threshold",
        ),
        (
            "infer:\n  detector: { type: surf, nms_size: 4 }\n",
            "nms_size",
        ),
        ("infer:\n  threshold: 0.01\n", "threshold"),
    ] {
        let e = xpoint_train::config::ExperimentConfig::from_yaml_str(yaml, "c.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("unknown field `{field}`")), "{e}");
        assert!(
            e.contains("type: learned") && e.contains("eval.protocol"),
            "{e}"
        );
    }
    // Other unknown keys keep the plain message.
    let e = xpoint_train::config::ExperimentConfig::from_yaml_str(
        "infer:\n  detector: { type: rift2, bogus: 1 }\n",
        "c.yaml",
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("bogus") && !e.contains("eval.protocol"), "{e}");
}
