//! xpoint-core: the contract every xpoint crate shares: the types, [`Image`], the one
//! [`Error`], the runtime traits of the classical slots, the component registry, atomic I/O,
//! the `infer` config section and the registration [`Pipeline`](pipeline::Pipeline). It
//! knows no tensors: the network layer (`xpoint-nn`) adds its slots on top.
//!
//! Conventions, written once: points are `(x, y)` in pixels with pixel centres at integer
//! coordinates and the origin at the top left; a [`Homography`] maps `src` to `dst`; images are
//! f32 in `[0, 1]`. Tensor indices `(row, col)` are converted only by [`Point::from_row_col`].

pub mod config;
pub mod error;
pub mod guided;
pub mod homography;
pub mod image;
pub mod io;
pub mod pipeline;
pub mod registry;
pub mod traits;
pub mod types;

#[cfg(any(test, feature = "testutil"))]
pub mod testutil;

pub use config::InferConfig;
pub use error::{Error, Result};
pub use homography::{image_corners, Homography};
pub use image::Image;
pub use pipeline::{Pipeline, Registration, Timings};
pub use registry::{BuildContext, ComponentInfo, ComponentKind};
pub use traits::{Acceptance, Detector, Estimate, Matcher, Rejector};
pub use types::{Descriptors, Features, Keypoint, Match, Matches, Point, Spectrum};

#[doc(hidden)]
pub use inventory;
