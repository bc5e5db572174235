#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use xpoint_nn::Mode;

use crate::config::TrainConfig;
use xpoint_core::{BuildContext, Image, Spectrum};
use xpoint_encoders as _;
use xpoint_heads as _;
use xpoint_model::ModelConfig;
use xpoint_model::XPointModel;

use super::*;
use crate::data::{FolderPairs, ImagePair, Subset};
use crate::labels::{LabelHeader, PairLabels};

mod hom_grad;
mod schedule;

/// The tiny CNN model of the tests.
const TINY: &str = "
encoder: { type: cnn, channels: [1, 8, 8, 16, 16] }
heads:
  interest_point: { type: cell65, hidden: 16 }
  descriptor: { type: dense, hidden: 16, dim: 16 }
";

/// A small model with every stochastic part: SwinV2 with drop path, the hard label assignment
/// and the homography head's dropout.
const STOCHASTIC: &str = "
encoder:
  type: swin_v2
  embed_dim: 16
  depths: [2, 2]
  num_heads: [2, 4]
  window_size: 4
  drop_path_rate: 0.3
heads:
  interest_point: { type: cell65, hidden: 16, assignment: hard }
  descriptor: { type: dense, hidden: 16, dim: 16 }
  homography: { type: cost_volume, channels: [8, 8], hidden: 16, dropout: 0.5, crop: [64, 64] }
";

fn model(seed: u64) -> XPointModel {
    model_of(TINY, seed)
}

fn model_of(yaml: &str, seed: u64) -> XPointModel {
    let cfg: ModelConfig = serde_yaml_ng::from_str(yaml).unwrap();
    let ctx = BuildContext {
        seed,
        ..Default::default()
    };
    XPointModel::build(&cfg, &ctx).unwrap()
}

/// In-memory pairs: smooth random-ish images with corner labels at bright blobs.
#[derive(Debug)]
struct Synthetic(Vec<String>);

fn image(seed: usize, w: usize, h: usize) -> Image {
    let d = (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as f32, (i / w) as f32);
            let s = seed as f32;
            0.5 + 0.25 * ((x * 0.21 + s).sin() * (y * 0.17 - s).cos())
                + 0.2 * (((x + y) * 0.05 + s * 0.3).sin())
        })
        .collect();
    Image::from_gray(w, h, d).unwrap()
}

impl PairDataset for Synthetic {
    fn names(&self) -> &[String] {
        &self.0
    }
    fn modalities(&self) -> [String; 2] {
        ["a".into(), "b".into()]
    }
    fn load(&self, name: &str) -> Result<ImagePair> {
        let k: usize = name.parse().unwrap();
        Ok(ImagePair {
            name: name.into(),
            first: image(k, 96, 80),
            second: image(k + 1, 96, 80),
        })
    }
}

fn synthetic_labels(names: &[String], w: usize, h: usize) -> LabelSet {
    let pairs = names.iter().map(|n| {
        let k = n
            .bytes()
            .fold(0u32, |a, b| a.wrapping_mul(31).wrapping_add(u32::from(b)))
            % 1000;
        let pts: Vec<[u32; 2]> = (0..60u32)
            .map(|i| [(i * 37 + k * 11) % w as u32, (i * 53 + k * 7) % h as u32])
            .collect();
        PairLabels {
            name: n.clone(),
            width: w,
            height: h,
            shared: true,
            first: pts.clone(),
            second: pts,
        }
    });
    let header = LabelHeader::new(["a".into(), "b".into()], serde_json::Value::Null);
    LabelSet::from_pairs(header, pairs).unwrap()
}

fn tiny_cfg(steps: usize) -> TrainConfig {
    TrainConfig {
        steps: Some(steps),
        batch_size: 2,
        crop: [64, 64],
        lr: 1e-3,
        checkpoint_every: 2,
        keep_checkpoints: 2,
        ..Default::default()
    }
}

fn weights(m: &XPointModel) -> Vec<(String, Vec<f32>)> {
    m.store()
        .names()
        .unwrap()
        .into_iter()
        .map(|n| {
            let t = m.store().tensor(&n).unwrap().unwrap();
            (n, t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
        })
        .collect()
}

fn run(m: &XPointModel, cfg: &TrainConfig, out: &Path, resume: bool) -> TrainSummary {
    let names: Vec<String> = (0..4).map(|i| i.to_string()).collect();
    let data = Synthetic(names.clone());
    let labels = synthetic_labels(&names, 96, 80);
    let mut t = Trainer::new(m, cfg, &data, &labels).unwrap();
    let opts = TrainOptions {
        out: out.to_path_buf(),
        resume,
        ..Default::default()
    };
    t.run(&opts).unwrap()
}

#[test]
fn an_interrupt_checkpoints_and_stops_before_the_next_step() {
    let names: Vec<String> = (0..4).map(|i| i.to_string()).collect();
    let data = Synthetic(names.clone());
    let labels = synthetic_labels(&names, 96, 80);
    let m = model(3);
    let dir = tempfile::tempdir().unwrap();
    let flag = Arc::new(AtomicBool::new(false));
    let mut t = Trainer::new(&m, &tiny_cfg(4), &data, &labels).unwrap();
    let opts = TrainOptions {
        out: dir.path().to_path_buf(),
        interrupt: Some(flag.clone()),
        ..Default::default()
    };
    assert!(
        !t.run(&TrainOptions {
            resume: false,
            ..opts.clone()
        })
        .unwrap()
        .stopped
    );
    let mut t = Trainer::new(&m, &tiny_cfg(8), &data, &labels).unwrap();
    flag.store(true, Ordering::Relaxed);
    let s = t
        .run(&TrainOptions {
            resume: true,
            ..opts
        })
        .unwrap();
    assert!(s.stopped && s.steps == 4 && s.resumed_from == 4, "{s:?}");
    assert!(dir.path().join("checkpoints/step-00000004").is_dir());
}

#[test]
fn resuming_gives_the_same_steps_as_an_uninterrupted_run() {
    resume_matches_an_uninterrupted_run(TINY, 4, 2);
}

/// Stopped after 3 of 6 steps and resumed, a model with drop path, dropout and hard
/// assignment ends with the uninterrupted run's weights, bit for bit.
#[test]
fn resuming_a_stochastic_model_is_exact() {
    resume_matches_an_uninterrupted_run(STOCHASTIC, 6, 3);
}

/// The stochastic parts draw from the pass's seed and nothing else: one seed repeats a train
/// pass exactly, another gives other outputs.
#[test]
fn a_train_pass_is_a_function_of_its_seed() {
    let m = model_of(STOCHASTIC, 1);
    // Random values everywhere: SwinV2's initial block norms are zero, which would hide the
    // drop path.
    for (i, (name, dims)) in m.store().trainable_shapes().unwrap().iter().enumerate() {
        let r = xpoint_nn::seeded_uniform(100 + i as u64, -0.5f32, 0.5, dims.as_slice()).unwrap();
        m.store().set(name, &r).unwrap();
    }
    let x = xpoint_nn::seeded_uniform(4, 0f32, 1., (2, 1, 64, 64)).unwrap();
    let y = xpoint_nn::seeded_uniform(5, 0f32, 1., (2, 1, 64, 64)).unwrap();
    let pass = |seed| {
        let out = m.forward_pair(&x, &y, Mode::train(seed)).unwrap();
        let h = out.homography.unwrap();
        [out.first.features, out.second.logits, h]
            .iter()
            .map(|t| t.flatten_all().unwrap().to_vec1::<f32>().unwrap())
            .collect::<Vec<_>>()
    };
    let (a, b, c) = (pass(1), pass(1), pass(2));
    assert_eq!(a, b);
    for (i, (a, c)) in a.iter().zip(&c).enumerate() {
        assert!(a != c, "output {i} does not depend on the pass's seed");
    }
}

fn resume_matches_an_uninterrupted_run(yaml: &str, total: usize, stop: usize) {
    let dir = tempfile::tempdir().unwrap();
    let (a, b) = (dir.path().join("a"), dir.path().join("b"));
    let cfg = |steps| TrainConfig {
        checkpoint_every: 1,
        ..tiny_cfg(steps)
    };
    let whole = model_of(yaml, 1);
    run(&whole, &cfg(total), &a, false);
    let first = model_of(yaml, 1);
    let s = run(&first, &cfg(stop), &b, false);
    assert_eq!(s.steps, stop);
    // A fresh process: a differently initialised model, restored from the checkpoint.
    let resumed = model_of(yaml, 99);
    let s = run(&resumed, &cfg(total), &b, true);
    assert_eq!((s.resumed_from, s.steps), (stop, total));
    assert_eq!(
        weights(&whole),
        weights(&resumed),
        "weights at the end of the resumed run differ"
    );
    let log = |p: &Path| std::fs::read_to_string(p.join("metrics.jsonl")).unwrap();
    let strip = |t: String| -> Vec<(usize, f64)> {
        t.lines()
            .map(|l| {
                let r: MetricsRecord = serde_json::from_str(l).unwrap();
                (r.step, r.loss)
            })
            .collect()
    };
    assert_eq!(strip(log(&a)), strip(log(&b)));
    assert_eq!(checkpoint::list(&b).unwrap().len(), 2);
    assert!(b.join("final.safetensors").is_file() && b.join("loss.png").is_file());
}

#[test]
fn every_trainable_parameter_gets_a_gradient() {
    let m = model(3);
    let names: Vec<String> = (0..2).map(|i| i.to_string()).collect();
    let data = Synthetic(names.clone());
    let labels = synthetic_labels(&names, 96, 80);
    let t = Trainer::new(&m, &tiny_cfg(1), &data, &labels).unwrap();
    let batch = t.batch(&names, &mut stream(0, 0)).unwrap();
    let out = m
        .forward_pair(&batch.first.images, &batch.second.images, Mode::train(0))
        .unwrap();
    let g = t
        .losses(&out, &batch, Mode::train(0))
        .unwrap()
        .total
        .backward()
        .unwrap();
    for (n, v) in t.names.iter().zip(&t.vars) {
        let grad = g
            .get(v.as_tensor())
            .unwrap_or_else(|| panic!("{n}: no gradient"));
        let s: f32 = grad.abs().unwrap().sum_all().unwrap().to_scalar().unwrap();
        assert!(s > 0.0 && s.is_finite(), "{n}: gradient sum {s}");
    }
}

#[test]
fn the_loss_decreases_on_a_tiny_roadscene_set() {
    let Some(root) = xpoint_core::testutil::shared_dir("tiny training run") else {
        return;
    };
    let data = FolderPairs::open(root.join("data/roadscene/train"), None).unwrap();
    let names: Vec<String> = data.names()[..4].to_vec();
    let sub = Subset::new(&data, names.clone()).unwrap();
    // Each pair's labels on its own size (RoadScene's images differ in size).
    let pairs = names.iter().map(|n| {
        let img = data.load(n).unwrap().first;
        let one = synthetic_labels(std::slice::from_ref(n), img.width(), img.height());
        one.get(n).unwrap().clone()
    });
    let header = LabelHeader::new(["a".into(), "b".into()], serde_json::Value::Null);
    let labels = LabelSet::from_pairs(header, pairs).unwrap();
    let m = model(5);
    let cfg = TrainConfig {
        checkpoint_every: 100,
        ..tiny_cfg(30)
    };
    let dir = tempfile::tempdir().unwrap();
    let mut t = Trainer::new(&m, &cfg, &sub, &labels).unwrap();
    let opts = TrainOptions {
        out: dir.path().to_path_buf(),
        ..Default::default()
    };
    t.run(&opts).unwrap();
    let text = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
    let losses: Vec<f64> = text
        .lines()
        .map(|l| serde_json::from_str::<MetricsRecord>(l).unwrap().loss)
        .collect();
    assert_eq!(losses.len(), 30);
    let mean = |s: &[f64]| s.iter().sum::<f64>() / s.len() as f64;
    let (head, tail) = (mean(&losses[..5]), mean(&losses[25..]));
    println!("loss: first 5 steps {head:.4}, last 5 {tail:.4}");
    assert!(tail < head, "{head} -> {tail}");
}

#[test]
fn the_homography_head_trains_in_both_target_modes() {
    let yaml = format!(
        "{TINY}  homography: {{ type: cost_volume, channels: [8, 8], hidden: 16, crop: [64, 64] }}\n"
    );
    let mut losses = Vec::new();
    for compat in [false, true] {
        let cfg: ModelConfig = serde_yaml_ng::from_str(&yaml).unwrap();
        let m = XPointModel::build(&cfg, &BuildContext::default()).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let tc = TrainConfig {
            raw_homography_target: compat,
            ..tiny_cfg(2)
        };
        run(&m, &tc, dir.path(), false);
        let text = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
        for l in text.lines() {
            let r: MetricsRecord = serde_json::from_str(l).unwrap();
            assert!(r.homography.is_some_and(f64::is_finite) && r.loss.is_finite());
            losses.push(r.homography);
        }
    }
    // Same model, same draws: only the target differs, and with it every step's loss.
    let (normalised, raw) = losses.split_at(losses.len() / 2);
    assert_eq!(normalised.len(), raw.len());
    for (a, b) in normalised.iter().zip(raw) {
        assert_ne!(a, b, "the two target modes gave the same homography loss");
    }
}

#[test]
fn a_frozen_encoder_stays_put_and_validation_is_logged() {
    let m = model(7);
    let before = weights(&m);
    let dir = tempfile::tempdir().unwrap();
    let tc = TrainConfig {
        freeze_encoder_steps: 1,
        validation_fraction: 0.25,
        accumulate: 2,
        batch_size: 1,
        ..tiny_cfg(1)
    };
    run(&m, &tc, dir.path(), false);
    for ((n, a), (_, b)) in before.iter().zip(weights(&m)) {
        // Batch-norm running statistics move in every train-mode forward pass.
        if n.starts_with("encoder.") && (n.ends_with(".weight") || n.ends_with(".bias")) {
            let is_bn_stat = n.contains("running");
            assert!(is_bn_stat || *a == b, "{n} changed while frozen");
        }
    }
    assert_ne!(before, weights(&m));
    let text = std::fs::read_to_string(dir.path().join("metrics.jsonl")).unwrap();
    assert!(text.lines().any(|l| l.contains("\"kind\":\"val\"")));
}

/// `model.multispectral` with `random_pairs`: a slot's images may be of either spectrum, each
/// goes through its spectrum's encoder (mixed slots split), both encoders train, and
/// `freeze_encoder_steps` holds both.
#[test]
fn a_multispectral_model_trains_both_encoders_with_random_pairs() {
    let yaml = format!("multispectral: true\n{TINY}");
    let names: Vec<String> = (0..4).map(|i| i.to_string()).collect();
    let data = Synthetic(names.clone());
    let labels = synthetic_labels(&names, 96, 80);
    let cfg = TrainConfig {
        random_pairs: true,
        batch_size: 4,
        ..tiny_cfg(2)
    };
    let m = model_of(&yaml, 8);
    let t = Trainer::new(&m, &cfg, &data, &labels).unwrap();
    let mut rng = stream(0, 0);
    let mixed = (0..8).any(|_| {
        let b = t.batch(&names, &mut rng).unwrap();
        [&b.first.spectra, &b.second.spectra]
            .iter()
            .any(|s| s.contains(&Spectrum::Optical) && s.contains(&Spectrum::Thermal))
    });
    assert!(mixed, "random_pairs never mixed the spectra of a slot");

    let before = weights(&m);
    let dir = tempfile::tempdir().unwrap();
    run(&m, &cfg, dir.path(), false);
    let after = weights(&m);
    for name in [
        "encoder_optical.1.weight",
        "encoder_thermal.1.weight",
        "detector_head_convolutions.1.weight",
    ] {
        let at = |w: &[(String, Vec<f32>)]| w.iter().find(|(n, _)| n == name).unwrap().1.clone();
        assert_ne!(at(&before), at(&after), "{name} did not train");
    }

    let m = model_of(&yaml, 8);
    let before = weights(&m);
    let frozen = TrainConfig {
        freeze_encoder_steps: 1,
        ..tiny_cfg(1)
    };
    run(
        &m,
        &TrainConfig {
            random_pairs: true,
            ..frozen
        },
        &dir.path().join("frozen"),
        false,
    );
    for ((n, a), (_, b)) in before.iter().zip(weights(&m)) {
        if m.is_encoder_variable(n) && !n.contains("running") {
            assert_eq!(*a, b, "{n} changed while frozen");
        }
    }
}
