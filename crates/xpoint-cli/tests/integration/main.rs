//! The integration tests of `xpoint-cli`, linked into one test binary to keep the build small.

mod common;

mod ablate;
mod benchmark;
mod cli;
mod convert;
mod eval;
mod labels_hdf5;
mod large;
mod learned;
mod limits;
mod resume;
mod train;
