//! Stage B: training samples ([`sample`]), the trainer with checkpoints and exact resumption
//! ([`trainer`]), its metrics log and plot, and the memory check before the first step
//! ([`memory`]).

pub mod augment;
pub mod checkpoint;
pub mod memory;
pub mod metrics;
pub mod sample;
pub mod trainer;
pub mod upscale;

pub use memory::{available_memory, MemoryEstimate};
pub use sample::{collate, Batch, Sample, SampleBuilder, SlotBatch};
pub use trainer::{TrainOptions, TrainSummary, Trainer};

#[cfg(test)]
mod tests;
