//! xpoint-kernels: the numeric kernels under every xpoint crate, on plain f32 buffers:
//! single-precision GEMM (OpenBLAS behind the `openblas` feature, else the `gemm` crate),
//! vectorised maths (exp, softplus, sigmoid, SiLU, GELU), layer-norm and linear rows, small
//! matrix products, direct and Winograd convolution, parallel copies, buffer pools, and the process's
//! allocator and thread settings.
//!
//! This is the only crate that declares `extern "C"` functions or `#[target_feature]` code
//! (the RIFT2 detector's own SIMD rows excepted, see `docs/architecture.md`); it knows no
//! tensors.

pub mod blas;
pub mod conv_direct;
pub mod conv_stencil;
mod copy;
pub mod layer_norm;
pub mod memory;
pub mod pool;
pub mod random;
mod rows;
pub mod simd;
mod small_matmul;
pub mod threads;
mod vmath;
pub mod winograd;

pub use blas::{sgemm, sgemm_new, Operand};
pub use copy::{par_concat, par_copy, par_copy_map};
pub use random::box_muller;
pub use rows::{add_rows, layer_norm_rows, layer_norm_rows_of, linear_rows, linear_rows_into};
pub use small_matmul::{matmul_small, matmul_small_tn};
pub use vmath::{
    exp_in_place, exp_shifted_sum, gelu_backward_in_place, gelu_in_place, gelu_of,
    sigmoid_in_place, silu_backward_in_place, silu_in_place, softplus_in_place,
};
use xpoint_core::{Error, Result};
