//! The training-sample quirk switches of the reference, one test each (fidelity §9 items 1, 3
//! and 19): each fails if its switch stops having its effect. The unwarped-labels switch is
//! tested beside the warped labels in the parent module.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Homography, Point};

use super::super::sample::{hom_target, SampleBuilder};
use super::{pair, points_of};
use crate::config::TrainConfig;

/// The labels `[x, y]` as the sorted pixels a keypoint map holds.
fn pixels(p: &[[u32; 2]]) -> Vec<(usize, usize)> {
    let mut v: Vec<(usize, usize)> = p.iter().map(|&[x, y]| (x as usize, y as usize)).collect();
    v.sort_by_key(|&(x, y)| (y, x));
    v.dedup();
    v
}

/// Under `random_pairs`, a slot that receives the other spectrum's image gets that image's
/// labels; `labels_stay_in_slot` keeps each slot's own labels instead (§9 item 19).
#[test]
fn labels_follow_their_image_unless_they_stay_in_their_slot() {
    let (p, l) = pair(64, 64);
    assert_ne!(pixels(&l.first), pixels(&l.second));
    let cfg = TrainConfig {
        crop: [64, 64],
        random_pairs: true,
        homographic: false,
        ..Default::default()
    };
    let follow = SampleBuilder::new(&cfg, 8, false).unwrap();
    let stay = SampleBuilder::new(
        &TrainConfig {
            labels_stay_in_slot: true,
            ..cfg
        },
        8,
        false,
    )
    .unwrap();
    let mut swaps = 0;
    for seed in 0..16 {
        let a = follow
            .build(&p, &l, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        let b = stay
            .build(&p, &l, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        assert_eq!(a.is_first, b.is_first);
        for slot in 0..2 {
            // The same draws put the same image in each slot.
            assert_eq!(a.images[slot].data(), b.images[slot].data());
            let (img, own) = if a.is_first[slot] {
                (&p.first, &l.first)
            } else {
                (&p.second, &l.second)
            };
            assert_eq!(a.images[slot].data(), img.data());
            assert_eq!(points_of(&a.keypoints[slot], 64), pixels(own));
            let slot_labels = if slot == 0 { &l.first } else { &l.second };
            assert_eq!(points_of(&b.keypoints[slot], 64), pixels(slot_labels));
            if a.is_first[slot] != (slot == 0) {
                swaps += 1;
                assert_ne!(a.keypoints[slot], b.keypoints[slot]);
            }
        }
    }
    assert!(swaps > 0, "no seed swapped an image");
}

/// `H` with a perspective row, mapping the second slot's image (the first is unwarped).
fn known_h() -> Homography {
    Homography::from_rows([[1.0, 0.1, 5.0], [0.02, 1.0, -3.0], [0.0005, 0.0, 1.0]]).unwrap()
}

/// The reference's target on a 256 (wide) × 192 crop (§5.4, §9 item 3): the square's origin is
/// `(h/2 − 64, w/2 − 64)` = (32, 64) read as `(x, y)`, corners TL, TR, BR, BL moved by H without
/// perspective division and truncated: x' = x + 0.1y + 5, y' = 0.02x + y − 3.
#[test]
fn the_raw_homography_target_has_the_reference_values() {
    let raw = |hs: [Homography; 2]| hom_target(&hs, 256, 192, true).unwrap();
    // (32, 64) → (43.4, 61.64); (160, 64) → (171.4, 64.2); (160, 192) → (184.2, 192.2);
    // (32, 192) → (56.2, 189.64).
    let want = [11.0, -3.0, 11.0, 0.0, 24.0, 0.0, 24.0, -3.0];
    let (id, h) = (Homography::identity(), known_h());
    assert_eq!(raw([id, h]), want);
    // The direction does not depend on which slot was warped.
    assert_eq!(raw([h, id]), want);
}

/// Ours: the central 128² square of the crop (centre (128, 96)) moved by `H_gt = H₂·H₁⁻¹` with
/// perspective division, displacements over the side 128.
#[test]
fn the_normalised_homography_target_uses_h_gt_with_division() {
    let (id, h) = (Homography::identity(), known_h());
    let got = hom_target(&[id, h], 256, 192, false).unwrap();
    let corners = [(64.0, 32.0), (192.0, 32.0), (192.0, 160.0), (64.0, 160.0)];
    let mut want = [0f32; 8];
    for (i, &(x, y)) in corners.iter().enumerate() {
        let d = 0.0005 * x + 1.0;
        want[2 * i] = (((x + 0.1 * y + 5.0) / d - x) / 128.0) as f32;
        want[2 * i + 1] = (((0.02 * x + y - 3.0) / d - y) / 128.0) as f32;
    }
    // First corner by hand: (72.2 / 1.032 − 64, 30.28 / 1.032 − 32) / 128.
    assert!((want[0] - 0.046_572).abs() < 1e-5 && (want[1] + 0.020_773).abs() < 1e-5);
    for (g, w) in got.iter().zip(want) {
        assert!((g - w).abs() < 1e-6, "{got:?} vs {want:?}");
    }
    // The first slot warped instead: H_gt = H⁻¹, the other direction.
    let back = hom_target(&[h, id], 256, 192, false).unwrap();
    let inv = h.inverse();
    for (i, &(x, y)) in corners.iter().enumerate() {
        let q = inv.apply(Point::new(x, y));
        assert!((f64::from(back[2 * i]) - (q.x - x) / 128.0).abs() < 1e-6);
        assert!((f64::from(back[2 * i + 1]) - (q.y - y) / 128.0).abs() < 1e-6);
    }
}

/// The builder hands `raw_homography_target` to the target: the same draws give each mode's
/// target of the sample's homographies.
#[test]
fn samples_carry_the_target_of_their_mode() {
    let (p, l) = pair(300, 280);
    for raw in [false, true] {
        let cfg = TrainConfig {
            crop: [256, 256],
            raw_homography_target: raw,
            ..Default::default()
        };
        let b = SampleBuilder::new(&cfg, 8, true).unwrap();
        let s = b.build(&p, &l, &mut ChaCha8Rng::seed_from_u64(4)).unwrap();
        let want = hom_target(&s.homographies, 256, 256, raw).unwrap();
        assert_eq!(s.hom_target, Some(want));
        let other = hom_target(&s.homographies, 256, 256, !raw).unwrap();
        assert_ne!(s.hom_target, Some(other));
    }
}
