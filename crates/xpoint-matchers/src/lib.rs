//! Descriptor matchers and robust homography estimators for xpoint: mutual nearest neighbours,
//! RANSAC and MAGSAC++.

pub mod mnn;
pub mod ransac;
