//! Head configs: defaults, validation errors naming the key, unknown keys rejected, catalog
//! examples round-trip, sizes taken from the build context.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{DType, Device, Tensor};
use xpoint_core::registry::{catalog, check_example, BuildContext};
use xpoint_heads::{CostVolumeHeadConfig, DenseDescriptorHeadConfig};
use xpoint_nn::registry::{DescriptorHeadConfig, HomographyHeadConfig, InterestPointHeadConfig};
use xpoint_nn::Mode;

fn ctx() -> BuildContext {
    BuildContext {
        encoder_channels: Some(16),
        encoder_stride: Some(8),
        ..Default::default()
    }
}

#[test]
fn catalog_examples_round_trip() {
    let mine = ["cell65", "dense", "cost_volume"];
    let found: Vec<_> = catalog()
        .into_iter()
        .filter(|c| mine.contains(&c.name))
        .collect();
    assert_eq!(found.len(), 3);
    for info in found {
        check_example(info).unwrap_or_else(|e| panic!("{}: {e}", info.name));
    }
}

#[test]
fn validation_names_the_key() {
    let c: Box<dyn InterestPointHeadConfig> =
        serde_yaml_ng::from_str("type: cell65\ndustbin_weight: -1\n").unwrap();
    assert!(c
        .validate(&ctx())
        .unwrap_err()
        .to_string()
        .contains("dustbin_weight"));
    let d = DenseDescriptorHeadConfig {
        threshold: f64::NAN,
        ..Default::default()
    };
    assert!(d
        .validate(&ctx())
        .unwrap_err()
        .to_string()
        .contains("threshold"));
    let h = CostVolumeHeadConfig {
        crop: [250, 256],
        ..Default::default()
    };
    assert!(h.validate(&ctx()).unwrap_err().to_string().contains("crop"));
    let e = serde_yaml_ng::from_str::<Box<dyn DescriptorHeadConfig>>("type: dense\ndims: 128\n")
        .unwrap_err();
    assert!(e.to_string().contains("dims"), "{e}");
    let e = serde_yaml_ng::from_str::<Box<dyn InterestPointHeadConfig>>(
        "type: cell65\nassignment: random\n",
    )
    .unwrap_err();
    assert!(e.to_string().contains("soft"), "{e}");
}

#[test]
fn heads_take_sizes_from_the_context() {
    let c: Box<dyn InterestPointHeadConfig> =
        serde_yaml_ng::from_str("type: cell65\nhidden: 8\n").unwrap();
    assert!(c.build(&BuildContext::default()).is_err());
    let head = c.build(&ctx()).unwrap();
    let f = xpoint_nn::seeded_uniform(1, 0f32, 1., (2, 16, 3, 4)).unwrap();
    let logits = head.forward_t(&f, Mode::Eval).unwrap();
    assert_eq!(logits.dims(), &[2, 65, 3, 4]);
    assert_eq!(head.probabilities(&logits).unwrap().dims(), &[2, 24, 32]);
    let labels = Tensor::zeros((2, 24, 32), DType::F32, &Device::Cpu).unwrap();
    assert!(head
        .loss(&logits, &labels, &labels.ones_like().unwrap(), Mode::Eval)
        .is_ok());
    assert!(head
        .loss(
            &logits,
            &labels.narrow(1, 0, 16).unwrap(),
            &labels,
            Mode::Eval
        )
        .is_err());

    let d: Box<dyn DescriptorHeadConfig> =
        serde_yaml_ng::from_str("type: dense\ndim: 32\nhidden: 8\n").unwrap();
    let dh = d.build(&ctx()).unwrap();
    assert_eq!(dh.forward_t(&f, Mode::Eval).unwrap().dims(), &[2, 32, 3, 4]);

    let h: Box<dyn HomographyHeadConfig> =
        serde_yaml_ng::from_str("type: cost_volume\ncrop: [48, 64]\n").unwrap();
    let hh = h.build(&ctx()).unwrap();
    let f = xpoint_nn::seeded_uniform(2, 0f32, 1., (2, 16, 6, 8)).unwrap();
    assert_eq!(hh.forward_t(&f, &f, Mode::Eval).unwrap().dims(), &[2, 8]);
    let wrong = xpoint_nn::seeded_uniform(3, 0f32, 1., (2, 16, 8, 8)).unwrap();
    assert!(hh.forward_t(&wrong, &wrong, Mode::Eval).is_err());
}
