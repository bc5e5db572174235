//! Image and keypoint warping by homographies (OpenCV `warpPerspective` semantics).

mod keypoints;
mod mask;
mod perspective;

pub use keypoints::*;
pub use mask::*;
pub use perspective::*;
