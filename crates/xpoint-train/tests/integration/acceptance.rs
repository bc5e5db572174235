//! The acceptance rules on hand-made detections: a point seen in one spectrum only, partners
//! 2 px and 6 px apart, and accumulation over several views with masks and `min_count`.

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::registry::{self, AcceptanceConfig, BuildContext, ComponentKind};
use xpoint_core::traits::{Acceptance, Combined, ProbMap};
use xpoint_train::labels::nms::box_nms;
use xpoint_train::labels::{
    Accumulator, GaussianProductConfig, ProposedWindowConfig, WindowConfig,
};

const W: usize = 32;
const H: usize = 24;

fn rules() -> Vec<(&'static str, Box<dyn Acceptance>)> {
    let ctx = BuildContext::default();
    vec![
        (
            "gaussian_product",
            GaussianProductConfig::default().build(&ctx).unwrap(),
        ),
        ("window", WindowConfig::default().build(&ctx).unwrap()),
        (
            "proposed_window",
            ProposedWindowConfig::default().build(&ctx).unwrap(),
        ),
    ]
}

fn dots(pts: &[(usize, usize)]) -> ProbMap {
    let mut m = ProbMap::zeros(W, H);
    for &(x, y) in pts {
        m.data[y * W + x] = 1.0;
    }
    m
}

fn ones() -> ProbMap {
    ProbMap {
        width: W,
        height: H,
        data: vec![1.0; W * H],
    }
}

/// Aggregates views (identity first; the others already in the original frame, with masks).
fn aggregate(
    rule: &dyn Acceptance,
    views: &[(ProbMap, ProbMap, ProbMap)],
    min_count: usize,
) -> (Combined, ProbMap) {
    let mut acc = Accumulator::new(rule, W, H);
    acc.add_identity(&views[0].0, &views[0].1).unwrap();
    for (a, b, valid) in &views[1..] {
        acc.add_view(a, b, valid, |m| Ok(m.clone())).unwrap();
    }
    acc.finish(min_count).unwrap()
}

fn labels(c: &Combined) -> [Vec<(usize, usize)>; 2] {
    let pts = |m: &ProbMap| {
        box_nms(m, 8, 0.015, 0.1, 0)
            .into_iter()
            .map(|p| (p.x, p.y))
            .collect::<Vec<_>>()
    };
    match c {
        Combined::Shared(m) => [pts(m), pts(m)],
        Combined::PerSpectrum(a, b) => [pts(a), pts(b)],
    }
}

fn value(c: &Combined, which: usize, x: usize, y: usize) -> f32 {
    match c {
        Combined::Shared(m) => m.data[y * W + x],
        Combined::PerSpectrum(a, b) => [a, b][which].data[y * W + x],
    }
}

#[test]
fn a_point_seen_in_one_spectrum_only_is_rejected_by_every_rule() {
    for (name, rule) in rules() {
        let views = vec![(dots(&[(10, 10)]), dots(&[]), ones()); 3];
        let (out, _) = aggregate(rule.as_ref(), &views, 1);
        assert_eq!(labels(&out), [vec![], vec![]], "{name}");
    }
}

#[test]
fn partners_2_px_apart_are_accepted_and_6_px_apart_rejected() {
    for (name, rule) in rules() {
        let near = vec![(dots(&[(10, 10)]), dots(&[(12, 10)]), ones())];
        let (out, _) = aggregate(rule.as_ref(), &near, 1);
        let got = labels(&out);
        match name {
            // The smoothed spikes overlap only between them: one shared label at the middle.
            "gaussian_product" => {
                assert_eq!(got, [vec![(11, 10)], vec![(11, 10)]], "{name}");
                assert!((value(&out, 0, 11, 10) - 0.1248).abs() < 1e-3);
            }
            _ => assert_eq!(got, [vec![(10, 10)], vec![(12, 10)]], "{name}"),
        }
        let far = vec![(dots(&[(10, 10)]), dots(&[(16, 10)]), ones())];
        let (out, _) = aggregate(rule.as_ref(), &far, 1);
        assert_eq!(labels(&out), [vec![], vec![]], "{name} at 6 px");
    }
}

#[test]
fn binary_and_weighted_windows_differ_in_the_value_kept() {
    let ctx = BuildContext::default();
    let binary = WindowConfig::default().build(&ctx).unwrap();
    let weighted = ProposedWindowConfig::default().build(&ctx).unwrap();
    // Two partners within the window of the first spectrum's point.
    let a = dots(&[(10, 10)]);
    let b = dots(&[(11, 10), (9, 11)]);
    let (ob, _) = aggregate(binary.as_ref(), &[(a.clone(), b.clone(), ones())], 1);
    let (ow, _) = aggregate(weighted.as_ref(), &[(a, b, ones())], 1);
    assert_eq!(value(&ob, 0, 10, 10), 1.0);
    assert_eq!(value(&ow, 0, 10, 10), 2.0);
    assert_eq!(value(&ow, 1, 11, 10), 1.0);
}

#[test]
fn accumulation_over_views_averages_by_the_valid_count() {
    let pa = dots(&[(10, 10)]);
    let pb = dots(&[(11, 11)]);
    let none = dots(&[]);
    let mut invalid_here = ones();
    invalid_here.data[10 * W + 10] = 0.0;
    invalid_here.data[11 * W + 11] = 0.0;
    // Identity + 9 views: co-detected in the identity and 2 views, seen in one spectrum only
    // in 3 views, invalid at the point in 2 views, nothing in 2.
    let mut views = vec![(pa.clone(), pb.clone(), ones())];
    views.extend(vec![(pa.clone(), pb.clone(), ones()); 2]);
    views.extend(vec![(pa.clone(), none.clone(), ones()); 3]);
    views.extend(vec![(pa.clone(), pb.clone(), invalid_here.clone()); 2]);
    views.extend(vec![(none.clone(), none.clone(), ones()); 2]);
    for (name, rule) in rules() {
        let (out, count) = aggregate(rule.as_ref(), &views, 5);
        assert_eq!(count.data[10 * W + 10], 8.0);
        assert_eq!(count.data[0], 10.0);
        match name {
            "window" | "proposed_window" => {
                assert!((value(&out, 0, 10, 10) - 3.0 / 8.0).abs() < 1e-6, "{name}");
                assert!((value(&out, 1, 11, 11) - 3.0 / 8.0).abs() < 1e-6, "{name}");
            }
            _ => {
                // sqrt(mean of products) at the midpoint-ish pixel (offset (1,0)/(0,1)).
                let p = 0.1248f32 * 0.1248;
                let want = (5.0 * p / 10.0).sqrt(); // 5 co-detecting views, all valid at (11, 10).
                assert!((value(&out, 0, 11, 10) - want).abs() < 1e-3, "{name}");
            }
        }
        // With min_count above the point's 8 valid views, it is cut.
        let (out, _) = aggregate(rule.as_ref(), &views, 9);
        assert_eq!(value(&out, 0, 10, 10), 0.0, "{name}");
    }
}

#[test]
fn examples_round_trip_and_bad_sizes_are_rejected() {
    let mine: Vec<_> = registry::catalog()
        .into_iter()
        .filter(|c| c.kind == ComponentKind::Acceptance)
        .collect();
    let names: Vec<&str> = mine.iter().map(|c| c.name).collect();
    for n in ["gaussian_product", "proposed_window", "window"] {
        assert!(names.contains(&n), "{names:?}");
    }
    for c in mine {
        registry::check_example(c).unwrap();
    }
    let ctx = BuildContext::default();
    let e = WindowConfig { window_size: 4 }
        .validate(&ctx)
        .unwrap_err()
        .to_string();
    assert!(e.contains("window_size") && e.contains("odd"), "{e}");
    let bad: Result<Box<dyn AcceptanceConfig>, _> =
        serde_yaml_ng::from_str("type: window\nwindow: 5\n");
    assert!(bad.is_err());
}
