//! The `cell65` detector losses (cross-entropy, focal, blended) against closed forms and an
//! f64 re-computation on tiny logits, their gradients, and the config keys.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use candle_core::{Device, Tensor, Var};
use xpoint_core::registry::BuildContext;
use xpoint_heads::{Assignment, Cell65HeadConfig, DetectorLoss};
use xpoint_nn::registry::InterestPointHeadConfig;
use xpoint_nn::traits::InterestPointHead;
use xpoint_nn::Mode;

const K: usize = 64;

fn head(loss: DetectorLoss, assignment: Assignment, gamma: f64) -> Box<dyn InterestPointHead> {
    let cfg = Cell65HeadConfig {
        hidden: 8,
        loss,
        assignment,
        focal_gamma: gamma,
        ..Default::default()
    };
    let ctx = BuildContext {
        encoder_channels: Some(4),
        encoder_stride: Some(8),
        ..Default::default()
    };
    cfg.build(&ctx).unwrap()
}

/// A tiny problem: `B×65×Hc×Wc` logits, `B×H×W` labels and valid mask.
struct Case {
    b: usize,
    hc: usize,
    wc: usize,
    logits: Vec<f32>,
    labels: Vec<f32>,
    valid: Vec<f32>,
}

impl Case {
    fn new(b: usize, hc: usize, wc: usize, logits: Vec<f32>) -> Self {
        let n = b * 64 * hc * wc;
        Case {
            b,
            hc,
            wc,
            logits,
            labels: vec![0.0; n],
            valid: vec![1.0; n],
        }
    }
    fn w(&self) -> usize {
        8 * self.wc
    }
    fn pixel(&self, bi: usize, y: usize, x: usize) -> usize {
        (bi * 8 * self.hc + y) * self.w() + x
    }
    fn logit(&self, bi: usize, c: usize, i: usize, j: usize) -> f64 {
        f64::from(self.logits[((bi * (K + 1) + c) * self.hc + i) * self.wc + j])
    }
    fn tensors(&self) -> (Tensor, Tensor, Tensor) {
        let dev = Device::Cpu;
        let (h, w) = (8 * self.hc, self.w());
        (
            Tensor::from_vec(self.logits.clone(), (self.b, K + 1, self.hc, self.wc), &dev).unwrap(),
            Tensor::from_vec(self.labels.clone(), (self.b, h, w), &dev).unwrap(),
            Tensor::from_vec(self.valid.clone(), (self.b, h, w), &dev).unwrap(),
        )
    }
    fn loss(&self, head: &dyn InterestPointHead) -> f64 {
        let (l, k, v) = self.tensors();
        let t = head.loss(&l, &k, &v, Mode::Eval).unwrap();
        f64::from(t.to_scalar::<f32>().unwrap())
    }

    /// The reference's detector loss in f64 (fidelity §5.1); hard targets only for cells
    /// with at most one keypoint, where the draw does not matter.
    fn expected(&self, kind: DetectorLoss, soft: bool, gamma: f64) -> f64 {
        let (alpha, wd) = (0.25, 0.025);
        let mut cells = Vec::new(); // per image: (valid, weighted CE, focal, keypoint cell)
        for bi in 0..self.b {
            let mut img = Vec::new();
            for i in 0..self.hc {
                for j in 0..self.wc {
                    let px = |c: usize| self.pixel(bi, 8 * i + c / 8, 8 * j + c % 8);
                    let valid = (0..K).all(|c| self.valid[px(c)] > 0.5);
                    let lab: Vec<f64> = (0..K).map(|c| f64::from(self.labels[px(c)])).collect();
                    let n: f64 = lab.iter().sum();
                    assert!(soft || n <= 1.0);
                    let mut t: Vec<f64> = lab.iter().map(|l| l / (n + 1e-6)).collect();
                    if !soft && n == 1.0 {
                        t = lab.clone();
                    }
                    t.push(1.0 - t.iter().sum::<f64>());
                    let z: Vec<f64> = (0..=K).map(|c| self.logit(bi, c, i, j)).collect();
                    let m = z.iter().cloned().fold(f64::MIN, f64::max);
                    let lse = z.iter().map(|v| (v - m).exp()).sum::<f64>().ln() + m;
                    let logp: Vec<f64> = z.iter().map(|v| v - lse).collect();
                    let w = |c: usize| if c == K { wd } else { 1.0 };
                    let wce = -(0..=K).map(|c| w(c) * t[c] * logp[c]).sum::<f64>();
                    let ce = -(0..=K).map(|c| t[c] * logp[c]).sum::<f64>();
                    let focal = alpha * (1.0 - (-ce).exp()).powf(gamma) * ce;
                    let kp: f64 = (0..K).map(|c| logp[c].exp()).sum();
                    img.push((valid, wce, focal, kp > logp[K].exp()));
                }
            }
            cells.push(img);
        }
        let all: Vec<_> = cells.iter().flatten().filter(|c| c.0).collect();
        let r = all.iter().filter(|c| c.3).count() as f64 / all.len().max(1) as f64;
        let blend = ((0.0015 - r) / 0.0015).clamp(0.0, 1.0);
        let per_cell = |c: &(bool, f64, f64, bool)| match kind {
            DetectorLoss::CrossEntropy => c.1,
            DetectorLoss::Focal => c.2,
            DetectorLoss::CrossEntropyFocalBlended => (1.0 - blend) * c.1 + blend * c.2,
        };
        let per_image: Vec<f64> = cells
            .iter()
            .map(|img| {
                let v: Vec<_> = img.iter().filter(|c| c.0).collect();
                v.iter().map(|c| per_cell(c)).sum::<f64>() / v.len().max(1) as f64
            })
            .collect();
        per_image.iter().sum::<f64>() / self.b as f64
    }
}

fn close(got: f64, want: f64, what: &str) {
    assert!(
        (got - want).abs() <= 2e-5 * want.abs().max(1.0),
        "{what}: got {got}, want {want}"
    );
}

/// Seeded logits in [-2, 2) for two images of 2×3 cells; image 0 has one keypoint in cell
/// (0, 0), two in cell (1, 2) and an invalid pixel in cell (0, 1); image 1 one keypoint.
fn random_case(two_per_cell: bool) -> Case {
    let n = 2 * (K + 1) * 2 * 3;
    let logits = xpoint_nn::seeded_uniform(7, -2f32, 2., n)
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let mut c = Case::new(2, 2, 3, logits);
    let p = c.pixel(0, 3, 5);
    c.labels[p] = 1.0;
    let p = c.pixel(0, 8 + 1, 16 + 2);
    c.labels[p] = 1.0;
    if two_per_cell {
        let p = c.pixel(0, 8 + 6, 16 + 7);
        c.labels[p] = 1.0;
    }
    let p = c.pixel(1, 12, 3);
    c.labels[p] = 1.0;
    let p = c.pixel(0, 2, 8 + 4);
    c.valid[p] = 0.0;
    c
}

#[test]
fn uniform_logits_give_the_closed_forms() {
    // One image, one cell, all 65 logits equal: p = 1/65, the dustbin is the target.
    let c = Case::new(1, 1, 1, vec![0.0; K + 1]);
    let ln65 = 65f64.ln();
    for a in [Assignment::Soft, Assignment::Hard] {
        let ce = c.loss(head(DetectorLoss::CrossEntropy, a, 2.0).as_ref());
        close(ce, 0.025 * ln65, "weighted CE");
        let focal = c.loss(head(DetectorLoss::Focal, a, 2.0).as_ref());
        close(focal, 0.25 * (64.0f64 / 65.0).powi(2) * ln65, "focal");
        // The summed keypoint probability 64/65 beats the dustbin's 1/65: r = 1, b = 0, the
        // blend is the cross-entropy.
        let blended = c.loss(head(DetectorLoss::CrossEntropyFocalBlended, a, 2.0).as_ref());
        close(blended, ce, "blended at r = 1");
        let flat = c.loss(head(DetectorLoss::Focal, a, 0.0).as_ref());
        close(flat, 0.25 * ln65, "focal with gamma 0");
    }
}

#[test]
fn losses_match_an_f64_computation_for_hard_and_soft_targets() {
    for (soft, a) in [(true, Assignment::Soft), (false, Assignment::Hard)] {
        let c = random_case(soft);
        for kind in [
            DetectorLoss::CrossEntropy,
            DetectorLoss::Focal,
            DetectorLoss::CrossEntropyFocalBlended,
        ] {
            for gamma in [2.0, 0.5] {
                let got = c.loss(head(kind, a, gamma).as_ref());
                close(
                    got,
                    c.expected(kind, soft, gamma),
                    &format!("{kind:?} {a:?} gamma {gamma}"),
                );
            }
        }
    }
}

/// 1000 cells, one of them predicted a keypoint cell: r = 1/1000 gives b = 1/3; with a quarter
/// of the cells invalid, r = 1/750 and b = 1/9 (only valid cells count).
#[test]
fn the_blend_follows_the_share_of_predicted_keypoint_cells() {
    let (hc, wc) = (20, 50);
    let mut logits = vec![0f32; (K + 1) * hc * wc];
    for cell in 0..hc * wc {
        logits[K * hc * wc + cell] = 5.0;
    }
    logits[7 * wc + 3] = 10.0; // class 0 of cell (7, 3)
    let mut c = Case::new(1, hc, wc, logits);
    let p = c.pixel(0, 8 * 7, 8 * 3);
    c.labels[p] = 1.0;
    let ce = c.loss(head(DetectorLoss::CrossEntropy, Assignment::Soft, 2.0).as_ref());
    let focal = c.loss(head(DetectorLoss::Focal, Assignment::Soft, 2.0).as_ref());
    let blended = head(
        DetectorLoss::CrossEntropyFocalBlended,
        Assignment::Soft,
        2.0,
    );
    close(
        c.loss(blended.as_ref()),
        2.0 / 3.0 * ce + focal / 3.0,
        "b = 1/3",
    );
    for y in 8 * 15..8 * hc {
        for x in 0..8 * wc {
            let p = c.pixel(0, y, x);
            c.valid[p] = 0.0;
        }
    }
    let ce = c.loss(head(DetectorLoss::CrossEntropy, Assignment::Soft, 2.0).as_ref());
    let focal = c.loss(head(DetectorLoss::Focal, Assignment::Soft, 2.0).as_ref());
    let b = (0.0015 - 1.0 / 750.0) / 0.0015;
    close(
        c.loss(blended.as_ref()),
        (1.0 - b) * ce + b * focal,
        "b = 1/9",
    );
    close(
        c.loss(blended.as_ref()),
        c.expected(DetectorLoss::CrossEntropyFocalBlended, true, 2.0),
        "f64",
    );
}

#[test]
fn gradients_are_finite_and_match_finite_differences() {
    let mut c = random_case(true);
    // A cell predicted exactly (p_t rounds to 1): the floor keeps γ < 1 finite.
    for ch in 0..=K {
        let i = ((K + 1) + ch) * 6 + 5; // image 1, cell (1, 2): no keypoint
        c.logits[i] = if ch == K { 200.0 } else { 0.0 };
    }
    for (soft, a) in [(true, Assignment::Soft), (false, Assignment::Hard)] {
        if !soft {
            let p = c.pixel(0, 8 + 6, 16 + 7);
            c.labels[p] = 0.0;
        }
        for kind in [DetectorLoss::Focal, DetectorLoss::CrossEntropyFocalBlended] {
            for gamma in [2.0, 0.5] {
                let h = head(kind, a, gamma);
                let (l, k, v) = c.tensors();
                let var = Var::from_tensor(&l).unwrap();
                let loss = h.loss(var.as_tensor(), &k, &v, Mode::Eval).unwrap();
                let g = loss.backward().unwrap();
                let g: Vec<f32> = g
                    .get(var.as_tensor())
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1()
                    .unwrap();
                assert!(g.iter().all(|v| v.is_finite()), "{kind:?} {gamma}");
                assert!(g.iter().any(|v| *v != 0.0), "{kind:?} {gamma}");
                // Central differences of the f64 loss at a few logits.
                for idx in [0, 3 * 6 + 1, (K + 1) * 6 + 2, 2 * (K + 1) * 6 - 1] {
                    let eps = 1e-3f32;
                    let mut up = Case::new(c.b, c.hc, c.wc, c.logits.clone());
                    up.labels.clone_from(&c.labels);
                    up.valid.clone_from(&c.valid);
                    up.logits[idx] = c.logits[idx] + eps;
                    let (x_hi, hi) = (up.logits[idx], up.expected(kind, soft, gamma));
                    up.logits[idx] = c.logits[idx] - eps;
                    let (x_lo, lo) = (up.logits[idx], up.expected(kind, soft, gamma));
                    let fd = (hi - lo) / f64::from(x_hi - x_lo);
                    assert!(
                        (f64::from(g[idx]) - fd).abs() < 1e-3 * fd.abs().max(0.01),
                        "{kind:?} {a:?} gamma {gamma} logit {idx}: {} vs {fd}",
                        g[idx]
                    );
                }
            }
        }
    }
}

#[test]
fn the_default_stays_the_shipped_cross_entropy() {
    let d = Cell65HeadConfig::default();
    assert_eq!(d.loss, DetectorLoss::CrossEntropy);
    assert_eq!((d.assignment, d.dustbin_weight), (Assignment::Soft, 0.025));
    assert_eq!((d.focal_alpha, d.focal_gamma), (0.25, 2.0));
    let yaml: Box<dyn InterestPointHeadConfig> =
        serde_yaml_ng::from_str("type: cell65\nhidden: 8\n").unwrap();
    let ctx = BuildContext {
        encoder_channels: Some(4),
        encoder_stride: Some(8),
        ..Default::default()
    };
    let c = random_case(true);
    let got = c.loss(yaml.build(&ctx).unwrap().as_ref());
    close(
        got,
        c.expected(DetectorLoss::CrossEntropy, true, 2.0),
        "default",
    );
}

#[test]
fn loss_keys_are_parsed_and_validated() {
    let parse = |y: &str| serde_yaml_ng::from_str::<Cell65HeadConfig>(y);
    assert_eq!(parse("loss: focal").unwrap().loss, DetectorLoss::Focal);
    assert_eq!(parse("loss: focal_loss").unwrap().loss, DetectorLoss::Focal);
    assert_eq!(
        parse("loss: cross_entropy_focal_blended").unwrap().loss,
        DetectorLoss::CrossEntropyFocalBlended
    );
    let e = parse("loss: dice").unwrap_err().to_string();
    for choice in ["cross_entropy", "focal", "cross_entropy_focal_blended"] {
        assert!(e.contains(choice), "{e}");
    }
    let ctx = BuildContext::default();
    for (yaml, key) in [
        ("focal_alpha: 0", "focal_alpha"),
        ("focal_alpha: 1.5", "focal_alpha"),
        ("focal_alpha: .nan", "focal_alpha"),
        ("focal_gamma: -1", "focal_gamma"),
        ("focal_gamma: .inf", "focal_gamma"),
    ] {
        let e = parse(yaml).unwrap().validate(&ctx).unwrap_err().to_string();
        assert!(e.contains(key), "{yaml}: {e}");
    }
    assert!(parse("focal_alpha: 1\nfocal_gamma: 0")
        .unwrap()
        .validate(&ctx)
        .is_ok());
}
