//! The integration tests of `xpoint-tests`, linked into one test binary to keep the build small.

mod ablation;
mod checkpoint;
mod config;
mod model;
mod pipeline;
mod plugin;
