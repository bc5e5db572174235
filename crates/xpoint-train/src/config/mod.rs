//! The experiment config: one YAML file describes a whole experiment (label export, model,
//! training, inference, evaluation), parsed in one function.
//!
//! Parsing is: read → YAML syntax → overlay on the embedded defaults → typed deserialisation
//! with key-path tracking → `validate` of every component. Errors name the file, the key path
//! and, for an unknown `type`, the registered choices.

mod data;
mod train;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_yaml_ng::{Mapping, Value};

pub use data::DataConfig;
pub use train::{LrScheduleConfig, PhotometricConfig, TrainConfig};

pub use crate::eval::EvalProtocol;
use xpoint_core::config::{
    component_type, in_file, keyed, overlay, parse_document, with_key, InferConfig,
};
use xpoint_core::registry::{AcceptanceConfig, BuildContext, ComponentKind, DetectorConfig};
use xpoint_core::{Detector, Error, Pipeline, Result};
use xpoint_geometry::HomographyParams;
use xpoint_model::{ModelConfig, ModelSection};

/// Where the document's components sit, with their slots.
const SLOTS: &[(&str, ComponentKind)] = &[
    ("labels.detector", ComponentKind::Detector),
    ("labels.acceptance", ComponentKind::Acceptance),
    ("model.encoder", ComponentKind::Encoder),
    (
        "model.heads.interest_point",
        ComponentKind::InterestPointHead,
    ),
    ("model.heads.descriptor", ComponentKind::DescriptorHead),
    ("model.heads.homography", ComponentKind::HomographyHead),
    ("infer.detector", ComponentKind::Detector),
    ("infer.matcher", ComponentKind::Matcher),
    ("infer.rejector", ComponentKind::Rejector),
];

/// The embedded defaults: the classical pipeline that `xpoint register` runs with no config.
/// This is the one place where the default components are named.
pub const DEFAULTS_YAML: &str = include_str!("defaults.yaml");

/// A whole experiment: label export, model, training, inference and evaluation.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
    /// How datasets are read (defaults when absent).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub data: Option<DataConfig>,
    /// Stage A: pseudo labels by homographic adaptation of a base detector.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub labels: Option<LabelsConfig>,
    /// Stage B/C: the network.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub model: Option<ModelConfig>,
    /// Stage B: training.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub train: Option<TrainConfig>,
    /// Stage C: inference (always present; defaults to the classical pipeline).
    pub infer: InferConfig,
    /// Evaluation.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub eval: Option<EvalConfig>,
}

/// Label export settings (fidelity §2). Defaults are those of the shipped export config
/// (`config_export_keypoints.yaml`, fidelity §2.2); the paper's values are noted where they differ.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LabelsConfig {
    /// The base detector run on every view.
    pub detector: Box<dyn DetectorConfig>,
    /// How the two spectra's detections are accepted.
    pub acceptance: Box<dyn AcceptanceConfig>,
    /// Number of views, the identity included (10; the paper says 100).
    #[serde(default = "defaults::num_homographies")]
    pub num_homographies: usize,
    /// Parameters of the random homographies; keys left out take the export config's values
    /// (scaling 0.2, perspective 0.2/0.2, patch ratio 0.85, max angle 1.57).
    #[serde(
        default = "defaults::label_homographies",
        deserialize_with = "defaults::over_label_homographies"
    )]
    pub homographies: HomographyParams,
    /// Seed of the homography sampler; each pair's stream is derived from (seed, pair name).
    #[serde(default)]
    pub seed: u64,
    /// Erosion of each view's valid mask in pixels (3).
    #[serde(default = "defaults::erosion_radius")]
    pub erosion_radius: usize,
    /// Erode the valid mask from the image boundary too (true).
    #[serde(default = "defaults::yes")]
    pub mask_border: bool,
    /// A pixel must be valid in at least this many views (identity included) to be labelled (5).
    #[serde(default = "defaults::min_count")]
    pub min_count: usize,
    /// Final threshold on the aggregated probability, also the NMS candidate threshold (0.015).
    #[serde(default = "defaults::detection_threshold")]
    pub detection_threshold: f64,
    /// Side of the NMS box in pixels; 0 disables NMS (8).
    #[serde(default = "defaults::nms_size", alias = "nms")]
    pub nms_size: usize,
    /// Keep at most this many labels per image after NMS, strongest first; 0 keeps all (0).
    #[serde(default)]
    pub top_k: usize,
    /// Warp views with the reference's kornia tensor warper (fidelity §1.4, a `W/(W−1)` stretch)
    /// so that labels match the reference (true); false uses the exact warp.
    #[serde(default = "defaults::yes")]
    pub reference_compat: bool,
    /// Aggregate a detector's probability map where it has one (the learned detector), as
    /// the reference's export with a model does, instead of its thresholded detections (true).
    #[serde(default = "defaults::yes")]
    pub soft_maps: bool,
}

/// Evaluation settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EvalConfig {
    /// The persisted test set.
    pub test_set: Option<PathBuf>,
    /// Pixel thresholds of the accuracy curves.
    pub thresholds_px: Vec<f64>,
    /// Measure the homography accuracy at the reference's corners, including its `(H, H)`
    /// typo for the last one (fidelity §7.5); identical on square crops.
    pub reference_compat: bool,
    /// Pairs (from the start of the test set) drawn as example images.
    pub examples: usize,
    /// A benchmark pair succeeds when its error is below this, in pixels (10, ReDFeat's).
    pub success_px: f64,
    /// Landmarks a benchmark pair needs to be scored by them rather than by its `H` (5).
    pub min_landmarks: usize,
    /// How the test-set evaluation measures: `native` (ours) or `reference` (the reference
    /// benchmark's protocol for every detector, fidelity §7.5).
    pub protocol: EvalProtocol,
    /// Under `protocol: reference`, the side of the NMS box on a classical detector's map (8).
    /// A learned detector keeps its own `nms_size`.
    pub nms_size: usize,
    /// Under `protocol: reference`, the threshold on a classical detector's map (0.015). A
    /// learned detector keeps its own `detection_threshold`.
    pub detection_threshold: f64,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            test_set: None,
            thresholds_px: (1..=10).map(f64::from).collect(),
            reference_compat: false,
            examples: 3,
            success_px: 10.0,
            min_landmarks: 5,
            protocol: EvalProtocol::Native,
            nms_size: defaults::nms_size(),
            detection_threshold: defaults::detection_threshold(),
        }
    }
}

/// Default of `labels.min_count`: views (identity included) a pixel must be valid in (fidelity §2.2).
pub const DEFAULT_MIN_COUNT: usize = 5;

mod defaults {
    pub use xpoint_core::config::defaults::{detection_threshold, nms_size, yes};

    pub fn num_homographies() -> usize {
        10
    }
    pub fn erosion_radius() -> usize {
        3
    }
    pub fn min_count() -> usize {
        super::DEFAULT_MIN_COUNT
    }
    /// The homographies of the shipped export config (fidelity §2.2).
    pub fn label_homographies() -> xpoint_geometry::HomographyParams {
        xpoint_geometry::HomographyParams {
            scaling_amplitude: 0.2,
            perspective_amplitude_x: 0.2,
            perspective_amplitude_y: 0.2,
            patch_ratio: 0.85,
            max_angle: 1.57,
            ..Default::default()
        }
    }
    /// The keys a user wrote, on [`label_homographies`].
    pub fn over_label_homographies<'de, D: serde::Deserializer<'de>>(
        d: D,
    ) -> Result<xpoint_geometry::HomographyParams, D::Error> {
        xpoint_core::config::overlay_on(d, label_homographies())
    }
}

impl ExperimentConfig {
    /// The embedded default experiment (the classical registration pipeline).
    pub fn default_pipeline() -> Result<Self> {
        Self::from_yaml_str("", "<default>")
    }

    /// Reads, resolves and validates the config file at `path`.
    pub fn from_file(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
        Self::from_yaml_str_at(&text, path)
    }

    /// Parses and validates YAML text standing for the file at `path` (for example a file
    /// edited in memory): relative paths in it resolve against that file's folder.
    pub fn from_yaml_str_at(text: &str, path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let cfg = Self::parse(text, path)?;
        let ctx = BuildContext {
            base_dir: path.parent().map(Path::to_path_buf),
            ..BuildContext::default()
        };
        cfg.validate(&ctx).map_err(|e| in_file(e, path))?;
        Ok(cfg)
    }

    /// Parses and validates YAML text; `origin` names it in errors.
    pub fn from_yaml_str(text: &str, origin: impl AsRef<Path>) -> Result<Self> {
        let origin = origin.as_ref();
        let cfg = Self::parse(text, origin)?;
        cfg.validate(&BuildContext::default())
            .map_err(|e| in_file(e, origin))?;
        Ok(cfg)
    }

    fn parse(text: &str, file: &Path) -> Result<Self> {
        parse_document(text, file, DEFAULTS_YAML, overlay_sections, SLOTS)
    }

    /// Validates every component; errors carry the key path of the component at fault.
    pub fn validate(&self, ctx: &BuildContext) -> Result<()> {
        let ctx = &self.context(ctx)?;
        let at = |key: &str, r: Result<()>| r.map_err(|e| keyed(e, key));
        if let Some(l) = &self.labels {
            at("labels.detector", l.detector.validate(ctx))?;
            at("labels.acceptance", l.acceptance.validate(ctx))?;
            if l.num_homographies == 0 {
                return Err(keyed(
                    Error::invalid("num_homographies", 0, "at least 1 (the identity view)"),
                    "labels.num_homographies",
                ));
            }
            at("labels.homographies", l.homographies.validate())?;
            if !(l.detection_threshold.is_finite() && (0.0..=1.0).contains(&l.detection_threshold))
            {
                return Err(keyed(
                    Error::invalid("detection_threshold", l.detection_threshold, "in [0, 1]"),
                    "labels.detection_threshold",
                ));
            }
            if l.min_count > l.num_homographies {
                return Err(keyed(
                    Error::invalid(
                        "min_count",
                        l.min_count,
                        format!("at most num_homographies ({})", l.num_homographies),
                    ),
                    "labels.min_count",
                ));
            }
        }
        if let Some(m) = &self.model {
            m.validate(ctx)?;
        }
        if let Some(t) = &self.train {
            t.validate().map_err(|e| keyed(e, "train"))?;
        }
        self.infer.validate(ctx)?;
        if let Some(e) = &self.eval {
            if e.thresholds_px.is_empty()
                || e.thresholds_px.iter().any(|t| !(t.is_finite() && *t > 0.0))
            {
                return Err(keyed(
                    Error::invalid(
                        "thresholds_px",
                        format!("{:?}", e.thresholds_px),
                        "must be a non-empty list of positive values",
                    ),
                    "eval.thresholds_px",
                ));
            }
            if !(e.detection_threshold.is_finite() && (0.0..=1.0).contains(&e.detection_threshold))
            {
                return Err(keyed(
                    Error::invalid("detection_threshold", e.detection_threshold, "in [0, 1]"),
                    "eval.detection_threshold",
                ));
            }
        }
        Ok(())
    }

    /// The resolved config (every default filled in) as YAML.
    pub fn to_yaml(&self) -> Result<String> {
        serde_yaml_ng::to_string(self)
            .map_err(|e| Error::msg(format!("cannot write config as YAML: {e}")))
    }

    /// Writes the resolved config beside an output, atomically.
    pub fn save_resolved(&self, path: impl AsRef<Path>) -> Result<()> {
        xpoint_core::io::write_atomic(path, self.to_yaml()?.as_bytes())
    }

    /// The build context of this experiment's components: `ctx` with the `model` section,
    /// which a `type: learned` detector without a `model` of its own runs.
    pub fn context(&self, ctx: &BuildContext) -> Result<BuildContext> {
        ModelSection::context(ctx, self.model.as_ref())
    }

    /// The detector of `infer`.
    pub fn build_detector(&self, ctx: &BuildContext) -> Result<Box<dyn Detector>> {
        self.infer
            .detector
            .checked_build(&self.context(ctx)?)
            .map_err(|e| keyed(e, "infer.detector"))
    }

    /// The registration pipeline of the `infer` section.
    pub fn build_pipeline(&self, ctx: &BuildContext) -> Result<Pipeline> {
        Pipeline::from_infer(&self.infer, &self.context(ctx)?)
    }

    /// Points a `type: learned` `infer.detector` at `weights`; an error for any other detector.
    pub fn set_weights(&mut self, weights: &Path) -> Result<()> {
        let kind = component_type(&self.infer.detector)?;
        if kind != "learned" {
            return Err(keyed(
                Error::invalid(
                    "weights",
                    weights.display(),
                    format!(
                        "the config runs the `{kind}` detector; weights are for `type: learned` \
                         (for example configs/xpoint-cnn.yaml)"
                    ),
                ),
                "infer.detector",
            ));
        }
        self.infer.detector = with_key(&self.infer.detector, "weights", weights)?;
        Ok(())
    }
}

/// Overlays the user's sections on the defaults: `infer` always, the other sections only when
/// the user wrote them. A component mapping whose `type` differs from the default replaces it.
pub(crate) fn overlay_sections(defaults: Value, user: Mapping) -> Value {
    let mut out = Mapping::new();
    let Value::Mapping(defaults) = defaults else {
        return Value::Mapping(user);
    };
    let infer_key = Value::String("infer".into());
    for (k, v) in &user {
        let merged = match defaults.get(k) {
            Some(d) => overlay(d.clone(), v.clone()),
            None => v.clone(),
        };
        out.insert(k.clone(), merged);
    }
    if !out.contains_key(&infer_key) {
        if let Some(d) = defaults.get(&infer_key) {
            out.insert(infer_key.clone(), d.clone());
        }
    }
    // With a model, the default detector is the learned one running it.
    let user_names_detector = user
        .get(&infer_key)
        .and_then(|i| i.get("detector"))
        .is_some();
    if user.contains_key(Value::String("model".into())) && !user_names_detector {
        if let Some(Value::Mapping(infer)) = out.get_mut(&infer_key) {
            let mut learned = Mapping::new();
            learned.insert("type".into(), "learned".into());
            infer.insert("detector".into(), Value::Mapping(learned));
        }
    }
    Value::Mapping(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    // The embedded defaults name these components.
    use xpoint_detectors as _;
    use xpoint_matchers as _;

    fn yaml(s: &str) -> Value {
        serde_yaml_ng::from_str(s).unwrap()
    }

    fn mapping(s: &str) -> Mapping {
        match yaml(s) {
            Value::Mapping(m) => m,
            _ => panic!("not a mapping"),
        }
    }

    #[test]
    fn sections_merge_with_the_defaults() {
        let d = yaml("infer: { matcher: { type: mnn, metric: l2 }, rejector: { type: magsac } }");
        let out = overlay_sections(d, mapping("infer: { matcher: { ratio: 0.8 } }"));
        assert_eq!(out, yaml("infer: { matcher: { type: mnn, metric: l2, ratio: 0.8 }, rejector: { type: magsac } }"));
    }

    #[test]
    fn sections_the_user_omits_stay_out_except_infer() {
        let d = yaml("infer: { matcher: { type: mnn } }\nlabels: { num_homographies: 10 }");
        let out = overlay_sections(d, Mapping::new());
        assert_eq!(out, yaml("infer: { matcher: { type: mnn } }"));
    }

    #[test]
    fn with_a_model_the_default_detector_is_the_learned_one() {
        let d = yaml("infer: { detector: { type: rift2 }, matcher: { type: mnn } }");
        let out = overlay_sections(d.clone(), mapping("model: { encoder: { type: cnn } }"));
        let want = yaml("{ detector: { type: learned }, matcher: { type: mnn } }");
        assert_eq!(out.get("infer"), Some(&want));
        // A detector the user names stays.
        let user = mapping("model: {}\ninfer: { detector: { type: surf } }");
        let out = overlay_sections(d, user);
        assert_eq!(out["infer"]["detector"], yaml("{ type: surf }"));
    }

    #[test]
    fn unknown_top_level_key_names_it() {
        let e = ExperimentConfig::parse("trian: {}\n", Path::new("x.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.yaml") && e.contains("trian"), "{e}");
    }

    #[test]
    fn eval_protocol_takes_native_or_reference() {
        let cfg =
            ExperimentConfig::from_yaml_str("eval: { protocol: reference }\n", "x.yaml").unwrap();
        let eval = cfg.eval.unwrap();
        assert_eq!(eval.protocol, EvalProtocol::Reference);
        assert_eq!((eval.nms_size, eval.detection_threshold), (8, 0.015));
        assert_eq!(EvalConfig::default().protocol, EvalProtocol::Native);
        let e = ExperimentConfig::from_yaml_str("eval: { protocol: bogus }\n", "x.yaml")
            .unwrap_err()
            .to_string();
        for needle in ["x.yaml", "eval.protocol", "bogus", "native", "reference"] {
            assert!(e.contains(needle), "missing {needle}: {e}");
        }
    }

    #[test]
    fn embedded_defaults_parse_as_yaml() {
        let v: Value = serde_yaml_ng::from_str(DEFAULTS_YAML).unwrap();
        assert!(v.get("infer").is_some());
    }
}
