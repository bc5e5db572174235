//! The experiment config (one YAML file describes a whole experiment), parsed in one function.
//!
//! Parsing is: read → YAML syntax → overlay on the embedded defaults → typed deserialisation
//! with key-path tracking → `validate` of every component. Errors name the file, the key path
//! and, for an unknown `type`, the registered choices.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use serde_yaml_ng::{Mapping, Value};

use crate::geometry::HomographyParams;
use crate::registry::{
    names, AcceptanceConfig, BuildContext, ComponentKind, DescriptorHeadConfig, DetectorConfig,
    EncoderConfig, HomographyHeadConfig, InterestPointHeadConfig, MatcherConfig, RejectorConfig,
};
use crate::{Error, Result};

#[path = "train_config.rs"]
mod train_config;
pub use train_config::{LrScheduleConfig, PhotometricConfig, TrainConfig};

/// The embedded defaults: the classical pipeline that `xpoint register` runs with no config.
/// This is the one place where the default components are named.
pub const DEFAULTS_YAML: &str = include_str!("defaults.yaml");

/// A whole experiment: label export, model, training, inference and evaluation.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ExperimentConfig {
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

/// Label export settings (spec §2). Defaults are those of the shipped export config
/// (`config_export_keypoints.yaml`, spec §2.2); the paper's values are noted where they differ.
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
    #[serde(default = "defaults::threshold")]
    pub detection_threshold: f64,
    /// Side of the NMS box in pixels; 0 disables NMS (8).
    #[serde(default = "defaults::nms_radius")]
    pub nms: usize,
    /// Keep at most this many labels per image after NMS, strongest first; 0 keeps all (0).
    #[serde(default)]
    pub top_k: usize,
    /// Warp views with the reference's kornia tensor warper (spec §1.4, a `W/(W−1)` stretch)
    /// so that labels match the reference (true); false uses the exact warp.
    #[serde(default = "defaults::yes")]
    pub reference_compat: bool,
}

/// The network: an encoder and its heads.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// The shared backbone.
    pub encoder: Box<dyn EncoderConfig>,
    /// The heads on top of it.
    pub heads: HeadsConfig,
    /// Let the homography loss train the encoder (the paper's stated intent). The reference
    /// feeds the homography head detached features (spec §9 item 2), so the default is false.
    #[serde(default)]
    pub hom_head_grad_to_encoder: bool,
}

/// The heads of the network.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadsConfig {
    /// Keypoint logits.
    pub interest_point: Box<dyn InterestPointHeadConfig>,
    /// Dense descriptors.
    pub descriptor: Box<dyn DescriptorHeadConfig>,
    /// Homography regression; omitted to disable.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub homography: Option<Box<dyn HomographyHeadConfig>>,
}

/// Inference: a base detector (classical pipeline) or a model, then matcher and rejector.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferConfig {
    /// Classical detector; when absent the `model` section is used.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detector: Option<Box<dyn DetectorConfig>>,
    /// Weights of the model (safetensors), relative to the config file.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub weights: Option<PathBuf>,
    /// Detection threshold on the keypoint probability.
    #[serde(default = "defaults::threshold")]
    pub threshold: f64,
    /// Side of the NMS box in pixels.
    #[serde(default = "defaults::nms_radius")]
    pub nms_radius: usize,
    /// Fewest inliers for an estimate to count as a registration; below it `H` is null.
    #[serde(default = "defaults::min_inliers")]
    pub min_inliers: usize,
    /// Descriptor matcher.
    pub matcher: Box<dyn MatcherConfig>,
    /// Robust homography estimator.
    pub rejector: Box<dyn RejectorConfig>,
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
    /// typo for the last one (spec §7.5); identical on square crops.
    pub reference_compat: bool,
    /// Pairs (from the start of the test set) drawn as example images.
    pub examples: usize,
}

impl Default for EvalConfig {
    fn default() -> Self {
        EvalConfig {
            test_set: None,
            thresholds_px: (1..=10).map(f64::from).collect(),
            reference_compat: false,
            examples: 3,
        }
    }
}

/// Default of `labels.min_count`: views (identity included) a pixel must be valid in (spec §2.2).
pub const DEFAULT_MIN_COUNT: usize = 5;

mod defaults {
    pub fn num_homographies() -> usize {
        10
    }
    pub fn threshold() -> f64 {
        0.015
    }
    pub fn nms_radius() -> usize {
        8
    }
    pub fn min_inliers() -> usize {
        crate::pipeline::DEFAULT_MIN_INLIERS
    }
    pub fn erosion_radius() -> usize {
        3
    }
    pub fn min_count() -> usize {
        super::DEFAULT_MIN_COUNT
    }
    pub fn yes() -> bool {
        true
    }
    /// The homographies of the shipped export config (spec §2.2).
    pub fn label_homographies() -> crate::geometry::HomographyParams {
        crate::geometry::HomographyParams {
            scaling_amplitude: 0.2,
            perspective_amplitude_x: 0.2,
            perspective_amplitude_y: 0.2,
            patch_ratio: 0.85,
            max_angle: 1.57,
            ..Default::default()
        }
    }
    /// Overlays the keys a user wrote on [`label_homographies`], so that a partial mapping
    /// does not fall back to the sampler's own defaults.
    pub fn over_label_homographies<'de, D: serde::Deserializer<'de>>(
        d: D,
    ) -> Result<crate::geometry::HomographyParams, D::Error> {
        use serde::de::Error as _;
        let user = <serde_yaml_ng::Value as serde::Deserialize>::deserialize(d)?;
        let mut base = serde_yaml_ng::to_value(label_homographies()).map_err(D::Error::custom)?;
        if let (serde_yaml_ng::Value::Mapping(b), serde_yaml_ng::Value::Mapping(u)) =
            (&mut base, &user)
        {
            for (k, v) in u {
                b.insert(k.clone(), v.clone());
            }
        } else if !user.is_null() {
            return Err(D::Error::custom("`homographies` must be a mapping"));
        }
        serde_yaml_ng::from_value(base).map_err(D::Error::custom)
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
        let cfg_err = |key: String, reason: String| Error::Config {
            file: file.to_path_buf(),
            key,
            reason,
        };
        let user: Value = if text.trim().is_empty() {
            Value::Mapping(Mapping::new())
        } else {
            serde_yaml_ng::from_str(text).map_err(|e| cfg_err(String::new(), e.to_string()))?
        };
        let Value::Mapping(user) = user else {
            return Err(cfg_err(
                String::new(),
                "the document must be a mapping of sections".into(),
            ));
        };
        let defaults: Value = serde_yaml_ng::from_str(DEFAULTS_YAML)
            .map_err(|e| cfg_err(String::new(), format!("embedded defaults: {e}")))?;
        let merged = overlay_sections(defaults, user);
        let de = merged;
        serde_path_to_error::deserialize::<_, ExperimentConfig>(de).map_err(|e| {
            let key = e.path().to_string();
            let key = if key == "." { String::new() } else { key };
            let reason = explain(&key, &e.inner().to_string());
            cfg_err(key, reason)
        })
    }

    /// Validates every component; errors carry the key path of the component at fault.
    pub fn validate(&self, ctx: &BuildContext) -> Result<()> {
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
            at("model.encoder", m.encoder.validate(ctx))?;
            at(
                "model.heads.interest_point",
                m.heads.interest_point.validate(ctx),
            )?;
            at("model.heads.descriptor", m.heads.descriptor.validate(ctx))?;
            if let Some(h) = &m.heads.homography {
                at("model.heads.homography", h.validate(ctx))?;
            }
        }
        if let Some(t) = &self.train {
            t.validate().map_err(|e| keyed(e, "train"))?;
        }
        let i = &self.infer;
        if let Some(d) = &i.detector {
            at("infer.detector", d.validate(ctx))?;
        } else if self.model.is_none() {
            return Err(keyed(
                Error::msg(
                    "needs either `infer.detector` (classical pipeline) or a `model` section",
                ),
                "infer",
            ));
        }
        if !(i.threshold.is_finite() && (0.0..=1.0).contains(&i.threshold)) {
            return Err(keyed(
                Error::invalid("threshold", i.threshold, "must be in [0, 1]"),
                "infer.threshold",
            ));
        }
        if i.min_inliers < 4 {
            return Err(keyed(
                Error::invalid(
                    "min_inliers",
                    i.min_inliers,
                    "a homography needs at least 4",
                ),
                "infer.min_inliers",
            ));
        }
        at("infer.matcher", i.matcher.validate(ctx))?;
        at("infer.rejector", i.rejector.validate(ctx))?;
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
        crate::io::write_atomic(path, self.to_yaml()?.as_bytes())
    }
}

/// Gives an error raised by `validate` the key path of its component.
fn keyed(e: Error, key: &str) -> Error {
    match e {
        Error::Config {
            file,
            key: inner,
            reason,
        } => {
            let key = if inner.is_empty() {
                key.to_string()
            } else {
                format!("{key}.{inner}")
            };
            Error::Config { file, key, reason }
        }
        other => Error::Config {
            file: PathBuf::new(),
            key: key.to_string(),
            reason: other.to_string(),
        },
    }
}

fn in_file(e: Error, file: &Path) -> Error {
    match e {
        Error::Config {
            file: f,
            key,
            reason,
        } if f.as_os_str().is_empty() => Error::Config {
            file: file.to_path_buf(),
            key,
            reason,
        },
        other => other,
    }
}

/// Which slot a key path names, for listing the valid choices of an unknown `type`.
fn slot_of(key: &str) -> Option<ComponentKind> {
    let last = key.rsplit('.').next().unwrap_or(key);
    Some(match last {
        "detector" => ComponentKind::Detector,
        "acceptance" => ComponentKind::Acceptance,
        "encoder" => ComponentKind::Encoder,
        "interest_point" => ComponentKind::InterestPointHead,
        "descriptor" => ComponentKind::DescriptorHead,
        "homography" if key.contains("heads") => ComponentKind::HomographyHead,
        "matcher" => ComponentKind::Matcher,
        "rejector" => ComponentKind::Rejector,
        _ => return None,
    })
}

fn explain(key: &str, inner: &str) -> String {
    let unknown_type = inner.contains("unknown variant")
        || inner.contains("missing field `type`")
        || inner.contains("tag");
    match slot_of(key) {
        Some(kind) if unknown_type => {
            let choices = names(kind);
            let list = if choices.is_empty() {
                "none are linked into this build".to_string()
            } else {
                choices.join(", ")
            };
            format!("{inner}; valid {} types: {list}", kind.label())
        }
        _ => inner.to_string(),
    }
}

/// Overlays the user's sections on the defaults: `infer` always, the other sections only when
/// the user wrote them. A component mapping whose `type` differs from the default replaces it.
fn overlay_sections(defaults: Value, user: Mapping) -> Value {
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
    // A config with a model runs the learned pipeline unless it names a detector itself.
    let user_names_detector = user
        .get(&infer_key)
        .and_then(|i| i.get("detector"))
        .is_some();
    if user.contains_key(Value::String("model".into())) && !user_names_detector {
        if let Some(Value::Mapping(infer)) = out.get_mut(&infer_key) {
            infer.remove(Value::String("detector".into()));
        }
    }
    Value::Mapping(out)
}

fn overlay(default: Value, user: Value) -> Value {
    match (default, user) {
        (Value::Mapping(d), Value::Mapping(u)) => {
            let ty = Value::String("type".into());
            if let (Some(dt), Some(ut)) = (d.get(&ty), u.get(&ty)) {
                if dt != ut {
                    return Value::Mapping(u);
                }
            }
            let mut out = d;
            for (k, v) in u {
                let merged = match out.remove(&k) {
                    Some(dv) => overlay(dv, v),
                    None => v,
                };
                out.insert(k, merged);
            }
            Value::Mapping(out)
        }
        (_, u) => u,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn overlay_keeps_default_type_and_merges_fields() {
        let d = yaml("infer: { matcher: { type: mnn, metric: l2 }, rejector: { type: magsac } }");
        let out = overlay_sections(d, mapping("infer: { matcher: { ratio: 0.8 } }"));
        assert_eq!(out, yaml("infer: { matcher: { type: mnn, metric: l2, ratio: 0.8 }, rejector: { type: magsac } }"));
    }

    #[test]
    fn overlay_replaces_a_component_of_another_type() {
        let d = yaml("infer: { matcher: { type: mnn, metric: l2 } }");
        let out = overlay_sections(d, mapping("infer: { matcher: { type: other } }"));
        assert_eq!(out, yaml("infer: { matcher: { type: other } }"));
    }

    #[test]
    fn sections_the_user_omits_stay_out_except_infer() {
        let d = yaml("infer: { matcher: { type: mnn } }\nlabels: { num_homographies: 10 }");
        let out = overlay_sections(d, Mapping::new());
        assert_eq!(out, yaml("infer: { matcher: { type: mnn } }"));
    }

    #[test]
    fn a_model_drops_the_default_detector() {
        let d = yaml("infer: { detector: { type: rift2 }, matcher: { type: mnn } }");
        let out = overlay_sections(d, mapping("model: { encoder: { type: cnn } }"));
        assert_eq!(out.get("infer"), Some(&yaml("{ matcher: { type: mnn } }")));
    }

    #[test]
    fn non_mapping_document_is_rejected() {
        let e = ExperimentConfig::from_yaml_str("- a\n- b\n", "list.yaml")
            .unwrap_err()
            .to_string();
        assert!(e.contains("list.yaml") && e.contains("mapping"), "{e}");
    }

    #[test]
    fn unknown_top_level_key_names_it() {
        let e = ExperimentConfig::parse("trian: {}\n", Path::new("x.yaml"))
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.yaml") && e.contains("trian"), "{e}");
    }

    #[test]
    fn embedded_defaults_parse_as_yaml() {
        let v: Value = serde_yaml_ng::from_str(DEFAULTS_YAML).unwrap();
        assert!(v.get("infer").is_some());
    }
}
