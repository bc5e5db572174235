//! The component registry: one typetag config trait per slot, and an `inventory` catalog entry
//! per component so that `xpoint list` can describe everything that is linked in.
//!
//! A third-party crate adds a component by implementing the slot's config trait inside
//! [`crate::component!`], which names it once for both; nothing in
//! xpoint needs to change.

use std::any::{Any, TypeId};
use std::collections::HashMap;
use std::fmt::Debug;
use std::path::PathBuf;
use std::sync::Arc;

use crate::traits::{Acceptance, Detector, Matcher, Rejector};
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
    /// Values that a family of components shares and the contract does not know (the network
    /// layer keeps the parameter store of the model being assembled here), one per type.
    pub extensions: Extensions,
}

impl BuildContext {
    /// Resolves `path` against [`BuildContext::base_dir`].
    pub fn resolve(&self, path: &std::path::Path) -> PathBuf {
        match &self.base_dir {
            Some(dir) if path.is_relative() => dir.join(path),
            _ => path.to_path_buf(),
        }
    }
}

/// A map from a type to one shared value of it, for [`BuildContext::extensions`].
#[derive(Clone, Default)]
pub struct Extensions {
    values: HashMap<TypeId, Arc<dyn Any + Send + Sync>>,
}

impl Extensions {
    /// Stores `value`, replacing the value of its type.
    pub fn insert<T: Any + Send + Sync>(&mut self, value: T) {
        self.values.insert(TypeId::of::<T>(), Arc::new(value));
    }

    /// The value of type `T`, when one was stored.
    pub fn get<T: Any + Send + Sync>(&self) -> Option<&T> {
        self.values
            .get(&TypeId::of::<T>())
            .and_then(|v| v.downcast_ref::<T>())
    }
}

impl Debug for Extensions {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Extensions({} values)", self.values.len())
    }
}

/// A slot's config trait object (`dyn MatcherConfig`, …): which kind it is, and how its
/// catalog example is checked. [`crate::slot_config!`] implements it.
pub trait Slot {
    /// The slot.
    const KIND: ComponentKind;
    /// Parses `info.example_yaml` through this config trait, validates it and round-trips it.
    fn check_example(info: &ComponentInfo) -> Result<()>;
}

/// Declares a slot's config trait (`#[typetag::serde(tag = "type")]`, `validate` and `build`)
/// and its [`Slot`] implementation. The network layer declares its slots with it too.
#[macro_export]
macro_rules! slot_config {
    ($(#[$doc:meta])* $name:ident => $runtime:ident, $kind:ident) => {
        $(#[$doc])*
        #[typetag::serde(tag = "type")]
        pub trait $name: ::std::fmt::Debug + Send + Sync {
            /// Cheap checks of the values (no I/O, no weights).
            fn validate(&self, ctx: &$crate::registry::BuildContext) -> $crate::Result<()>;
            /// Builds the runtime component (may load weights). The framework calls
            /// [`validate`](Self::validate) first (see `checked_build`).
            fn build(
                &self,
                ctx: &$crate::registry::BuildContext,
            ) -> $crate::Result<Box<dyn $runtime>>;
            /// Validates, then builds: how the framework builds every component.
            fn checked_build(
                &self,
                ctx: &$crate::registry::BuildContext,
            ) -> $crate::Result<Box<dyn $runtime>> {
                self.validate(ctx)?;
                self.build(ctx)
            }
        }

        impl $crate::registry::Slot for dyn $name {
            const KIND: $crate::registry::ComponentKind = $crate::registry::ComponentKind::$kind;
            fn check_example(info: &$crate::registry::ComponentInfo) -> $crate::Result<()> {
                $crate::registry::roundtrip_example::<dyn $name>(info, |c, ctx| c.validate(ctx))
            }
        }
    };
}

slot_config!(
    /// Config of a [`Detector`] (`labels.detector`, `infer.detector`).
    DetectorConfig => Detector, Detector
);
slot_config!(
    /// Config of a [`Acceptance`] rule (`labels.acceptance`).
    AcceptanceConfig => Acceptance, Acceptance
);
slot_config!(
    /// Config of a [`Matcher`] (`infer.matcher`).
    MatcherConfig => Matcher, Matcher
);
slot_config!(
    /// Config of an [`Rejector`] (`infer.rejector`).
    RejectorConfig => Rejector, Rejector
);

/// The slot a component fills.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum ComponentKind {
    /// A [`Detector`].
    Detector,
    /// A [`Acceptance`] rule.
    Acceptance,
    /// An encoder (`xpoint-nn`).
    Encoder,
    /// An interest-point head (`xpoint-nn`).
    InterestPointHead,
    /// A [`DescriptorHead`].
    DescriptorHead,
    /// A [`HomographyHead`].
    HomographyHead,
    /// A [`Matcher`].
    Matcher,
    /// An [`Rejector`].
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
    /// Checks the example through the slot's config trait ([`Slot::check_example`]).
    pub check: fn(&ComponentInfo) -> Result<()>,
}

inventory::collect!(ComponentInfo);

/// Implements a slot's config trait for a component and registers it, with its name written
/// once: the name serves as the typetag name (the YAML `type`) and the catalog entry's name.
///
/// ```ignore
/// xpoint_core::component! {
///     name: "mnn",
///     summary: "mutual nearest neighbours",
///     example: "type: mnn\nmetric: l2\n",
///     impl MatcherConfig for MnnConfig {
///         fn validate(&self, ctx: &BuildContext) -> Result<()> { Ok(()) }
///         fn build(&self, ctx: &BuildContext) -> Result<Box<dyn Matcher>> { todo!() }
///     }
/// }
/// ```
#[macro_export]
macro_rules! component {
    (
        name: $name:literal,
        summary: $summary:expr,
        example: $example:expr,
        impl $slot:ident for $ty:ty { $($body:tt)* }
    ) => {
        #[typetag::serde(name = $name)]
        impl $slot for $ty {
            $($body)*
        }

        $crate::register_component!(dyn $slot, $name, $summary, $example);
    };
}

/// Registers a component in the catalog, under the slot of its config trait object.
///
/// ```ignore
/// xpoint_core::register_component!(dyn MatcherConfig, "mnn", "mutual nearest neighbours", "type: mnn\nmetric: l2\n");
/// ```
#[macro_export]
macro_rules! register_component {
    ($slot:ty, $name:expr, $summary:expr, $example:expr) => {
        $crate::inventory::submit! {
            $crate::registry::ComponentInfo {
                kind: <$slot as $crate::registry::Slot>::KIND,
                name: $name,
                summary: $summary,
                example_yaml: $example,
                check: <$slot as $crate::registry::Slot>::check_example,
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
    (info.check)(info)
}

/// What [`Slot::check_example`] does for the config trait object `C`, with `validate` its
/// validation.
pub fn roundtrip_example<C>(
    info: &ComponentInfo,
    validate: impl Fn(&C, &BuildContext) -> Result<()>,
) -> Result<()>
where
    C: ?Sized,
    Box<C>: serde::Serialize + serde::de::DeserializeOwned,
{
    let ctx = BuildContext::default();
    let fail = |reason: String| Error::Config {
        file: format!("<example of {}>", info.name).into(),
        key: String::new(),
        reason,
    };
    let cfg: Box<C> =
        serde_yaml_ng::from_str(info.example_yaml).map_err(|e| fail(e.to_string()))?;
    validate(&cfg, &ctx)?;
    let text = serde_yaml_ng::to_string(&cfg).map_err(|e| fail(e.to_string()))?;
    let again: Box<C> =
        serde_yaml_ng::from_str(&text).map_err(|e| fail(format!("re-parse of {text:?}: {e}")))?;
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
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A matcher whose values are always invalid, and whose `build` must not run.
    #[derive(Debug, serde::Serialize, serde::Deserialize)]
    struct Refuses;

    #[typetag::serde(name = "refuses_in_test")]
    impl MatcherConfig for Refuses {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            Err(Error::invalid("ratio", 7, "in (0, 1]"))
        }

        fn build(&self, _ctx: &BuildContext) -> Result<Box<dyn Matcher>> {
            panic!("build ran before validate")
        }
    }

    #[test]
    fn the_framework_validates_before_it_builds() {
        let e = Refuses.checked_build(&BuildContext::default()).unwrap_err();
        assert!(
            matches!(e, Error::InvalidValue { ref key, .. } if key == "ratio"),
            "{e}"
        );
    }

    #[test]
    fn extensions_hold_one_value_per_type() {
        let mut ctx = BuildContext::default();
        assert_eq!(ctx.extensions.get::<u32>(), None);
        ctx.extensions.insert(3u32);
        ctx.extensions.insert(4u32);
        ctx.extensions.insert(String::from("x"));
        let copy = ctx.clone();
        assert_eq!(copy.extensions.get::<u32>(), Some(&4));
        assert_eq!(
            copy.extensions.get::<String>().map(String::as_str),
            Some("x")
        );
    }
}
