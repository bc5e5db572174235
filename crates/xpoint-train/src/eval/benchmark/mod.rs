//! Whole-image registration benchmarks: a folder of pairs with a true homography or
//! corresponding landmarks (`pairs.json`), made from aligned pairs by [`make_benchmark`] or
//! written by hand, registered and scored by [`evaluate_benchmark`].

mod make;
mod run;
mod spec;

#[cfg(test)]
mod tests;

pub use make::{make_benchmark, MakeBenchmarkOptions, SOURCE_FILE};
pub use run::{
    evaluate_benchmark, load_pair, score, BenchmarkOptions, BenchmarkReport, BenchmarkRow,
    BenchmarkSummary, LoadedPair, BENCHMARK_REPORT_FORMAT,
};
pub use spec::{Benchmark, BenchmarkPair, GroundTruth, PAIRS_FILE};
