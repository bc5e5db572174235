//! Tensor operations that candle 0.11 lacks or gets wrong for training, each with a forward and
//! a backward pass (a custom op, or a composition of differentiable candle ops).
//!
//! Why this module exists: candle's fused `LayerNorm`, `rms_norm` and `softmax_last_dim` have no
//! backward and silently detach, `upsample_bilinear2d` has no backward, pooling has a backward
//! only when kernel == stride, and its conv2d input gradient goes through a slow transposed
//! convolution. Everything here is checked against finite differences, and against PyTorch
//! where fixtures exist (`grid_sample`).
//!
//! Tensors are NCHW; the custom ops compute in f32 on the CPU (other dtypes and devices fall back
//! to candle's ops where one exists, or are reported as errors).

mod activation;
mod bias;
mod bn_train;
mod conv;
mod conv_block;
mod conv_train;
mod eval;
pub mod gradcheck;
mod grid_sample;
mod layer_norm;
mod layers;
mod linear_op;
mod norm;
mod optim;
mod pad;
mod params;
mod pool;
pub mod random;
mod row_grads;
mod shuffle;
pub mod util;

pub use activation::{drop_path, drop_path_scales, dropout, gelu, relu, silu, softmax, softplus};
pub use bias::add_bias;
pub use conv::conv2d;
pub use conv_block::{conv_block_eval, conv_block_eval_pooled, Post};
pub use eval::F32View;
pub use grid_sample::grid_sample;
pub use layer_norm::{layer_norm, layer_norm2d};
pub use layers::{is_buffer_name, BatchNorm2d, Conv2d, Linear};
pub use linear_op::linear;
pub use norm::{batch_norm_eval, batch_norm_train, l2_normalize, relu_batch_norm_train};
pub use optim::{Adam, AdamConfig, LrSchedule};
pub use pad::reflection_pad2d;
pub use params::{PackPart, ParamInit, ParamStore, Scope};
pub use pool::{max_pool2d, max_pool_nms};
pub use random::{seeded_normal, seeded_uniform};
pub use row_grads::{
    column_sums, layer_norm_rows_backward, linear_rows_backward, linear_rows_input_grad, InputGrad,
};
pub use shuffle::{depth_to_space, depth_to_space_dcr, space_to_depth, space_to_depth_dcr};
pub use util::f32_slice;
pub use xpoint_kernels::{
    add_rows, box_muller, exp_in_place, exp_shifted_sum, gelu_backward_in_place, gelu_in_place,
    gelu_of, layer_norm_rows, layer_norm_rows_of, linear_rows, linear_rows_into, matmul_small,
    matmul_small_tn, par_concat, par_copy, par_copy_map, sigmoid_in_place, softplus_in_place,
};
