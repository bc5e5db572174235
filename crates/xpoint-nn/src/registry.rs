//! The network slots' config traits, declared as the classical ones are, and what network
//! components read from the build context: the parameter store of the model being assembled.

use xpoint_core::registry::BuildContext;
use xpoint_core::slot_config;

use crate::traits::{DescriptorHead, Encoder, HomographyHead, InterestPointHead};
use crate::{ParamStore, Result};

slot_config!(
    /// Config of an [`Encoder`] (`model.encoder`).
    EncoderConfig => Encoder, Encoder
);
slot_config!(
    /// Config of an [`InterestPointHead`] (`model.heads.interest_point`).
    InterestPointHeadConfig => InterestPointHead, InterestPointHead
);
slot_config!(
    /// Config of a [`DescriptorHead`] (`model.heads.descriptor`).
    DescriptorHeadConfig => DescriptorHead, DescriptorHead
);
slot_config!(
    /// Config of a [`HomographyHead`] (`model.heads.homography`).
    HomographyHeadConfig => HomographyHead, HomographyHead
);

/// The parameter store a model is assembled into, kept in [`BuildContext::extensions`].
#[derive(Clone, Debug)]
struct SharedStore(ParamStore);

/// What network components read from a [`BuildContext`].
pub trait NetContext {
    /// The parameter store of the model being assembled, when one was set.
    fn params(&self) -> Option<ParamStore>;
    /// Makes `store` the one network components build into.
    fn set_params(&mut self, store: ParamStore);
    /// The store a network component builds into: the shared one, or a fresh one seeded from
    /// `seed + offset` (components use distinct offsets).
    fn store(&self, offset: u64) -> ParamStore;
    /// Loads a component's own `weights` file (if any) into the variables under `prefix`.
    fn load_component_weights(
        &self,
        store: &ParamStore,
        prefix: &str,
        weights: Option<&std::path::Path>,
    ) -> Result<()>;
}

impl NetContext for BuildContext {
    fn params(&self) -> Option<ParamStore> {
        self.extensions.get::<SharedStore>().map(|s| s.0.clone())
    }

    fn set_params(&mut self, store: ParamStore) {
        self.extensions.insert(SharedStore(store));
    }

    fn store(&self, offset: u64) -> ParamStore {
        self.params()
            .unwrap_or_else(|| ParamStore::new(self.seed.wrapping_add(offset)))
    }

    fn load_component_weights(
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
}
