//! What every config file shares: the `infer` section of the pipeline, errors that name the
//! file and key path, the overlay of a user's YAML on defaults, and typed parsing with key-path
//! tracking. The experiment document built from these lives in `xpoint-train`.

use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_yaml_ng::Value;

use crate::error::UnknownComponent;
use crate::registry::{
    names, BuildContext, ComponentKind, DetectorConfig, MatcherConfig, RejectorConfig,
};
use crate::{Error, Result};

/// Inference: a detector (classical, or `type: learned` for the network), then matcher and
/// rejector.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InferConfig {
    /// Keypoints and descriptors.
    pub detector: Box<dyn DetectorConfig>,
    /// Fewest inliers for an estimate to count as a registration; below it `H` is null.
    #[serde(default = "defaults::min_inliers")]
    pub min_inliers: usize,
    /// Working size: images with more pixels are detected at a reduced scale (or refused when
    /// `downscale` is off); the homography is still reported in full-resolution pixels.
    #[serde(default = "defaults::max_pixels")]
    pub max_pixels: usize,
    /// Whether images above `max_pixels` are shrunk (`true`) or refused.
    #[serde(default = "defaults::yes")]
    pub downscale: bool,
    /// Guided matching after the first estimate (absent: off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub guided: Option<crate::guided::GuidedConfig>,
    /// Extra detector/matcher branches whose matches are pooled with the main branch's
    /// before the robust estimate (a hybrid of two pipelines).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub pool: Vec<crate::pipeline::Branch>,
    /// Descriptor matcher.
    pub matcher: Box<dyn MatcherConfig>,
    /// Robust homography estimator.
    pub rejector: Box<dyn RejectorConfig>,
}

impl InferConfig {
    /// Validates every component and value; errors carry their key path under `infer`.
    pub fn validate(&self, ctx: &BuildContext) -> Result<()> {
        let at = |key: &str, r: Result<()>| r.map_err(|e| keyed(e, key));
        at("infer.detector", self.detector.validate(ctx))?;
        if let Some(g) = &self.guided {
            at("infer.guided", g.validate())?;
        }
        for (i, b) in self.pool.iter().enumerate() {
            at(
                &format!("infer.pool.{i}.detector"),
                b.detector.validate(ctx),
            )?;
            at(&format!("infer.pool.{i}.matcher"), b.matcher.validate(ctx))?;
        }
        at("infer.max_pixels", check_max_pixels(self.max_pixels))?;
        if self.min_inliers < 4 {
            return Err(keyed(
                Error::invalid(
                    "min_inliers",
                    self.min_inliers,
                    "a homography needs at least 4",
                ),
                "infer.min_inliers",
            ));
        }
        at("infer.matcher", self.matcher.validate(ctx))?;
        at("infer.rejector", self.rejector.validate(ctx))
    }
}

/// Checks a working size (`infer.max_pixels`): at least a 64×64 image.
pub fn check_max_pixels(max_pixels: usize) -> Result<()> {
    if max_pixels < 64 * 64 {
        return Err(Error::invalid(
            "max_pixels",
            max_pixels,
            "must be at least 4096 (a 64×64 image)",
        ));
    }
    Ok(())
}

/// The `type` a component config is registered under (its tag when written as YAML).
pub fn component_type<T: Serialize + ?Sized>(component: &T) -> Result<String> {
    let v = serde_yaml_ng::to_value(component)
        .map_err(|e| Error::msg(format!("cannot write a component as YAML: {e}")))?;
    v.get("type")
        .and_then(Value::as_str)
        .map(String::from)
        .ok_or_else(|| Error::msg("a component config without a `type`"))
}

/// A copy of a component config with `key` set to `value`, through its YAML form, so that a
/// command-line flag can override one key of any component (for example `--weights`).
pub fn with_key<T: Serialize + DeserializeOwned>(
    component: &T,
    key: &str,
    value: impl Serialize,
) -> Result<T> {
    let bad = |e: serde_yaml_ng::Error| Error::invalid(key, "(override)", e.to_string());
    let mut v = serde_yaml_ng::to_value(component).map_err(bad)?;
    let Value::Mapping(m) = &mut v else {
        return Err(Error::msg("a component config that is not a mapping"));
    };
    m.insert(
        Value::String(key.into()),
        serde_yaml_ng::to_value(value).map_err(bad)?,
    );
    serde_yaml_ng::from_value(v).map_err(bad)
}

/// The defaults that several sections share, written once.
pub mod defaults {
    /// Detection threshold on a keypoint probability (fidelity §2.2).
    pub fn detection_threshold() -> f64 {
        0.015
    }
    /// Side of the NMS box in pixels.
    pub fn nms_size() -> usize {
        8
    }
    /// Fewest inliers for a registration.
    pub fn min_inliers() -> usize {
        crate::pipeline::DEFAULT_MIN_INLIERS
    }
    /// Working size of registration in pixels (4 Mpx): larger images are shrunk to it.
    pub fn max_pixels() -> usize {
        crate::pipeline::DEFAULT_MAX_PIXELS
    }
    /// `true`, for flags that default on.
    pub fn yes() -> bool {
        true
    }
}

/// Parses YAML `text` (standing for `file` in errors) into `T` after overlaying it on
/// `defaults` with `merge`; errors name the file and the key path, and an unknown component
/// `type` at one of `slots` lists the registered choices.
pub fn parse_document<T: DeserializeOwned>(
    text: &str,
    file: &Path,
    defaults: &str,
    merge: impl FnOnce(Value, serde_yaml_ng::Mapping) -> Value,
    slots: &[(&str, ComponentKind)],
) -> Result<T> {
    let cfg_err = |key: String, reason: String| Error::Config {
        file: file.to_path_buf(),
        key,
        reason,
    };
    let user: Value = if text.trim().is_empty() {
        Value::Mapping(serde_yaml_ng::Mapping::new())
    } else {
        serde_yaml_ng::from_str(text).map_err(|e| cfg_err(String::new(), e.to_string()))?
    };
    let Value::Mapping(user) = user else {
        return Err(cfg_err(
            String::new(),
            "the document must be a mapping of sections".into(),
        ));
    };
    let defaults: Value = serde_yaml_ng::from_str(defaults)
        .map_err(|e| cfg_err(String::new(), format!("embedded defaults: {e}")))?;
    let merged = merge(defaults, user);
    check_component_types(&merged, file, slots)?;
    serde_path_to_error::deserialize::<_, T>(merged).map_err(|e| {
        let key = e.path().to_string();
        let key = if key == "." { String::new() } else { key };
        let reason = e.inner().to_string();
        let reason = match extraction_hint(&reason) {
            Some(hint) => format!("{reason}; {hint}"),
            None => reason,
        };
        cfg_err(key, reason)
    })
}

/// Keys of the learned detector's keypoint extraction (fidelity §7.1).
const EXTRACTION_KEYS: [&str; 6] = [
    "threshold",
    "detection_threshold",
    "nms",
    "nms_size",
    "nms_iou",
    "top_k",
];

/// Why a keypoint-extraction key is refused where it was written: the reference's prediction
/// settings (threshold, NMS) belong to the learned detector, and a classical detector's
/// keypoints are final, except in the reference evaluation protocol.
fn extraction_hint(reason: &str) -> Option<String> {
    let field = reason.strip_prefix("unknown field `")?.split('`').next()?;
    EXTRACTION_KEYS.contains(&field).then(|| {
        format!(
            "`{field}` is a setting of the learned detector (`infer.detector: {{ type: learned, \
             detection_threshold: 0.015, nms_size: 8 }}`); a classical detector's keypoints are \
             not thresholded or suppressed, except under `eval.protocol: reference`, which \
             takes `eval.detection_threshold` and `eval.nms_size`"
        )
    })
}

/// Gives an error raised by `validate` the key path of its component.
pub fn keyed(e: Error, key: &str) -> Error {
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

pub fn in_file(e: Error, file: &Path) -> Error {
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

/// Checks the `type` of every component slot in `doc` against the registry, so that an
/// unknown or missing type is an error of its own kind ([`Error::UnknownComponent`]) naming
/// the key and the valid choices. `slots` are dotted key paths with their slot; absent or null
/// slots are skipped, other shapes are left to the typed parse.
pub fn check_component_types(
    doc: &Value,
    file: &Path,
    slots: &[(&str, ComponentKind)],
) -> Result<()> {
    for &(key, kind) in slots {
        let Some(Value::Mapping(slot)) = key.split('.').try_fold(doc, |v, k| v.get(k)) else {
            continue;
        };
        let name = match slot.get("type") {
            Some(Value::String(t)) => t.clone(),
            Some(other) => format!("{other:?}"),
            None => String::new(),
        };
        let choices = names(kind);
        if name.is_empty() || !choices.contains(&name.as_str()) {
            return Err(Error::UnknownComponent(Box::new(UnknownComponent {
                file: file.to_path_buf(),
                key: key.to_string(),
                kind: kind.label().to_string(),
                name,
                choices: choices.iter().map(|c| c.to_string()).collect(),
            })));
        }
    }
    Ok(())
}

/// Deserialises a `T` from the user's mapping overlaid on `base` with [`overlay`], so that a
/// partial mapping keeps the base's other values (for `deserialize_with` on sections whose
/// defaults differ from their type's `Default`).
pub fn overlay_on<'de, D, T>(d: D, base: T) -> std::result::Result<T, D::Error>
where
    D: serde::Deserializer<'de>,
    T: Serialize + DeserializeOwned,
{
    use serde::de::Error as _;
    let user = Value::deserialize(d)?;
    let base = serde_yaml_ng::to_value(base).map_err(D::Error::custom)?;
    let merged = match user {
        Value::Null => base,
        Value::Mapping(_) => overlay(base, user),
        _ => return Err(D::Error::custom("expected a mapping")),
    };
    serde_yaml_ng::from_value(merged).map_err(D::Error::custom)
}

/// Overlays `user` on `default`: mappings merge key by key, anything else is replaced. A
/// component mapping whose `type` differs from the default's replaces it whole.
pub fn overlay(default: Value, user: Value) -> Value {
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

    #[test]
    fn overlay_keeps_default_type_and_merges_fields() {
        let d = yaml("{ matcher: { type: mnn, metric: l2 }, rejector: { type: magsac } }");
        let out = overlay(d, yaml("{ matcher: { ratio: 0.8 } }"));
        assert_eq!(
            out,
            yaml("{ matcher: { type: mnn, metric: l2, ratio: 0.8 }, rejector: { type: magsac } }")
        );
    }

    #[test]
    fn overlay_replaces_a_component_of_another_type() {
        let d = yaml("{ matcher: { type: mnn, metric: l2 } }");
        let out = overlay(d, yaml("{ matcher: { type: other } }"));
        assert_eq!(out, yaml("{ matcher: { type: other } }"));
    }

    #[test]
    fn non_mapping_document_is_rejected() {
        let e = parse_document::<Value>("- a\n- b\n", Path::new("list.yaml"), "", |d, _| d, &[])
            .unwrap_err()
            .to_string();
        assert!(e.contains("list.yaml") && e.contains("mapping"), "{e}");
    }
}
