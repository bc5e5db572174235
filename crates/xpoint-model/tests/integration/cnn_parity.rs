//! Parity of the XPoint CNN model (our encoder and heads) with the reference module, at the
//! fixtures' tolerances (`../shared/fixtures/networks/*/README.md`).

#![allow(clippy::unwrap_used)] // test helpers: a failure should stop the test

use crate::common;
use xpoint_nn::Mode;

use candle_core::{Tensor, Var};
use common::{load, max_abs, max_of, networks, scalar, Model};
use xpoint_heads::{Assignment, Cell65HeadConfig, CostVolumeHead, CostVolumeHeadConfig};
use xpoint_nn::traits::{DescriptorHead, Encoder, HomographyHead, InterestPointHead};

#[test]
fn eval_outputs_match_reference() {
    let Some(dir) = networks("cnn eval parity") else {
        return;
    };
    let m = Model::reference(&dir, Cell65HeadConfig::default());
    let io = load(dir.join("xpoint_cnn").join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let f = m
            .encoder
            .forward_t(&io[&format!("input.{s}")], Mode::Eval)
            .unwrap();
        let logits = m.detector.forward_t(&f, Mode::Eval).unwrap();
        let d = max_abs(&logits, &io[&format!("{s}.logits")]);
        println!("{s}: logits max |Δ| {d:e} (tol 1e-4)");
        assert!(d <= 1e-4, "{s} logits {d}");
        let prob = m
            .detector
            .probabilities(&logits)
            .unwrap()
            .unsqueeze(1)
            .unwrap();
        let d = max_abs(&prob, &io[&format!("{s}.prob")]);
        println!("{s}: prob max |Δ| {d:e} (tol 1e-6)");
        assert!(d <= 1e-6, "{s} prob {d}");
        let desc = m.descriptor.forward_t(&f, Mode::Eval).unwrap();
        let d = max_abs(&desc, &io[&format!("{s}.desc")]);
        println!("{s}: desc max |Δ| {d:e} (tol 1e-5)");
        assert!(d <= 1e-5, "{s} desc {d}");
    }
}

/// Runs the pair through the model in train mode and returns the reference's total loss and
/// its parts: (total, det optical, det thermal, descriptor, positive, negative).
/// `manual`: run the encoder through `common::encoder_forward` (with the ReLU near-tie put on
/// the reference's side) instead of `CnnEncoder`.
fn train_losses(
    m: &Model,
    io: &std::collections::HashMap<String, Tensor>,
    cfg: &str,
    manual: bool,
) -> [Tensor; 6] {
    let enc = |x: &Tensor, thermal: bool| {
        if manual {
            common::encoder_forward(&m.store, x, thermal)
        } else {
            m.encoder.forward_t(x, Mode::train(0)).unwrap()
        }
    };
    let fo = enc(&io["input.optical"], false);
    let lo = m.detector.forward_t(&fo, Mode::train(0)).unwrap();
    let dsc_o = m.descriptor.forward_t(&fo, Mode::train(0)).unwrap();
    let ft = enc(&io["input.thermal"], true);
    let lt = m.detector.forward_t(&ft, Mode::train(0)).unwrap();
    let dsc_t = m.descriptor.forward_t(&ft, Mode::train(0)).unwrap();
    let det_o = m
        .detector
        .loss(
            &lo,
            &io[&format!("{cfg}.optical.keypoints")],
            &io["optical.valid_mask"],
            Mode::train(1),
        )
        .unwrap();
    let det_t = m
        .detector
        .loss(
            &lt,
            &io[&format!("{cfg}.thermal.keypoints")],
            &io["thermal.valid_mask"],
            Mode::train(2),
        )
        .unwrap();
    let desc = m
        .descriptor
        .loss(
            &dsc_o,
            &dsc_t,
            &io["optical.homography"],
            &io["thermal.homography"],
            &io["optical.valid_mask"],
            &io["thermal.valid_mask"],
        )
        .unwrap();
    let total = ((&det_o + &det_t).unwrap() + &desc.total).unwrap();
    [
        total,
        det_o,
        det_t,
        desc.total,
        desc.positive,
        desc.negative,
    ]
}

fn check_losses(cfg: &str, got: &[Tensor; 6], io: &std::collections::HashMap<String, Tensor>) {
    let names = [
        "loss",
        "detector_loss_optical",
        "detector_loss_thermal",
        "descriptor_loss",
        "descriptor_positive",
        "descriptor_negative",
    ];
    for (t, n) in got.iter().zip(names) {
        let (a, b) = (scalar(t), scalar(&io[&format!("{cfg}.{n}")]));
        let tol = 1e-5 * b.abs() + 1e-6;
        println!(
            "{cfg}.{n}: ours {a} reference {b} |Δ| {:e} (tol {tol:e})",
            (a - b).abs()
        );
        assert!((a - b).abs() <= tol, "{cfg}.{n}: {a} vs {b}");
    }
}

fn check_grads(
    m: &Model,
    total: &Tensor,
    io: &std::collections::HashMap<String, Tensor>,
    cfg: &str,
    rel: f32,
    abs: f32,
) {
    let grads = total.backward().unwrap();
    let mut worst = 0f32;
    let mut checked = 0;
    for (name, var) in m.store.trainable().unwrap() {
        let Some(want) = io.get(&format!("{cfg}.grad.{name}")) else {
            continue;
        };
        // XPOINT_GRAD_TABLE=1 prints a row per gradient as well; the assertions still hold.
        let Some(got) = grads.get(var.as_tensor()) else {
            panic!("{name}: no gradient");
        };
        let d = max_abs(got, want);
        let bound = rel * max_of(want) + abs;
        worst = worst.max(d / bound);
        if std::env::var("XPOINT_GRAD_TABLE").is_ok() {
            let diff = (got.to_dtype(candle_core::DType::F32).unwrap()
                - want.to_dtype(candle_core::DType::F32).unwrap())
            .unwrap();
            let l2 = |t: &Tensor| {
                t.sqr()
                    .unwrap()
                    .sum_all()
                    .unwrap()
                    .sqrt()
                    .unwrap()
                    .to_scalar::<f32>()
                    .unwrap()
            };
            let flat = diff
                .abs()
                .unwrap()
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            let big = flat.iter().filter(|&&v| v > bound).count();
            println!("{cfg} grad {name}: max |Δ| {d:e}, max |g| {:e}, ratio {:.3}, rel L2 {:e}, {big}/{} over", max_of(want), d / bound, l2(&diff) / l2(&want.to_dtype(candle_core::DType::F32).unwrap()), flat.len());
        }
        assert!(d <= bound, "{cfg} grad {name}: max |Δ| {d:e} > {bound:e}");
        checked += 1;
    }
    println!("{cfg}: {checked} gradients, worst |Δ|/tol = {worst:.3}");
    assert!(checked >= 32, "{cfg}: only {checked} gradients compared");
}

#[test]
fn soft_assignment_losses_and_gradients_match_reference() {
    let Some(dir) = networks("cnn soft train parity") else {
        return;
    };
    let m = Model::reference(&dir, Cell65HeadConfig::default());
    let io = load(dir.join("xpoint_cnn_train").join("io.safetensors"));
    check_losses("soft", &train_losses(&m, &io, "soft", false), &io);
    let got = train_losses(&m, &io, "soft", true);
    check_losses("soft", &got, &io);
    check_grads(&m, &got[0], &io, "soft", 1e-4, 1e-7);
}

#[test]
fn hard_assignment_losses_and_gradients_match_reference() {
    let Some(dir) = networks("cnn hard train parity") else {
        return;
    };
    let cfg = Cell65HeadConfig {
        assignment: Assignment::Hard,
        dustbin_weight: 1.0,
        ..Default::default()
    };
    let m = Model::reference(&dir, cfg);
    let io = load(dir.join("xpoint_cnn_train").join("io.safetensors"));
    check_losses("hard", &train_losses(&m, &io, "hard", false), &io);
    let got = train_losses(&m, &io, "hard", true);
    check_losses("hard", &got, &io);
    check_grads(&m, &got[0], &io, "hard", 2e-3, 1e-6);
}

#[test]
fn regnet_matches_reference() {
    let Some(dir) = networks("regnet parity") else {
        return;
    };
    let dir = dir.join("xpoint_regnet");
    let store = xpoint_nn::ParamStore::new(0);
    let head = CostVolumeHead::new(
        &CostVolumeHeadConfig::default(),
        48,
        8,
        &store.scope("hm_regressor"),
        store.clone(),
    )
    .unwrap();
    store.load(&dir.join("weights.safetensors")).unwrap();
    let io = load(dir.join("io.safetensors"));
    let (x1, x2) = (&io["input.x1"], &io["input.x2"]);
    let d = max_abs(&head.pooled(x1, x2, false).unwrap(), &io["act.pooled"]);
    println!("regnet pooled max |Δ| {d:e} (tol 1e-5)");
    assert!(d <= 1e-5);
    let out = head.forward_t(x1, x2, Mode::Eval).unwrap();
    let d = max_abs(&out, &io["output"]);
    println!("regnet output max |Δ| {d:e} (tol 1e-5)");
    assert!(d <= 1e-5);
    let loss = head.loss(&out, &io["hfour_points"]).unwrap();
    let (a, b) = (scalar(&loss), scalar(&io["homography_loss"]));
    println!("regnet loss ours {a} reference {b}");
    assert!((a - b).abs() <= 1e-5);
}

/// Every trainable variable of every model receives a non-zero gradient (guards against ops
/// that silently detach).
#[test]
fn every_trainable_variable_gets_a_gradient() {
    let Some(dir) = networks("gradient flow") else {
        return;
    };
    let io = load(dir.join("xpoint_cnn_train").join("io.safetensors"));
    for assignment in [Assignment::Soft, Assignment::Hard] {
        let m = Model::new(Cell65HeadConfig {
            assignment,
            ..Default::default()
        });
        let cfg = if assignment == Assignment::Soft {
            "soft"
        } else {
            "hard"
        };
        let got = train_losses(&m, &io, cfg, false);
        let grads = got[0].backward().unwrap();
        let vars = m.store.trainable().unwrap();
        assert_eq!(vars.len(), 8 * 4 + 2 * 8);
        for (name, var) in vars {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{name}: no gradient"));
            assert!(max_of(g) > 0.0, "{name}: zero gradient");
        }
    }
    // The homography head on 64×80 features at stride 8 (crop 64×80: 4×5 pooled positions).
    let store = xpoint_nn::ParamStore::new(5);
    let cfg = CostVolumeHeadConfig {
        crop: [64, 80],
        ..Default::default()
    };
    let head =
        CostVolumeHead::new(&cfg, 16, 8, &store.scope("hm_regressor"), store.clone()).unwrap();
    let f1 =
        Var::from_tensor(&xpoint_nn::seeded_normal(1, 0f32, 1., (2, 16, 8, 10)).unwrap()).unwrap();
    let f2 = (f1.as_tensor() * 0.5).unwrap();
    let pred = head.forward_t(f1.as_tensor(), &f2, Mode::train(0)).unwrap();
    let target = Tensor::new(
        &[
            [1f32, 2., -3., 0., 4., 1., -1., 2.],
            [0., 1., 1., 0., -2., 3., 1., 1.],
        ],
        &candle_core::Device::Cpu,
    )
    .unwrap();
    let grads = head.loss(&pred, &target).unwrap().backward().unwrap();
    for (name, var) in store.trainable().unwrap() {
        let g = grads
            .get(var.as_tensor())
            .unwrap_or_else(|| panic!("{name}: no gradient"));
        assert!(max_of(g) > 0.0, "{name}: zero gradient");
    }
}

#[test]
fn train_mode_outputs_match_reference() {
    let Some(dir) = networks("cnn train outputs") else {
        return;
    };
    let m = Model::reference(&dir, Cell65HeadConfig::default());
    let io = load(dir.join("xpoint_cnn_train").join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let f = m
            .encoder
            .forward_t(&io[&format!("input.{s}")], Mode::train(0))
            .unwrap();
        let d = max_abs(
            &m.detector.forward_t(&f, Mode::train(0)).unwrap(),
            &io[&format!("train.{s}.logits")],
        );
        println!("train {s}: logits max |Δ| {d:e}");
        assert!(d <= 1e-4);
        let d = max_abs(
            &m.descriptor.forward_t(&f, Mode::train(0)).unwrap(),
            &io[&format!("train.{s}.desc")],
        );
        println!("train {s}: desc max |Δ| {d:e}");
        assert!(d <= 1e-5);
    }
}

#[test]
fn keypoints_and_descriptors_match_reference() {
    let Some(dir) = networks("keypoint extraction parity") else {
        return;
    };
    let io = load(dir.join("xpoint_cnn").join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let prob = io[&format!("{s}.prob")]
            .squeeze(0)
            .unwrap()
            .squeeze(0)
            .unwrap();
        let (h, w) = prob.dims2().unwrap();
        for (tag, thr) in [("015", 0.015f32), ("001", 0.001)] {
            let cfg = xpoint_heads::ExtractConfig {
                detection_threshold: thr,
                ..Default::default()
            };
            let kps = xpoint_heads::extract_keypoints(&prob, &cfg).unwrap();
            let want = io[&format!("{s}.keypoints_{tag}")]
                .to_vec2::<i64>()
                .unwrap();
            let got: Vec<Vec<i64>> = kps.iter().map(|k| vec![k.y as i64, k.x as i64]).collect();
            assert_eq!(got, want, "{s} {tag}");
            let scores = Tensor::new(
                kps.iter().map(|k| k.score).collect::<Vec<_>>(),
                &candle_core::Device::Cpu,
            )
            .unwrap();
            assert!(max_abs(&scores, &io[&format!("{s}.scores_{tag}")]) <= 1e-6);
            let desc = io[&format!("{s}.desc")].squeeze(0).unwrap();
            let kd = xpoint_heads::sample_descriptors(&desc, &kps, h, w).unwrap();
            let d = max_abs(&kd, &io[&format!("{s}.kp_desc_{tag}")]);
            println!(
                "{s} {tag}: {} keypoints identical, kp_desc max |Δ| {d:e} (tol 1e-5)",
                kps.len()
            );
            assert!(d <= 1e-5);
        }
    }
}
