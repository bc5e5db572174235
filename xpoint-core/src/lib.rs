//! xpoint-core: the types, traits, configuration, registry, geometry and warping shared by every
//! xpoint crate.
//!
//! Conventions, written once: points are `(x, y)` in pixels with pixel centres at integer
//! coordinates and the origin at the top left; a [`Homography`] maps `src` to `dst`; images are
//! f32 in `[0, 1]`. Tensor indices `(row, col)` are converted only by [`Point::from_row_col`].

pub mod checkpoint;
pub mod config;
pub mod error;
pub mod geometry;
pub mod image;
pub mod io;
pub mod memory;
pub mod metrics;
pub mod model;
pub mod pipeline;
pub mod plot;
pub mod pool;
pub mod registry;
pub mod tensor_ops;
pub mod threads;
pub mod traits;
pub mod types;
pub mod warp;

#[cfg(any(test, feature = "testutil"))]
pub mod testutil;

pub use config::ExperimentConfig;
pub use error::{Error, Result};
pub use geometry::Homography;
pub use image::Image;
pub use registry::{BuildContext, ComponentInfo, ComponentKind};
pub use traits::{BaseDetector, Encoder, Estimate, KeypointAcceptance, Matcher, OutlierRejector};
pub use types::{Descriptors, Features, Keypoint, Match, Matches, Point};

#[doc(hidden)]
pub use inventory;
