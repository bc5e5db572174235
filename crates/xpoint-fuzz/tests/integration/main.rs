//! The crate's integration tests, one binary (see docs/architecture.md, Tests).
#![allow(clippy::unwrap_used, clippy::expect_used)]

mod corpus;
mod fuzz_round;
mod make_corpus;
