//! The one table from the reference's PyTorch key names to ours: named presets, each an ordered
//! list of rules. Our names are the reference module's own `state_dict` names, so the rules only
//! undo wrapping (DataParallel's `module.`, a segmentation model's `backbone.`), old names, and
//! entries that are not parameters of the module.

use std::borrow::Cow;

use crate::{Error, Result};

/// One key-name rule. Patterns are globs where `*` matches any run of characters (dots too).
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum KeyRule {
    /// Removes a leading prefix when present (`module.`).
    StripPrefix(Cow<'static, str>),
    /// Replaces a leading prefix when present.
    RenamePrefix {
        /// The prefix to replace.
        from: Cow<'static, str>,
        /// Its replacement.
        to: Cow<'static, str>,
    },
    /// Replaces every dotted segment equal to `from` (`layers.0.blocks.1.ln_1.weight`).
    RenameSegment {
        /// The segment to replace.
        from: Cow<'static, str>,
        /// Its replacement.
        to: Cow<'static, str>,
    },
    /// Drops keys matching the pattern (`*.num_batches_tracked`).
    Drop(Cow<'static, str>),
}

const fn strip(p: &'static str) -> KeyRule {
    KeyRule::StripPrefix(Cow::Borrowed(p))
}

const fn segment(from: &'static str, to: &'static str) -> KeyRule {
    KeyRule::RenameSegment {
        from: Cow::Borrowed(from),
        to: Cow::Borrowed(to),
    }
}

const fn rename(from: &'static str, to: &'static str) -> KeyRule {
    KeyRule::RenamePrefix {
        from: Cow::Borrowed(from),
        to: Cow::Borrowed(to),
    }
}

const fn drop_keys(p: &'static str) -> KeyRule {
    KeyRule::Drop(Cow::Borrowed(p))
}

/// The presets: name, what it reads, rules in order.
const PRESETS: &[(&str, &str, &[KeyRule])] = &[
    (
        "xpoint",
        "the reference XPoint module (`torch.save(model.state_dict())`, training checkpoints)",
        &[strip("module."), drop_keys("*.num_batches_tracked")],
    ),
    (
        // MagicLeap's names onto the `cnn` encoder and `cell65` / `dense` heads built without
        // batch norms and with zero padding (encoder modules: pad, conv, ReLU per unit, a pool
        // after each stage but the last).
        "superpoint",
        "MagicLeap's SuperPoint (`conv1a` … `convDb`) as the no-batch-norm CNN model",
        &[
            strip("module."),
            rename("conv1a.", "encoder.1."),
            rename("conv1b.", "encoder.4."),
            rename("conv2a.", "encoder.8."),
            rename("conv2b.", "encoder.11."),
            rename("conv3a.", "encoder.15."),
            rename("conv3b.", "encoder.18."),
            rename("conv4a.", "encoder.22."),
            rename("conv4b.", "encoder.25."),
            rename("convPa.", "detector_head_convolutions.1."),
            rename("convPb.", "detector_head_convolutions.4."),
            rename("convDa.", "descriptor_head_convolutions.1."),
            rename("convDb.", "descriptor_head_convolutions.4."),
        ],
    ),
    (
        // Spec 4.4: the VMamba ADE20K UperNet checkpoint, loaded into the encoder.
        "vmamba",
        "a VMamba segmentation checkpoint, its `backbone.` loaded as the encoder",
        &[
            strip("module."),
            strip("backbone."),
            drop_keys("decode_head.*"),
            drop_keys("auxiliary_head.*"),
            drop_keys("outnorm*"),
            drop_keys("*.num_batches_tracked"),
            segment("ln_1", "norm"),
            segment("self_attention", "op"),
        ],
    ),
    (
        // Spec 4.3 / 6.3: the ImageNet classifier is dropped; the index and mask buffers depend
        // on the input size and are rebuilt by the encoder.
        "swinv2",
        "a Swin-V2 checkpoint (`model` dict), classifier head and size-dependent buffers dropped",
        &[
            strip("module."),
            drop_keys("head.*"),
            drop_keys("*.relative_position_index"),
            drop_keys("*.attn_mask"),
            drop_keys("*.num_batches_tracked"),
        ],
    ),
];

impl KeyRule {
    /// The key after this rule: `None` when the rule drops it.
    pub fn apply(&self, key: &str) -> Option<String> {
        match self {
            KeyRule::StripPrefix(p) => {
                Some(key.strip_prefix(p.as_ref()).unwrap_or(key).to_string())
            }
            KeyRule::RenamePrefix { from, to } => Some(match key.strip_prefix(from.as_ref()) {
                Some(rest) => format!("{to}{rest}"),
                None => key.to_string(),
            }),
            KeyRule::RenameSegment { from, to } => Some(
                key.split('.')
                    .map(|s| if s == from.as_ref() { to.as_ref() } else { s })
                    .collect::<Vec<_>>()
                    .join("."),
            ),
            KeyRule::Drop(pattern) => (!glob_match(pattern, key)).then(|| key.to_string()),
        }
    }
}

/// `*` matches any run of characters; everything else matches itself.
fn glob_match(pattern: &str, text: &str) -> bool {
    let mut parts = pattern.split('*');
    let Some(first) = parts.next() else {
        return text.is_empty();
    };
    let Some(mut rest) = text.strip_prefix(first) else {
        return false;
    };
    let parts: Vec<&str> = parts.collect();
    let Some((last, middle)) = parts.split_last() else {
        return rest.is_empty(); // no `*` at all
    };
    // Leftmost match of each middle piece is optimal for a single-wildcard-kind glob.
    for piece in middle {
        match rest.find(piece) {
            Some(i) => rest = &rest[i + piece.len()..],
            None => return false,
        }
    }
    rest.ends_with(last)
}

/// An ordered list of [`KeyRule`]s, applied one after the other.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct KeyTable {
    name: String,
    rules: Vec<KeyRule>,
}

impl KeyTable {
    /// The preset names, in the order [`KeyTable::preset`] documents them.
    pub const PRESETS: [&'static str; 4] = ["xpoint", "superpoint", "vmamba", "swinv2"];

    /// A table of your own.
    pub fn new(name: impl Into<String>, rules: Vec<KeyRule>) -> Self {
        KeyTable {
            name: name.into(),
            rules,
        }
    }

    /// A named preset: `xpoint` (the reference XPoint module: strips `module.`, drops
    /// `num_batches_tracked`), `vmamba` (also strips `backbone.`, drops the segmentation heads
    /// and `outnorm*`, renames the legacy `ln_1` / `self_attention` to `norm` / `op`), `swinv2`
    /// (drops `head.*`, `relative_position_index` and `attn_mask`).
    pub fn preset(name: &str) -> Result<Self> {
        PRESETS
            .iter()
            .find(|(n, _, _)| *n == name)
            .map(|(n, _, rules)| KeyTable::new(*n, rules.to_vec()))
            .ok_or_else(|| {
                let valid = Self::PRESETS.join(", ");
                Error::invalid("table", name, format!("valid choices: {valid}"))
            })
    }

    /// A one-line description of preset `name`.
    pub fn describe(name: &str) -> Option<&'static str> {
        PRESETS.iter().find(|(n, _, _)| *n == name).map(|p| p.1)
    }

    /// The table's name.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// The rules, in the order they apply.
    pub fn rules(&self) -> &[KeyRule] {
        &self.rules
    }

    /// Our name for checkpoint key `key`, `None` when a rule drops it.
    pub fn map(&self, key: &str) -> Option<String> {
        self.rules
            .iter()
            .try_fold(key.to_string(), |k, rule| rule.apply(&k))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn preset(name: &str) -> KeyTable {
        KeyTable::preset(name).unwrap()
    }

    #[test]
    fn each_rule_kind() {
        let rename = KeyRule::RenamePrefix {
            from: "enc.".into(),
            to: "encoder.".into(),
        };
        assert_eq!(rename.apply("enc.1.weight").unwrap(), "encoder.1.weight");
        assert_eq!(rename.apply("xenc.1").unwrap(), "xenc.1");
        assert_eq!(strip("module.").apply("module.a.b").unwrap(), "a.b");
        assert_eq!(strip("module.").apply("a.module.b").unwrap(), "a.module.b");
        let seg = segment("ln_1", "norm");
        assert_eq!(
            seg.apply("layers.0.blocks.1.ln_1.weight").unwrap(),
            "layers.0.blocks.1.norm.weight"
        );
        assert_eq!(
            seg.apply("layers.0.xln_1.weight").unwrap(),
            "layers.0.xln_1.weight"
        );
        assert!(drop_keys("*.num_batches_tracked")
            .apply("encoder.3.num_batches_tracked")
            .is_none());
        assert!(drop_keys("head.*").apply("head.fc.weight").is_none());
        assert!(drop_keys("head.*").apply("layers.0.head.weight").is_some());
    }

    #[test]
    fn globs() {
        assert!(glob_match("a*c", "abc") && glob_match("a*c", "ac") && !glob_match("a*c", "acb"));
        assert!(glob_match("*", "") && glob_match("x", "x") && !glob_match("x", "xy"));
        assert!(glob_match("outnorm*", "outnorm0.weight") && !glob_match("outnorm*", "norm"));
        assert!(glob_match("*.attn*mask", "layers.0.blocks.1.attn_mask"));
        assert!(glob_match("a*b*b", "abbb") && !glob_match("a*b*b", "ab"));
    }

    #[test]
    fn xpoint_preset_is_identity_but_for_wrapping_and_counters() {
        let t = preset("xpoint");
        for k in [
            "encoder.1.weight",
            "encoder.3.running_mean",
            "detector_head_convolutions.4.bias",
        ] {
            assert_eq!(t.map(k).unwrap(), k);
            assert_eq!(t.map(&format!("module.{k}")).unwrap(), k);
        }
        assert!(t.map("module.encoder.3.num_batches_tracked").is_none());
    }

    #[test]
    fn vmamba_preset() {
        let t = preset("vmamba");
        let ours = "layers.0.blocks.0.op.x_proj_weight";
        assert_eq!(t.map(ours).unwrap(), ours);
        assert_eq!(t.map(&format!("backbone.{ours}")).unwrap(), ours);
        assert_eq!(
            t.map("backbone.patch_embed.5.weight").unwrap(),
            "patch_embed.5.weight"
        );
        assert_eq!(
            t.map("backbone.layers.2.blocks.1.self_attention.A_logs")
                .unwrap(),
            "layers.2.blocks.1.op.A_logs"
        );
        assert_eq!(
            t.map("layers.1.blocks.0.ln_1.bias").unwrap(),
            "layers.1.blocks.0.norm.bias"
        );
        for k in [
            "decode_head.conv_seg.weight",
            "auxiliary_head.bn.num_batches_tracked",
            "backbone.outnorm3.weight",
        ] {
            assert!(t.map(k).is_none(), "{k}");
        }
    }

    #[test]
    fn swinv2_preset() {
        let t = preset("swinv2");
        let keep = "layers.0.blocks.0.attn.relative_coords_table";
        assert_eq!(t.map(keep).unwrap(), keep);
        assert_eq!(t.map("module.norm.weight").unwrap(), "norm.weight");
        for k in [
            "head.fc.weight",
            "head.bias",
            "layers.0.blocks.1.attn_mask",
            "layers.1.blocks.0.attn.relative_position_index",
        ] {
            assert!(t.map(k).is_none(), "{k}");
        }
    }

    #[test]
    fn superpoint_names_map_onto_the_cnn_model() {
        let t = preset("superpoint");
        assert_eq!(t.map("conv1a.weight").unwrap(), "encoder.1.weight");
        assert_eq!(t.map("conv4b.bias").unwrap(), "encoder.25.bias");
        assert_eq!(
            t.map("module.convDb.weight").unwrap(),
            "descriptor_head_convolutions.4.weight"
        );
        assert_eq!(
            t.map("convPa.bias").unwrap(),
            "detector_head_convolutions.1.bias"
        );
    }

    #[test]
    fn unknown_preset_lists_choices() {
        let e = KeyTable::preset("resnet").unwrap_err().to_string();
        assert!(
            e.contains("resnet") && e.contains("xpoint, superpoint, vmamba, swinv2"),
            "{e}"
        );
        for n in KeyTable::PRESETS {
            assert!(KeyTable::describe(n).is_some());
            assert_eq!(preset(n).name(), n);
        }
    }
}
