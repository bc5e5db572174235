//! Shared helpers of the parity tests: fixture lookup, safetensors loading (bools as f32),
//! and the reference CNN model assembled from our components.

#![allow(dead_code, clippy::unwrap_used)] // test helpers: a failure should stop the test

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{DType, Device, Tensor};
use xpoint_encoders::{CnnEncoder, CnnEncoderConfig};
use xpoint_heads::{Cell65Head, Cell65HeadConfig, DenseDescriptorHead, DenseDescriptorHeadConfig};
use xpoint_nn::ParamStore;

/// `../shared/fixtures/networks`, or `None` (skip) when the shared folder is absent.
pub fn networks(test: &str) -> Option<PathBuf> {
    Some(
        xpoint_core::testutil::shared_dir(test)?
            .join("fixtures")
            .join("networks"),
    )
}

/// Every tensor of a safetensors file; bools become f32 0/1 (candle reads no bool).
pub fn load(path: PathBuf) -> HashMap<String, Tensor> {
    use safetensors::Dtype;
    let bytes = std::fs::read(&path).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let mut out = HashMap::new();
    for (name, view) in st.tensors() {
        let shape = view.shape().to_vec();
        let (dtype, is_bool) = match view.dtype() {
            Dtype::F32 => (DType::F32, false),
            Dtype::F16 => (DType::F16, false),
            Dtype::I64 => (DType::I64, false),
            Dtype::BOOL | Dtype::U8 => (DType::U8, view.dtype() == Dtype::BOOL),
            other => panic!("{name}: unexpected dtype {other:?}"),
        };
        let mut t = Tensor::from_raw_buffer(view.data(), dtype, &shape, &Device::Cpu).unwrap();
        if is_bool {
            t = t.to_dtype(DType::F32).unwrap();
        }
        out.insert(name, t);
    }
    out
}

pub use xpoint_nn::testutil::max_abs;

/// max |t|.
pub fn max_of(t: &Tensor) -> f32 {
    t.to_dtype(DType::F32)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar()
        .unwrap()
}

/// A scalar tensor (any of `()`, `(1,)`) as f32.
pub fn scalar(t: &Tensor) -> f32 {
    t.to_dtype(DType::F32)
        .unwrap()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()[0]
}

/// The reference XPoint CNN model: encoder and both heads in one store.
pub struct Model {
    pub store: ParamStore,
    pub encoder: CnnEncoder,
    pub detector: Cell65Head,
    pub descriptor: DenseDescriptorHead,
}

impl Model {
    pub fn new(det: Cell65HeadConfig) -> Model {
        let store = ParamStore::new(0);
        let encoder = CnnEncoder::new(
            &CnnEncoderConfig::default(),
            &store.scope("encoder"),
            store.clone(),
        )
        .unwrap();
        let detector = Cell65Head::new(
            &det,
            128,
            8,
            &store.scope("detector_head_convolutions"),
            store.clone(),
        )
        .unwrap();
        let descriptor = DenseDescriptorHead::new(
            &DenseDescriptorHeadConfig::default(),
            128,
            8,
            &store.scope("descriptor_head_convolutions"),
            store.clone(),
        )
        .unwrap();
        Model {
            store,
            encoder,
            detector,
            descriptor,
        }
    }

    /// The model with the fixture weights.
    pub fn reference(dir: &std::path::Path, det: Cell65HeadConfig) -> Model {
        let m = Model::new(det);
        m.store
            .load(&dir.join("xpoint_cnn").join("weights.safetensors"))
            .unwrap();
        m
    }
}

/// The reference encoder's forward written out with our layers on `store`'s variables (the
/// same computation as `CnnEncoder`), with one addition for the gradient fixtures: after the
/// convolution `encoder.32` of the thermal batch one pre-ReLU value is 1.9e-6, inside the
/// ~1e-6 f32 noise between two implementations, and the reference saw it below zero, where the
/// ReLU kills it. `flip_near_zero` puts values with |x| < 1e-5 after that convolution on the
/// reference's side (x → −|x|: the forward changes by < 4e-6, the ReLU mask follows the
/// reference whatever our summation order), so that every gradient can be compared at the
/// README tolerance.
pub fn encoder_forward(store: &ParamStore, x: &Tensor, flip_near_zero: bool) -> Tensor {
    use xpoint_nn::{max_pool2d, reflection_pad2d, relu};
    let s = store.scope("encoder");
    let chans = [1usize, 64, 64, 128, 128];
    let mut x = x.clone();
    let mut idx = 0;
    for st in 0..4 {
        for u in 0..2 {
            let cin = if u == 0 { chans[st] } else { chans[st + 1] };
            let conv = s
                .pp(idx + 1)
                .conv2d(cin, chans[st + 1], 3, 0, true)
                .unwrap();
            let bn = s.pp(idx + 3).batch_norm(chans[st + 1]).unwrap();
            x = conv
                .forward(&reflection_pad2d(&x, [1; 4]).unwrap())
                .unwrap();
            if flip_near_zero && idx + 1 == 32 {
                let near = x
                    .abs()
                    .unwrap()
                    .lt(1e-5)
                    .unwrap()
                    .to_dtype(DType::F32)
                    .unwrap();
                // Put them below zero, where the reference had them: x − near·(|x| + x).
                let up = (x.abs().unwrap() + &x).unwrap();
                x = (&x - (near * up).unwrap()).unwrap();
            }
            x = bn.forward_t(&relu(&x).unwrap(), true).unwrap();
            idx += 4;
        }
        if st < 3 {
            x = max_pool2d(&x, 2, 2, 0).unwrap();
            idx += 1;
        }
    }
    x
}
