#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::config::{PhotometricConfig, TrainConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Image, Point};

use super::sample::{collate, warp_labels, SampleBuilder};
use crate::data::ImagePair;
use crate::labels::PairLabels;

fn pair(w: usize, h: usize) -> (ImagePair, PairLabels) {
    let img = |s: usize| {
        let d = (0..w * h).map(|i| ((i * s) % 97) as f32 / 96.0).collect();
        Image::from_gray(w, h, d).unwrap()
    };
    let pts: Vec<[u32; 2]> = (0..40)
        .map(|i| [(i * 37 % w) as u32, (i * 53 % h) as u32])
        .collect();
    let labels = PairLabels {
        name: "p".into(),
        width: w,
        height: h,
        shared: false,
        first: pts.clone(),
        second: pts[..20].to_vec(),
    };
    (
        ImagePair {
            name: "p".into(),
            first: img(7),
            second: img(13),
        },
        labels,
    )
}

fn points_of(map: &[f32], w: usize) -> Vec<(usize, usize)> {
    map.iter()
        .enumerate()
        .filter(|(_, v)| **v > 0.0)
        .map(|(i, _)| (i % w, i / w))
        .collect()
}

#[test]
fn warped_labels_land_where_h_maps_them() {
    let (p, mut l) = pair(100, 90);
    l.second = l.first.clone();
    let cfg = TrainConfig {
        crop: [64, 64],
        ..Default::default()
    };
    let b = SampleBuilder::new(&cfg, 8, false).unwrap();
    let mut warped_seen = 0;
    for seed in 0..8 {
        let s = b
            .build(&p, &l, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        let slot = usize::from(s.homographies[0] == xpoint_core::Homography::identity());
        let other = 1 - slot;
        let unwarped = points_of(&s.keypoints[other], 64);
        let want = warp_labels(&s.homographies[slot], &unwarped, 64, 64);
        // Each unwarped label, moved by H, is a label of the warped slot (nearest pixel).
        for &(x, y) in &unwarped {
            let q = s.homographies[slot].apply(Point::new(x as f64, y as f64));
            let (qx, qy) = ((q.x + 0.5).floor(), (q.y + 0.5).floor());
            if (0.0..64.0).contains(&qx) && (0.0..64.0).contains(&qy) {
                assert_eq!(s.keypoints[slot][qy as usize * 64 + qx as usize], 1.0);
                warped_seen += 1;
            }
        }
        let mut got = points_of(&s.keypoints[slot], 64);
        let mut want = want;
        got.sort();
        want.sort();
        want.dedup();
        assert_eq!(got, want);
    }
    assert!(warped_seen > 0);
}

#[test]
fn the_unwarped_labels_quirk_gives_both_slots_unwarped_labels() {
    let (mut p, mut l) = pair(100, 90);
    l.second = l.first.clone();
    p.second = p.first.clone();
    let cfg = TrainConfig {
        crop: [64, 64],
        unwarped_labels: true,
        ..Default::default()
    };
    let b = SampleBuilder::new(&cfg, 8, true).unwrap();
    let s = b.build(&p, &l, &mut ChaCha8Rng::seed_from_u64(3)).unwrap();
    assert_ne!(s.homographies[0], s.homographies[1]);
    assert_eq!(s.keypoints[0], s.keypoints[1]);
    let correct = SampleBuilder::new(
        &TrainConfig {
            unwarped_labels: false,
            ..cfg
        },
        8,
        true,
    )
    .unwrap();
    let s2 = correct
        .build(&p, &l, &mut ChaCha8Rng::seed_from_u64(3))
        .unwrap();
    assert_ne!(s2.keypoints[0], s2.keypoints[1]);
    // Same draws: the same crop, homography and image content.
    assert_eq!(s.homographies, s2.homographies);
    assert_eq!(s.images[0].data(), s2.images[0].data());
}

#[test]
fn samples_are_deterministic_for_a_seed_and_batch() {
    let (p, l) = pair(120, 100);
    let mut cfg = TrainConfig {
        crop: [64, 64],
        random_pairs: true,
        ..Default::default()
    };
    cfg.photometric = Some(PhotometricConfig::default());
    let b = SampleBuilder::new(&cfg, 8, true).unwrap();
    let run = |seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        (0..3)
            .map(|_| b.build(&p, &l, &mut rng).unwrap())
            .collect::<Vec<_>>()
    };
    let (a, c) = (run(5), run(5));
    for (x, y) in a.iter().zip(&c) {
        assert_eq!(x.images[0].data(), y.images[0].data());
        assert_eq!(x.images[1].data(), y.images[1].data());
        assert_eq!(x.keypoints, y.keypoints);
        assert_eq!(x.homographies, y.homographies);
        assert_eq!(x.hom_target, y.hom_target);
    }
    assert_ne!(run(6)[0].images[0].data(), a[0].images[0].data());
    let batch = collate(&a).unwrap();
    assert_eq!(batch.first.images.dims(), &[3, 1, 64, 64]);
    assert_eq!(batch.second.keypoints.dims(), &[3, 64, 64]);
    assert_eq!(batch.first.valid.dims(), &[3, 64, 64]);
    assert_eq!(batch.second.homographies.dims(), &[3, 3, 3]);
    assert_eq!(batch.hom_target.unwrap().dims(), &[3, 8]);
}

#[test]
fn crops_floor_to_the_input_multiple() {
    let cfg = TrainConfig {
        crop: [70, 100],
        ..Default::default()
    };
    let b = SampleBuilder::new(&cfg, 32, false).unwrap();
    assert_eq!(b.crop_size(), (64, 96));
    // A smaller image is padded; the padding is invalid.
    let (p, l) = pair(90, 50);
    let s = b.build(&p, &l, &mut ChaCha8Rng::seed_from_u64(1)).unwrap();
    assert_eq!((s.images[0].width(), s.images[0].height()), (96, 64));
    let unwarped = usize::from(s.homographies[0] != xpoint_core::Homography::identity());
    assert_eq!(s.valid[unwarped].count(), 90 * 50);
}
