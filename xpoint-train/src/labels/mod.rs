//! Stage A: pseudo labels by multispectral homographic adaptation (spec §2).

pub mod acceptance;
pub mod adaptation;
pub mod labelset;
pub mod nms;
pub mod prob;
pub mod reference;
pub mod run;

pub use acceptance::{GaussianProductConfig, ProposedWindowConfig, Window, WindowConfig};
pub use adaptation::{Accumulator, AdaptationSettings, HomographicAdaptation};
pub use labelset::{LabelHeader, LabelSet, LabelWriter, PairLabels};
pub use reference::read_reference_labels;
pub use run::{header_for, label_dataset, pair_rng, LabelRunSummary};
