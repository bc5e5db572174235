//! Evaluation (stage C, fidelity §7.5–§7.6): persisted test sets of warped crops, the evaluator
//! that runs any [`xpoint_core::pipeline::Pipeline`] over one with a resumable result cache,
//! and the report it aggregates.

pub mod benchmark;
mod cache;
mod evaluate;
mod nn_map;
mod reference;
mod report;
mod test_set;

#[cfg(test)]
mod reference_tests;
#[cfg(test)]
mod tests;

pub use evaluate::{evaluate, evaluate_pair, EvalOptions};
pub use nn_map::{pooled_curves, DirectionEvidence, NnMapRow};
pub use reference::{ClassicalExtract, EvalProtocol};
pub use report::{
    Means, PairResult, PrCurves, Report, ReportMeta, ThresholdRow, PR_THRESHOLD_PX, REPORT_FORMAT,
};
pub use test_set::{
    test_homography_params, Crop, MaterialisedPair, Slot, TestPair, TestSet, TestSetOptions,
    TEST_SET_FORMAT, TEST_SET_VERSION,
};
