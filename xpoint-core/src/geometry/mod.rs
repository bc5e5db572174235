//! Geometry: homographies, their estimation from correspondences, parameterisations and the
//! random sampler. No tensors here.

mod dlt;
mod four_point;
mod homography;
mod refine;
mod sampler;
mod sampler_params;

pub use dlt::*;
pub use four_point::*;
pub use homography::{image_corners, Homography};
pub use refine::*;
pub use sampler::*;
pub use sampler_params::{CornerHomographyParams, HomographyParams};
