//! The integration tests of `xpoint-detectors`, linked into one test binary to keep the build small.

mod surf_common;

mod keypoints_only;
mod pyramid;
mod rift2_parity;
mod rift2_unit;
mod samples;
mod surf_invariance;
mod surf_parity;
mod surf_pins;
mod surf_repeatability;
