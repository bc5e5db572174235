//! Classical base detectors for xpoint: RIFT2 (phase congruency, FAST, MIM descriptor) and SURF,
//! and `pyramid`, which runs any detector at several scales of the image.
//!
//! Each detector registers itself in the component catalog and as a `DetectorConfig` type.

pub mod pyramid;
pub mod rift2;
pub mod surf;
