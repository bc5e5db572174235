//! xpoint-nn: the network layer on candle. Tensor operations that candle lacks or gets wrong
//! for training, each with its backward ([`ops`]); layers, the parameter store, the optimiser
//! and its schedules; checkpoint import from PyTorch and safetensors ([`checkpoint`]); the
//! runtime and config traits of the network slots ([`traits`], [`registry`]); gradient checks.
//! Model-specific ops (VMamba's selective scan) live in their encoder's crate.

pub mod checkpoint;
pub mod mode;
pub mod ops;
pub mod registry;
pub mod traits;

#[cfg(any(test, feature = "testutil"))]
pub mod testutil;

pub use mode::Mode;
pub use ops::*;
pub use registry::{
    DescriptorHeadConfig, EncoderConfig, HomographyHeadConfig, InterestPointHeadConfig, NetContext,
};
pub use traits::{DescriptorHead, DescriptorLoss, Encoder, HomographyHead, InterestPointHead};
use xpoint_core::{Error, Result};

#[doc(hidden)]
pub use inventory;
