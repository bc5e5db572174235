//! Network encoders for xpoint on candle: the MultiPoint/SuperPoint CNN (`cnn`), Swin-T
//! (`swin`), SwinV2-T (`swin_v2`) and VMamba-T (`vmamba`).
//!
//! Every encoder maps `B×C_in×H×W` images to `B×C×H/8×W/8` features and is registered in the
//! component catalog (`xpoint list`).

pub mod cnn;
pub mod swin;
pub mod vmamba;

pub use cnn::{CnnEncoder, CnnEncoderConfig};
pub use swin::{SwinEncoder, SwinEncoderConfig, SwinV2EncoderConfig};
pub use vmamba::{VmambaEncoder, VmambaEncoderConfig};
