//! `model.multispectral`: an encoder per spectrum under `encoder_optical.*` and
//! `encoder_thermal.*`, the heads shared; images routed by their spectrum, in a mixed batch
//! too; weights saved and loaded with both, and a checkpoint of the other layout refused by
//! name; the learned detector sending a pair's first image through the optical encoder and the
//! second through the thermal one.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::sync::Arc;

use candle_core::{Device, Tensor};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Detector, Image, Spectrum};
use xpoint_model::{ExtractConfig, LearnedDetector, ModelConfig, XPointModel};
use xpoint_nn::Mode;

const TINY: &str = "
encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
heads:
  interest_point: { type: cell65, hidden: 16 }
  descriptor: { type: dense, hidden: 16, dim: 16 }
";

fn model(multispectral: bool, seed: u64) -> XPointModel {
    let mut cfg: ModelConfig = serde_yaml_ng::from_str(TINY).unwrap();
    cfg.multispectral = multispectral;
    let ctx = BuildContext {
        seed,
        ..Default::default()
    };
    XPointModel::build(&cfg, &ctx).unwrap()
}

fn count(m: &XPointModel, prefix: &str) -> usize {
    m.store()
        .shapes()
        .unwrap()
        .iter()
        .filter(|(n, _)| n.starts_with(prefix))
        .map(|(_, d)| d.iter().product::<usize>())
        .sum()
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1::<f32>().unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    values(a)
        .iter()
        .zip(values(b))
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn images(seed: u64, b: usize) -> Tensor {
    xpoint_nn::seeded_uniform(seed, 0f32, 1., (b, 1, 32, 32)).unwrap()
}

#[test]
fn a_multispectral_model_has_two_encoders_and_one_set_of_heads() {
    let (one, two) = (model(false, 1), model(true, 1));
    assert!(!one.is_multispectral() && two.is_multispectral());
    let shared = count(&one, "encoder.");
    assert!(shared > 0);
    assert_eq!(count(&two, "encoder_optical."), shared);
    assert_eq!(count(&two, "encoder_thermal."), shared);
    assert_eq!(count(&two, "encoder."), 0);
    let all = |m: &XPointModel| count(m, "");
    assert_eq!(all(&two), all(&one) + shared, "the heads are shared");
    assert!(two.is_encoder_variable("encoder_thermal.1.weight"));
    assert!(!two.is_encoder_variable("encoder.1.weight"));
    assert!(one.is_encoder_variable("encoder.1.weight"));
    assert!(!one.is_encoder_variable("detector_head_convolutions.1.weight"));
    // Independent initialisations.
    let w = |s: &str| two.store().tensor(s).unwrap().unwrap();
    assert!(
        max_diff(
            &w("encoder_optical.1.weight"),
            &w("encoder_thermal.1.weight")
        ) > 0.0
    );
}

#[test]
fn each_image_goes_through_its_spectrums_encoder() {
    let m = model(true, 2);
    let x = images(3, 1);
    let eval = |s: Spectrum| m.forward_as(&x, &[s], Mode::Eval).unwrap();
    let (o, t) = (eval(Spectrum::Optical), eval(Spectrum::Thermal));
    assert!(max_diff(&o.features, &t.features) > 1e-3);
    let direct = m
        .encoder_for(Spectrum::Thermal)
        .forward_t(&x, Mode::Eval)
        .unwrap();
    assert_eq!(max_diff(&t.features, &direct), 0.0);
    // With the thermal encoder a copy of the optical one, both spectra agree: the weights are
    // all that differs.
    for (name, _) in m.store().shapes().unwrap() {
        if let Some(rest) = name.strip_prefix("encoder_optical.") {
            let v = m.store().tensor(&name).unwrap().unwrap();
            m.store()
                .set(&format!("encoder_thermal.{rest}"), &v)
                .unwrap();
        }
    }
    assert_eq!(max_diff(&o.logits, &eval(Spectrum::Thermal).logits), 0.0);
    // One spectrum flag per image; the spectrum-less pass is refused.
    assert!(m.forward_as(&x, &[], Mode::Eval).is_err());
    let e = m.forward_t(&x, Mode::Eval).unwrap_err().to_string();
    assert!(e.contains("spectrum"), "{e}");
}

#[test]
fn a_mixed_batch_is_split_by_spectrum_and_put_back_in_order() {
    let m = model(true, 4);
    let x = images(5, 3);
    let spectra = [Spectrum::Thermal, Spectrum::Optical, Spectrum::Thermal];
    let mixed = m.forward_as(&x, &spectra, Mode::Eval).unwrap();
    for (i, &s) in spectra.iter().enumerate() {
        let xi = x.narrow(0, i, 1).unwrap();
        let alone = m.forward_as(&xi, &[s], Mode::Eval).unwrap();
        let row = |t: &Tensor| t.narrow(0, i, 1).unwrap();
        assert!(
            max_diff(&row(&mixed.features), &alone.features) < 1e-5,
            "image {i}"
        );
        assert!(max_diff(&row(&mixed.descriptors), &alone.descriptors) < 1e-5);
    }
    // In training mode both encoders receive gradients from one mixed batch.
    let out = m.forward_as(&x, &spectra, Mode::train(0)).unwrap();
    let grads = out
        .logits
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let named = m.store().named_grads(&grads).unwrap();
    for p in ["encoder_optical.1.weight", "encoder_thermal.1.weight"] {
        assert!(named.iter().any(|(n, _)| n == p), "{p} has no gradient");
    }
}

#[test]
fn weights_round_trip_and_the_other_layout_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let (two_path, one_path) = (
        dir.path().join("two.safetensors"),
        dir.path().join("one.safetensors"),
    );
    let two = model(true, 6);
    two.save_weights(&two_path).unwrap();
    model(false, 6).save_weights(&one_path).unwrap();

    let back = model(true, 7);
    back.load_weights(&two_path).unwrap();
    let x = images(8, 1);
    for s in [Spectrum::Optical, Spectrum::Thermal] {
        let a = two.forward_as(&x, &[s], Mode::Eval).unwrap();
        let b = back.forward_as(&x, &[s], Mode::Eval).unwrap();
        assert_eq!(max_diff(&a.logits, &b.logits), 0.0);
    }

    let e = model(true, 1)
        .load_weights(&one_path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("encoder_optical.") && e.contains("encoder."),
        "{e}"
    );
    assert!(e.contains("multispectral: false"), "{e}");
    let e = model(false, 1)
        .load_weights(&two_path)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("encoder_thermal.") || e.contains("encoder_optical."),
        "{e}"
    );
    assert!(e.contains("multispectral: true"), "{e}");
}

/// The reference's own names (`module.` of DataParallel, `num_batches_tracked`) import into
/// the two encoders.
#[test]
fn reference_names_of_both_encoders_import() {
    let two = model(true, 9);
    let mut map: HashMap<String, Tensor> = HashMap::new();
    for (name, _) in two.store().shapes().unwrap() {
        let t = two.store().tensor(&name).unwrap().unwrap().copy().unwrap();
        map.insert(format!("module.{name}"), t);
    }
    let tracked = Tensor::new(&[3i64], &Device::Cpu).unwrap();
    map.insert(
        "module.encoder_thermal.3.num_batches_tracked".into(),
        tracked,
    );
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("ref.safetensors");
    candle_core::safetensors::save(&map, &path).unwrap();
    let back = model(true, 10);
    let report = back.load_weights(&path).unwrap();
    assert!(
        report.missing.is_empty() && report.unused.is_empty(),
        "{report}"
    );
    let x = images(11, 1);
    let a = two
        .forward_as(&x, &[Spectrum::Thermal], Mode::Eval)
        .unwrap();
    let b = back
        .forward_as(&x, &[Spectrum::Thermal], Mode::Eval)
        .unwrap();
    assert_eq!(max_diff(&a.descriptors, &b.descriptors), 0.0);
}

#[test]
fn the_learned_detector_sends_a_pairs_images_to_their_encoders() {
    let extract = ExtractConfig {
        detection_threshold: 0.0,
        nms_size: 4,
        ..ExtractConfig::default()
    };
    let (w, h) = (48, 40);
    let data = (0..w * h)
        .map(|i| (((i % w) as f32 * 0.37).sin() * ((i / w) as f32 * 0.21).cos() + 1.0) / 2.0)
        .collect();
    let img = Image::from_gray(w, h, data).unwrap();

    let det = LearnedDetector::new(Arc::new(model(true, 12)), extract);
    let thermal = det.for_spectrum(Spectrum::Thermal).unwrap();
    let (a, b) = det.detect_pair(&img, &img).unwrap();
    assert_eq!(a, det.detect(&img).unwrap(), "the first image is optical");
    assert_eq!(
        b,
        thermal.detect(&img).unwrap(),
        "the second image is thermal"
    );
    assert_ne!(a.descriptors, b.descriptors);
    let map = |d: &dyn Detector| d.probability_map(&img).unwrap().unwrap().data;
    assert_ne!(map(&det), map(thermal.as_ref()));

    // A shared encoder has no per-spectrum detector: both images alike.
    let shared = LearnedDetector::new(Arc::new(model(false, 12)), extract);
    assert!(shared.for_spectrum(Spectrum::Thermal).is_none());
    let (a, b) = shared.detect_pair(&img, &img).unwrap();
    assert_eq!(a, b);
}

/// An encoder with packed parameters (SwinV2's attention) keeps its packs trainable under
/// both spectra's names.
#[test]
fn packed_encoder_parameters_train_in_both_encoders() {
    let yaml = "
multispectral: true
encoder: { type: swin_v2, embed_dim: 16, depths: [2, 2], num_heads: [2, 4], window_size: 4 }
heads:
  interest_point: { type: cell65, hidden: 16 }
  descriptor: { type: dense, hidden: 16, dim: 16 }
";
    let cfg: ModelConfig = serde_yaml_ng::from_str(yaml).unwrap();
    let m = XPointModel::build(&cfg, &BuildContext::default()).unwrap();
    let x = xpoint_nn::seeded_uniform(13, 0f32, 1., (2, 1, 64, 64)).unwrap();
    let spectra = [Spectrum::Optical, Spectrum::Thermal];
    let out = m.forward_as(&x, &spectra, Mode::train(0)).unwrap();
    let grads = out
        .logits
        .sqr()
        .unwrap()
        .sum_all()
        .unwrap()
        .backward()
        .unwrap();
    let trainable = m.store().trainable().unwrap();
    for prefix in ["encoder_optical.", "encoder_thermal."] {
        let mine: Vec<_> = trainable
            .iter()
            .filter(|(n, _)| n.starts_with(prefix))
            .collect();
        assert!(!mine.is_empty(), "{prefix}");
        let with_grad = mine
            .iter()
            .filter(|(_, v)| grads.get(v.as_tensor()).is_some())
            .count();
        assert!(
            with_grad * 2 > mine.len(),
            "{prefix}: {with_grad} of {} have gradients",
            mine.len()
        );
    }
}
