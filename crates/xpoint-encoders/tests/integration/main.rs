//! The integration tests of `xpoint-encoders`, linked into one test binary to keep the build small.

mod common;

mod cnn_parity;
mod swin_parity;
mod vmamba_parity;
