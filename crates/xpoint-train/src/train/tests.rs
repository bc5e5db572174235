#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::config::{PhotometricConfig, TrainConfig};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::{Image, Point};

use super::sample::{collate, warp_labels, SampleBuilder};
use crate::data::ImagePair;
use crate::labels::PairLabels;

mod reference_compat;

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

#[test]
fn single_image_puts_one_spectrum_and_its_labels_in_both_slots() {
    let (p, l) = pair(64, 64);
    let cfg = TrainConfig {
        crop: [64, 64],
        single_image: true,
        homographic: false,
        ..Default::default()
    };
    let b = SampleBuilder::new(&cfg, 8, false).unwrap();
    let mut seen = [false; 2];
    for seed in 0..16 {
        let s = b
            .build(&p, &l, &mut ChaCha8Rng::seed_from_u64(seed))
            .unwrap();
        assert_eq!(s.is_first[0], s.is_first[1]);
        let (img, pts) = if s.is_first[0] {
            (&p.first, &l.first)
        } else {
            (&p.second, &l.second)
        };
        assert_eq!(s.images[0].data(), img.data());
        assert_eq!(s.images[1].data(), img.data());
        let mut want: Vec<(usize, usize)> =
            pts.iter().map(|&[x, y]| (x as usize, y as usize)).collect();
        want.sort_by_key(|&(x, y)| (y, x));
        want.dedup();
        assert_eq!(points_of(&s.keypoints[0], 64), want);
        assert_eq!(s.keypoints[0], s.keypoints[1]);
        seen[usize::from(s.is_first[0])] = true;
    }
    assert_eq!(seen, [true, true]);
    let both = TrainConfig {
        random_pairs: true,
        ..cfg
    };
    assert!(SampleBuilder::new(&both, 8, false)
        .unwrap_err()
        .to_string()
        .contains("random_pairs"));
}

#[test]
fn labels_of_other_images_are_errors_naming_the_pair_and_sizes() {
    let b = SampleBuilder::new(&TrainConfig::default(), 8, false).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let (p, mut l) = pair(100, 90);
    l.width = 120;
    let e = b.build(&p, &l, &mut rng).unwrap_err().to_string();
    assert!(
        e.contains("pair p") && e.contains("100x90") && e.contains("120x90"),
        "{e}"
    );
    // The reference's labels record no size: each label must still be inside the image.
    l.width = 0;
    l.height = 0;
    b.build(&p, &l, &mut rng).unwrap();
    l.second.push([30, 95]);
    let e = b.build(&p, &l, &mut rng).unwrap_err().to_string();
    assert!(
        e.contains("pair p") && e.contains("y 95") && e.contains("100x90"),
        "{e}"
    );
}

#[test]
fn upscale_to_resizes_short_pairs_before_the_crop() {
    let (p, l) = pair(40, 30);
    let cfg = TrainConfig {
        crop: [64, 64],
        upscale_to: 64,
        homographic: false,
        ..Default::default()
    };
    let b = SampleBuilder::new(&cfg, 8, false).unwrap();
    // 40 × 30 → 86 × 64 (one factor, 64 / 30, rounded up): the crop is all image.
    let s = b.build(&p, &l, &mut ChaCha8Rng::seed_from_u64(2)).unwrap();
    assert_eq!(s.valid[0].count(), 64 * 64);
    let (big, scaled) = super::upscale::upscale_pair(&p, &l, 64, false)
        .unwrap()
        .unwrap();
    assert_eq!((big.first.width(), big.first.height()), (86, 64));
    // The crop of the upscaled pair: find its offset from the image content.
    let x0 = (0..=86 - 64)
        .find(|&x0| (0..64).all(|x| s.images[0].get(x, 0, 0) == big.first.get(x0 + x, 0, 0)))
        .unwrap();
    let mut want: Vec<(usize, usize)> = scaled
        .first
        .iter()
        .filter(|&&[x, _]| (x0..x0 + 64).contains(&(x as usize)))
        .map(|&[x, y]| (x as usize - x0, y as usize))
        .collect();
    want.sort_by_key(|&(x, y)| (y, x));
    want.dedup();
    assert_eq!(points_of(&s.keypoints[0], 64), want);
}
