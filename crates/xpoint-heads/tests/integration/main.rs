//! The integration tests of `xpoint-heads`, linked into one test binary to keep the build small.
//! Tests of whole models (heads on an encoder) live in `xpoint-model`.

mod config;
mod detector_loss;
