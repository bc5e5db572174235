//! The integration tests of `xpoint-heads`, linked into one test binary to keep the build small.

mod common;

mod config;
mod parity;
