//! The integration tests of `xpoint-matchers`, linked into one test binary to keep the build small.

mod common;

mod catalog;
mod magsac_fixtures;
mod statistical;
