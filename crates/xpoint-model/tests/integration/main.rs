//! Tests of whole models (an encoder with its heads) against the reference, linked into one
//! test binary to keep the build small.

mod common;

mod cnn_parity;
mod input_norm;
mod multispectral;
mod probability_map;
mod vmamba_model;
