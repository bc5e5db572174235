//! `model.input_norm: per_image`: each image standardised before the encoder, so that a
//! global change of brightness and contrast leaves the network's outputs unchanged; the
//! reference's `none` passes values as they are.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::Tensor;
use xpoint_core::registry::BuildContext;
use xpoint_model::{InputNorm, ModelConfig, XPointModel};
use xpoint_nn::Mode;

const TINY: &str = "
encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
heads:
  interest_point: { type: cell65, hidden: 16 }
  descriptor: { type: dense, hidden: 16, dim: 16 }
";

fn model(norm: &str) -> XPointModel {
    let cfg: ModelConfig = serde_yaml_ng::from_str(&format!("{TINY}input_norm: {norm}\n")).unwrap();
    XPointModel::build(&cfg, &BuildContext::default()).unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    v(a).iter()
        .zip(v(b))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

#[test]
fn per_image_standardisation_makes_outputs_invariant_to_brightness_and_contrast() {
    let x = xpoint_nn::seeded_uniform(3, 0f32, 1., (2, 1, 32, 32)).unwrap();
    // Each image of the batch dimmed and flattened differently.
    let scale = Tensor::new(&[0.3f32, 0.7], x.device())
        .unwrap()
        .reshape((2, 1, 1, 1))
        .unwrap();
    let y = x.broadcast_mul(&scale).unwrap().affine(1.0, 0.1).unwrap();
    let norm = model("per_image");
    let (a, b) = (
        norm.forward_t(&x, Mode::Eval).unwrap(),
        norm.forward_t(&y, Mode::Eval).unwrap(),
    );
    assert!(max_diff(&a.logits, &b.logits) < 1e-3);
    assert!(max_diff(&a.descriptors, &b.descriptors) < 1e-3);
    // A flat image stays finite.
    let flat = Tensor::full(0.5f32, (1, 1, 32, 32), x.device()).unwrap();
    let out = norm.forward_t(&flat, Mode::Eval).unwrap();
    let v = out.logits.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert!(v.iter().all(|x| x.is_finite()));
}

#[test]
fn the_default_is_the_references_and_is_not_written_out() {
    let cfg: ModelConfig = serde_yaml_ng::from_str(TINY).unwrap();
    assert_eq!(cfg.input_norm, InputNorm::None);
    let text = serde_yaml_ng::to_string(&cfg).unwrap();
    assert!(!text.contains("input_norm"), "{text}");
    let e = serde_yaml_ng::from_str::<ModelConfig>(&format!("{TINY}input_norm: global\n"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("per_image"), "{e}");
}
