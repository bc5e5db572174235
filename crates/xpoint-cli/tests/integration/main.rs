//! The integration tests of `xpoint-cli`, linked into one test binary to keep the build small.

mod common;

mod ablate;
mod benchmark;
mod cli;
mod convert;
mod eval;
mod large;
mod learned;
mod train;
