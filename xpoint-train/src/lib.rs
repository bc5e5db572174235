//! Training-side stages of xpoint: pair datasets, augmentation, pseudo-label export by
//! homographic adaptation, and the trainer.
//!
//! Stage A (pseudo labels, spec §2) lives in [`labels`]: a base detector is run on an aligned
//! pair under random homographies, the two spectra's detections are combined by a
//! [`xpoint_core::KeypointAcceptance`] rule, and the result is written to a resumable
//! [`labels::LabelSet`] file. Pairs come from [`data`]. Evaluation on persisted test sets
//! (spec §7.5–§7.6) lives in [`eval`], and [`ablation`] runs all three stages for every row of an ablation table.

pub mod ablation;
pub mod data;
pub mod eval;
pub mod labels;
pub mod train;
