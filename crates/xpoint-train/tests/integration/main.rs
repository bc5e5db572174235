//! The integration tests of `xpoint-train`, linked into one test binary to keep the build small.

mod acceptance;
mod adaptation;
mod config;
mod data;
mod label_run;
mod ordering;
mod reference_hdf5;
