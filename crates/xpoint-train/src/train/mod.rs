//! Stage B: training samples ([`sample`]), the trainer with checkpoints and exact resumption
//! ([`trainer`]), and its metrics log and plot.

pub mod augment;
pub mod checkpoint;
pub mod metrics;
pub mod sample;
pub mod trainer;

pub use sample::{collate, Batch, Sample, SampleBuilder, SlotBatch};
pub use trainer::{TrainOptions, TrainSummary, Trainer};

#[cfg(test)]
mod tests;
