//! Tables from the reference's PyTorch key names to ours: named, registered presets, each an
//! ordered list of rules; the crate that owns a model registers its table. Our names are the reference module's own `state_dict` names, so the rules only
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

impl KeyRule {
    /// [`KeyRule::StripPrefix`] of a static prefix.
    pub const fn strip(p: &'static str) -> KeyRule {
        KeyRule::StripPrefix(Cow::Borrowed(p))
    }

    /// [`KeyRule::RenameSegment`] of static names.
    pub const fn segment(from: &'static str, to: &'static str) -> KeyRule {
        KeyRule::RenameSegment {
            from: Cow::Borrowed(from),
            to: Cow::Borrowed(to),
        }
    }

    /// [`KeyRule::RenamePrefix`] of static prefixes.
    pub const fn rename(from: &'static str, to: &'static str) -> KeyRule {
        KeyRule::RenamePrefix {
            from: Cow::Borrowed(from),
            to: Cow::Borrowed(to),
        }
    }

    /// [`KeyRule::Drop`] of a static pattern.
    pub const fn drop_keys(p: &'static str) -> KeyRule {
        KeyRule::Drop(Cow::Borrowed(p))
    }
}

/// A named key table, submitted with [`crate::register_key_table!`] by the crate that owns
/// the model it imports into, so that a plugin encoder brings its own table.
#[derive(Debug)]
pub struct KeyTablePreset {
    /// The name `--table` and [`KeyTable::preset`] take.
    pub name: &'static str,
    /// What it reads, in one line.
    pub summary: &'static str,
    /// The rules, in order.
    pub rules: &'static [KeyRule],
}

inventory::collect!(KeyTablePreset);

/// Registers a named key table.
///
/// ```ignore
/// xpoint_nn::register_key_table!("myenc", "my encoder's checkpoints", [KeyRule::strip("module.")]);
/// ```
#[macro_export]
macro_rules! register_key_table {
    ($name:expr, $summary:expr, [$($rule:expr),* $(,)?]) => {
        $crate::inventory::submit! {
            $crate::checkpoint::KeyTablePreset {
                name: $name,
                summary: $summary,
                rules: &[$($rule),*],
            }
        }
    };
}

// The reference XPoint module's own state dict: our names are its names.
crate::register_key_table!(
    "xpoint",
    "the reference XPoint module (`torch.save(model.state_dict())`, training checkpoints)",
    [
        KeyRule::strip("module."),
        KeyRule::drop_keys("*.num_batches_tracked"),
    ]
);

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
    /// The registered table names, sorted.
    pub fn presets() -> Vec<&'static str> {
        let mut names: Vec<_> = inventory::iter::<KeyTablePreset>
            .into_iter()
            .map(|p| p.name)
            .collect();
        names.sort_unstable();
        names
    }

    /// A table of your own.
    pub fn new(name: impl Into<String>, rules: Vec<KeyRule>) -> Self {
        KeyTable {
            name: name.into(),
            rules,
        }
    }

    /// A registered table: `xpoint` (registered here: the reference XPoint module, strips
    /// `module.`, drops `num_batches_tracked`), and those the linked crates register (the
    /// encoders' `vmamba` and `swinv2`, the model's `superpoint`).
    pub fn preset(name: &str) -> Result<Self> {
        inventory::iter::<KeyTablePreset>
            .into_iter()
            .find(|p| p.name == name)
            .map(|p| KeyTable::new(p.name, p.rules.to_vec()))
            .ok_or_else(|| {
                let valid = Self::presets().join(", ");
                Error::invalid("table", name, format!("valid choices: {valid}"))
            })
    }

    /// A one-line description of table `name`.
    pub fn describe(name: &str) -> Option<&'static str> {
        inventory::iter::<KeyTablePreset>
            .into_iter()
            .find(|p| p.name == name)
            .map(|p| p.summary)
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
        assert_eq!(
            KeyRule::strip("module.").apply("module.a.b").unwrap(),
            "a.b"
        );
        assert_eq!(
            KeyRule::strip("module.").apply("a.module.b").unwrap(),
            "a.module.b"
        );
        let seg = KeyRule::segment("ln_1", "norm");
        assert_eq!(
            seg.apply("layers.0.blocks.1.ln_1.weight").unwrap(),
            "layers.0.blocks.1.norm.weight"
        );
        assert_eq!(
            seg.apply("layers.0.xln_1.weight").unwrap(),
            "layers.0.xln_1.weight"
        );
        assert!(KeyRule::drop_keys("*.num_batches_tracked")
            .apply("encoder.3.num_batches_tracked")
            .is_none());
        assert!(KeyRule::drop_keys("head.*")
            .apply("head.fc.weight")
            .is_none());
        assert!(KeyRule::drop_keys("head.*")
            .apply("layers.0.head.weight")
            .is_some());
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
    fn unknown_preset_lists_choices() {
        let e = KeyTable::preset("resnet").unwrap_err().to_string();
        assert!(e.contains("resnet") && e.contains("xpoint"), "{e}");
        for n in KeyTable::presets() {
            assert!(KeyTable::describe(n).is_some());
            assert_eq!(preset(n).name(), n);
        }
    }
}
