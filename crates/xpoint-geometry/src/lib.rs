//! xpoint-geometry: homographies estimated from correspondences (DLT, refinement, the 4-point
//! parameterisation), the random homography sampler, image and keypoint warping with valid
//! masks, and the evaluation metrics. Plain Rust on buffers: no tensors here.

mod dlt;
mod four_point;
pub mod metrics;
mod plausible;
mod refine;
mod sampler;
mod sampler_params;
pub mod warp;
mod warp_range;

pub use dlt::*;
pub use four_point::*;
pub use plausible::{bounding_box, Implausible, Plausibility};
pub use refine::*;
pub use sampler::*;
pub use sampler_params::{CornerHomographyParams, HomographyParams};
pub use warp_range::{sample_centred_homography, WarpRange};
pub use xpoint_core::{image_corners, Homography};
use xpoint_core::{Error, Image, Match, Point, Result};

/// `⌊x⌋` as an integer for finite `x` of moderate size (|x| < 2⁶²), without a call: x86-64's
/// baseline has no rounding instruction, and libm's `floor` per sample dominated warps and
/// samplers.
#[inline]
pub fn floor_i(x: f64) -> i64 {
    let t = x as i64;
    t - i64::from(x < t as f64)
}

#[cfg(test)]
mod tests {
    use super::floor_i;

    #[test]
    fn integer_floor_matches_floor() {
        let edge = |x: f64| {
            [
                x,
                f64::from_bits(x.to_bits() + 1),
                f64::from_bits(x.to_bits() - 1),
            ]
        };
        let mut xs = vec![0.0, -0.0, 0.5, -0.5, 1e-300, -1e-300, 2f64.powi(40)];
        for k in [1.0, 2.0, 3.0, 1e6, 2f64.powi(39)] {
            xs.extend(edge(k));
            xs.extend(edge(-k));
        }
        xs.extend((-4000..4000).map(|k| f64::from(k) * 0.25 + 0.001 * f64::from(k % 3)));
        for x in xs {
            assert_eq!(floor_i(x), x.floor() as i64, "{x:e}");
        }
    }
}
