//! The component registry: one typetag config trait per slot, and an `inventory` catalog entry
//! per component so that `xpoint list` can describe everything that is linked in.
//!
//! A third-party crate adds a component by implementing the slot's config trait with
//! `#[typetag::serde(name = "...")]` and calling [`crate::register_component!`]; nothing in
//! xpoint needs to change.

use std::fmt::Debug;
use std::path::PathBuf;

use crate::tensor_ops::ParamStore;
use crate::traits::{
    BaseDetector, DescriptorHead, Encoder, HomographyHead, InterestPointHead, KeypointAcceptance,
    Matcher, OutlierRejector,
};
use crate::{Error, Result};

/// What `validate` and `build` may consult: where relative paths resolve, and sizes that one
/// component needs from another (they flow through here, never by editing config).
#[derive(Clone, Debug, Default)]
pub struct BuildContext {
    /// Folder that relative paths in the config are resolved against.
    pub base_dir: Option<PathBuf>,
    /// Seed for components that draw random numbers.
    pub seed: u64,
    /// Output channels of the encoder, for heads.
    pub encoder_channels: Option<usize>,
    /// Output stride of the encoder, for heads.
    pub encoder_stride: Option<usize>,
    /// The parameter store of the model being assembled: network components create their
    /// variables here, so that one store holds (and loads, saves, trains) the whole model.
    /// `None`: each component gets a store of its own.
    pub params: Option<ParamStore>,
}

impl BuildContext {
    /// The store a network component builds into: the shared [`BuildContext::params`], or a
    /// fresh one seeded from `seed + offset` (components use distinct offsets).
    pub fn store(&self, offset: u64) -> ParamStore {
        self.params
            .clone()
            .unwrap_or_else(|| ParamStore::new(self.seed.wrapping_add(offset)))
    }

    /// Loads a component's own `weights` file (if any) into the variables under `prefix`.
    pub fn load_component_weights(
        &self,
        store: &ParamStore,
        prefix: &str,
        weights: Option<&std::path::Path>,
    ) -> Result<()> {
        match weights {
            Some(w) => store.load_prefixed(&self.resolve(w), prefix),
            None => Ok(()),
        }
    }

    /// Resolves `path` against [`BuildContext::base_dir`].
    pub fn resolve(&self, path: &std::path::Path) -> PathBuf {
        match &self.base_dir {
            Some(dir) if path.is_relative() => dir.join(path),
            _ => path.to_path_buf(),
        }
    }
}

macro_rules! slot_config {
    ($(#[$doc:meta])* $name:ident => $runtime:ident) => {
        $(#[$doc])*
        #[typetag::serde(tag = "type")]
        pub trait $name: Debug + Send + Sync {
            /// Cheap checks of the values (no I/O, no weights).
            fn validate(&self, ctx: &BuildContext) -> Result<()>;
            /// Builds the runtime component (may load weights).
            fn build(&self, ctx: &BuildContext) -> Result<Box<dyn $runtime>>;
        }
    };
}

slot_config!(
    /// Config of a [`BaseDetector`] (`labels.detector`, `infer.detector`).
    DetectorConfig => BaseDetector
);
slot_config!(
    /// Config of a [`KeypointAcceptance`] rule (`labels.acceptance`).
    AcceptanceConfig => KeypointAcceptance
);
slot_config!(
    /// Config of an [`Encoder`] (`model.encoder`).
    EncoderConfig => Encoder
);
slot_config!(
    /// Config of an [`InterestPointHead`] (`model.heads.interest_point`).
    InterestPointHeadConfig => InterestPointHead
);
slot_config!(
    /// Config of a [`DescriptorHead`] (`model.heads.descriptor`).
    DescriptorHeadConfig => DescriptorHead
);
slot_config!(
    /// Config of a [`HomographyHead`] (`model.heads.homography`).
    HomographyHeadConfig => HomographyHead
);
slot_config!(
    /// Config of a [`Matcher`] (`infer.matcher`).
    MatcherConfig => Matcher
);
slot_config!(
    /// Config of an [`OutlierRejector`] (`infer.rejector`).
    RejectorConfig => OutlierRejector
);

/// The slot a component fills.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ComponentKind {
    /// A [`BaseDetector`].
    Detector,
    /// A [`KeypointAcceptance`] rule.
    Acceptance,
    /// An [`Encoder`].
    Encoder,
    /// An [`InterestPointHead`].
    InterestPointHead,
    /// A [`DescriptorHead`].
    DescriptorHead,
    /// A [`HomographyHead`].
    HomographyHead,
    /// A [`Matcher`].
    Matcher,
    /// An [`OutlierRejector`].
    Rejector,
}

impl ComponentKind {
    /// Every kind, in display order.
    pub const ALL: [ComponentKind; 8] = [
        ComponentKind::Detector,
        ComponentKind::Acceptance,
        ComponentKind::Encoder,
        ComponentKind::InterestPointHead,
        ComponentKind::DescriptorHead,
        ComponentKind::HomographyHead,
        ComponentKind::Matcher,
        ComponentKind::Rejector,
    ];

    /// Human-readable name of the slot.
    pub fn label(self) -> &'static str {
        match self {
            ComponentKind::Detector => "detector",
            ComponentKind::Acceptance => "acceptance",
            ComponentKind::Encoder => "encoder",
            ComponentKind::InterestPointHead => "interest-point head",
            ComponentKind::DescriptorHead => "descriptor head",
            ComponentKind::HomographyHead => "homography head",
            ComponentKind::Matcher => "matcher",
            ComponentKind::Rejector => "outlier rejector",
        }
    }
}

/// A catalog entry, submitted once per component with [`crate::register_component!`].
#[derive(Debug)]
pub struct ComponentInfo {
    /// The slot it fills.
    pub kind: ComponentKind,
    /// The registered `type` name (must equal the typetag name).
    pub name: &'static str,
    /// One line on what it is.
    pub summary: &'static str,
    /// A complete YAML mapping for the slot (including `type:`), parsed by a test.
    pub example_yaml: &'static str,
}

inventory::collect!(ComponentInfo);

/// Registers a component in the catalog.
///
/// ```ignore
/// xpoint_core::register_component!(Matcher, "mnn", "mutual nearest neighbours", "type: mnn\nmetric: l2\n");
/// ```
#[macro_export]
macro_rules! register_component {
    ($kind:ident, $name:expr, $summary:expr, $example:expr) => {
        $crate::inventory::submit! {
            $crate::registry::ComponentInfo {
                kind: $crate::registry::ComponentKind::$kind,
                name: $name,
                summary: $summary,
                example_yaml: $example,
            }
        }
    };
}

/// Every registered component, sorted by kind then name.
pub fn catalog() -> Vec<&'static ComponentInfo> {
    let mut all: Vec<_> = inventory::iter::<ComponentInfo>.into_iter().collect();
    all.sort_by(|a, b| (a.kind, a.name).cmp(&(b.kind, b.name)));
    all
}

/// Registered names for one slot, sorted.
pub fn names(kind: ComponentKind) -> Vec<&'static str> {
    catalog()
        .into_iter()
        .filter(|c| c.kind == kind)
        .map(|c| c.name)
        .collect()
}

/// Parses a component's example YAML through its slot's config trait, validates it and
/// round-trips it through serialisation. Used by tests, including third-party ones.
pub fn check_example(info: &ComponentInfo) -> Result<()> {
    let ctx = BuildContext::default();
    let fail = |reason: String| Error::Config {
        file: format!("<example of {}>", info.name).into(),
        key: String::new(),
        reason,
    };
    macro_rules! roundtrip {
        ($t:ty) => {{
            let cfg: Box<$t> =
                serde_yaml_ng::from_str(info.example_yaml).map_err(|e| fail(e.to_string()))?;
            cfg.validate(&ctx)?;
            let text = serde_yaml_ng::to_string(&cfg).map_err(|e| fail(e.to_string()))?;
            let again: Box<$t> = serde_yaml_ng::from_str(&text)
                .map_err(|e| fail(format!("re-parse of {text:?}: {e}")))?;
            let text2 = serde_yaml_ng::to_string(&again).map_err(|e| fail(e.to_string()))?;
            if text != text2 {
                return Err(fail(format!("round trip changed {text:?} into {text2:?}")));
            }
            let value: serde_yaml_ng::Value =
                serde_yaml_ng::from_str(&text).map_err(|e| fail(e.to_string()))?;
            let ty = value
                .get("type")
                .and_then(|v| v.as_str())
                .unwrap_or_default()
                .to_string();
            if ty != info.name {
                return Err(fail(format!(
                    "example serialises with type `{ty}`, catalog says `{}`",
                    info.name
                )));
            }
        }};
    }
    match info.kind {
        ComponentKind::Detector => roundtrip!(dyn DetectorConfig),
        ComponentKind::Acceptance => roundtrip!(dyn AcceptanceConfig),
        ComponentKind::Encoder => roundtrip!(dyn EncoderConfig),
        ComponentKind::InterestPointHead => roundtrip!(dyn InterestPointHeadConfig),
        ComponentKind::DescriptorHead => roundtrip!(dyn DescriptorHeadConfig),
        ComponentKind::HomographyHead => roundtrip!(dyn HomographyHeadConfig),
        ComponentKind::Matcher => roundtrip!(dyn MatcherConfig),
        ComponentKind::Rejector => roundtrip!(dyn RejectorConfig),
    }
    Ok(())
}
