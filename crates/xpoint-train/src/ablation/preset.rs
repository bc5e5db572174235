//! How much of each stage an ablation run does. `paper` runs every row as its file says;
//! `small` scales label export, training and the test set down to a CPU budget. A preset is
//! applied to a row's YAML before it is parsed, so the resolved config of every run says
//! exactly what ran.

use crate::config::DEFAULT_MIN_COUNT;
use serde_yaml_ng::{Mapping, Value};
use xpoint_core::{Error, Result};

/// The preset names, for error messages and `--help`.
pub const PRESETS: [&str; 2] = ["small", "paper"];

/// Stage sizes; `None` keeps the row file's (or the protocol's) value.
#[derive(Clone, Debug, PartialEq)]
pub struct Preset {
    /// The preset's name.
    pub name: String,
    /// Views per pair in label export (`labels.num_homographies`).
    pub num_homographies: Option<usize>,
    /// Optimiser steps (`train.steps`).
    pub steps: Option<usize>,
    /// Pairs per step (`train.batch_size`).
    pub batch_size: Option<usize>,
    /// Training crop `[height, width]` (`train.crop`, and the homography head's `crop`).
    pub crop: Option<[usize; 2]>,
    /// Training pairs used: the first this many of the shuffled training split.
    pub train_pairs: Option<usize>,
    /// Test pairs drawn from the held-out split (at most; all of it when it holds fewer).
    pub test_pairs: Option<usize>,
}

impl Preset {
    /// Every row as written; the whole held-out split is the test set.
    pub fn paper() -> Self {
        Preset {
            name: "paper".into(),
            num_homographies: None,
            steps: None,
            batch_size: None,
            crop: None,
            train_pairs: None,
            test_pairs: None,
        }
    }

    /// A run of every row on two CPU cores in about an hour: 3 label views, 60 steps of
    /// batch 2 on 128² crops from 48 pairs, 24 test pairs.
    pub fn small() -> Self {
        Preset {
            name: "small".into(),
            num_homographies: Some(3),
            steps: Some(60),
            batch_size: Some(2),
            crop: Some([128, 128]),
            train_pairs: Some(48),
            test_pairs: Some(24),
        }
    }

    /// The preset called `name`.
    pub fn by_name(name: &str) -> Result<Self> {
        match name {
            "small" => Ok(Preset::small()),
            "paper" => Ok(Preset::paper()),
            other => Err(Error::invalid(
                "preset",
                other,
                format!("valid presets: {}", PRESETS.join(", ")),
            )),
        }
    }

    /// Writes the preset's sizes into a row's YAML document: label views where it has a
    /// `labels` section, training sizes where it has a `model` section.
    pub fn apply(&self, doc: &mut Value) -> Result<()> {
        let root = doc
            .as_mapping_mut()
            .ok_or_else(|| Error::msg("a row config must be a YAML mapping"))?;
        if let (Some(n), Some(labels)) = (self.num_homographies, section(root, "labels")?) {
            labels.insert("num_homographies".into(), n.into());
            // Fewer views than the validity count would leave no pixel labelled.
            let min_count = labels
                .get("min_count")
                .and_then(Value::as_u64)
                .map_or(DEFAULT_MIN_COUNT, |m| m as usize);
            if min_count > n {
                labels.insert("min_count".into(), n.into());
            }
        }
        if !root.contains_key("model") {
            return Ok(());
        }
        if let Some(heads) = section(root, "model")?.and_then(|m| m.get_mut("heads")) {
            let hom = heads.as_mapping_mut().and_then(|h| h.get_mut("homography"));
            if let (Some(crop), Some(Value::Mapping(hom))) = (self.crop, hom) {
                hom.insert("crop".into(), crop_value(crop));
            }
        }
        if !root.contains_key("train") {
            root.insert("train".into(), Value::Mapping(Mapping::new()));
        }
        let Some(train) = section(root, "train")? else {
            return Ok(());
        };
        if let Some(n) = self.steps {
            train.insert("steps".into(), n.into());
        }
        if let Some(n) = self.batch_size {
            train.insert("batch_size".into(), n.into());
        }
        if let Some(crop) = self.crop {
            train.insert("crop".into(), crop_value(crop));
        }
        Ok(())
    }
}

fn crop_value([h, w]: [usize; 2]) -> Value {
    Value::Sequence(vec![h.into(), w.into()])
}

/// The mapping under `key`, `None` when absent; another kind of value is an error naming it.
fn section<'a>(root: &'a mut Mapping, key: &str) -> Result<Option<&'a mut Mapping>> {
    match root.get_mut(key) {
        None | Some(Value::Null) => Ok(None),
        Some(Value::Mapping(m)) => Ok(Some(m)),
        Some(_) => Err(Error::invalid(key, "(not a mapping)", "must be a mapping")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn applied(preset: &Preset, yaml: &str) -> Value {
        let mut doc: Value = serde_yaml_ng::from_str(yaml).unwrap();
        preset.apply(&mut doc).unwrap();
        doc
    }

    #[test]
    fn small_scales_labels_training_and_the_homography_head() {
        let doc = applied(
            &Preset::small(),
            "labels: { num_homographies: 10 }\n\
             model: { heads: { homography: { type: cost_volume } } }\n\
             train: { lr: 0.001 }\n",
        );
        let v = |path: &[&str]| {
            let mut x = &doc;
            for k in path {
                x = &x[*k];
            }
            serde_yaml_ng::to_string(x).unwrap().trim().to_string()
        };
        assert_eq!(v(&["labels", "num_homographies"]), "3");
        assert_eq!(v(&["labels", "min_count"]), "3");
        assert_eq!(v(&["train", "steps"]), "60");
        assert_eq!(v(&["train", "batch_size"]), "2");
        assert_eq!(v(&["train", "lr"]), "0.001");
        assert_eq!(v(&["train", "crop"]), "- 128\n- 128");
        assert_eq!(v(&["model", "heads", "homography", "crop"]), "- 128\n- 128");
    }

    #[test]
    fn rows_without_a_model_get_no_train_section_and_paper_changes_nothing() {
        let doc = applied(&Preset::small(), "infer: { detector: { type: rift2 } }\n");
        assert!(doc.get("train").is_none() && doc.get("labels").is_none());
        let yaml = "labels: { num_homographies: 10 }\nmodel: { encoder: { type: cnn } }\n";
        let before: Value = serde_yaml_ng::from_str(yaml).unwrap();
        let mut after = before.clone();
        Preset::paper().apply(&mut after).unwrap();
        let mut expected = before;
        expected
            .as_mapping_mut()
            .unwrap()
            .insert("train".into(), Value::Mapping(Mapping::new()));
        assert_eq!(after, expected);
    }

    #[test]
    fn bad_names_and_documents_are_errors() {
        let e = Preset::by_name("huge").unwrap_err().to_string();
        assert!(e.contains("huge") && e.contains("small, paper"), "{e}");
        let mut doc: Value = serde_yaml_ng::from_str("- 1\n").unwrap();
        assert!(Preset::small().apply(&mut doc).is_err());
        let mut doc: Value = serde_yaml_ng::from_str("labels: 3\n").unwrap();
        let e = Preset::small().apply(&mut doc).unwrap_err().to_string();
        assert!(e.contains("labels"), "{e}");
    }
}
