//! Classical base detectors for xpoint: RIFT2 (phase congruency, FAST, MIM descriptor) and SURF.
//!
//! Each detector registers itself in the component catalog and as a `DetectorConfig` type.

pub mod rift2;
pub mod surf;
