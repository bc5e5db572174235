//! Image and keypoint warping by homographies (OpenCV `warpPerspective` semantics), valid
//! masks, and PyTorch's `grid_sample` on plain buffers.

mod grid_sample;
mod keypoints;
mod mask;
mod perspective;

pub use grid_sample::{grid_sample, taps, GridSampleOptions, Padding, SampleFloat, Taps};
pub use keypoints::*;
pub use mask::*;
pub use perspective::*;
