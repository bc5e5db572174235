//! The batched, parallel hypothesis scan against the sequential scan it replaces.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// The one-hypothesis-at-a-time scan, each scored against the best so far.
fn sequential(r: &MagsacRejector, src: &[Point], dst: &[Point]) -> Estimate {
    let n = src.len();
    let cap = r.config.max_iterations;
    let rounds = r.config.irls_iterations;
    let mut sampler = UniformSampler::new(n, r.config.seed);
    let mut buf = Buffers::default();
    let mut best: Option<(Homography, f64)> = None;
    let mut limit = cap;
    let mut iterations = 0;
    let area = region(src);
    while iterations < limit {
        iterations += 1;
        let Some(idx) = sampler.sample() else { break };
        let Some(h) = solve_four(&idx.map(|i| src[i]), &idx.map(|i| dst[i])) else {
            continue;
        };
        if !plausible(r.config.plausible.as_ref(), &h, area) {
            continue;
        }
        let bound = best.as_ref().map_or(f64::INFINITY, |b| b.1);
        let Some(quality) = r.loss.score(&h, src, dst, bound) else {
            continue;
        };
        let polished = r.polish((h, quality), src, dst, rounds, &mut buf);
        let polished = r.keep_plausible(polished, (h, quality), area);
        let count = r.inlier_count(&polished.0, src, dst);
        limit = adaptive_iterations(count, n, r.config.confidence, cap).max(iterations);
        best = Some(polished);
    }
    r.finish(best, iterations, src, dst, &mut buf)
}

/// `n` pairs in a 640×512 frame: a fraction `inliers` on a random homography with 1 px noise,
/// the rest uniform.
fn pairs(seed: u64, n: usize, inliers: f64) -> (Vec<Point>, Vec<Point>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let c = xpoint_geometry::image_corners(640, 512);
    let d = c.map(|p| Point::new(p.x + rng.random_range(-60.0..60.0), p.y + 30.0));
    let h = xpoint_geometry::perspective_transform(&c, &d).unwrap();
    let point = |rng: &mut ChaCha8Rng| {
        Point::new(rng.random_range(0.0..640.0), rng.random_range(0.0..512.0))
    };
    let (mut src, mut dst) = (vec![], vec![]);
    for i in 0..n {
        let s = point(&mut rng);
        let q = if (i as f64) < inliers * n as f64 {
            let p = h.apply(s);
            Point::new(
                p.x + rng.random_range(-1.0..1.0),
                p.y + rng.random_range(-1.0..1.0),
            )
        } else {
            point(&mut rng)
        };
        src.push(s);
        dst.push(q);
    }
    (src, dst)
}

#[test]
fn batched_scan_equals_the_sequential_scan() {
    let mut checked = 0;
    for (n, inliers) in [
        (4, 1.0),
        (6, 0.5),
        (40, 0.6),
        (193, 0.14),
        (1000, 0.5),
        (300, 0.05),
    ] {
        for seed in 0..3 {
            for max_iterations in [1, 33, 10_000] {
                let r = MagsacRejector::new(MagsacConfig {
                    seed,
                    max_iterations,
                    ..MagsacConfig::default()
                })
                .unwrap();
                let (src, dst) = pairs(seed + 17 * n as u64, n, inliers);
                let got = r.estimate(&src, &dst).unwrap();
                assert_eq!(
                    got,
                    sequential(&r, &src, &dst),
                    "n {n} seed {seed} cap {max_iterations}"
                );
                checked += usize::from(got.homography.is_some());
            }
        }
    }
    // Most of the cases found a model, so the comparison covered the polished results.
    assert!(checked > 30, "{checked}");
}

#[test]
fn refinement_never_raises_the_inliers_reprojection_error() {
    let mut improved = 0;
    for seed in 0..5 {
        let (src, dst) = pairs(seed, 400, 0.6);
        let run = |refine| {
            MagsacRejector::new(MagsacConfig {
                refine,
                ..MagsacConfig::default()
            })
            .unwrap()
            .estimate(&src, &dst)
            .unwrap()
        };
        let (plain, refined) = (run(false), run(true));
        let cost = |h: &Homography| -> f64 {
            let e = entries(h);
            plain
                .inliers
                .iter()
                .zip(src.iter().zip(&dst))
                .filter(|(m, _)| **m)
                .map(|(_, (p, q))| residual_sq(&e, *p, *q))
                .sum()
        };
        let (a, b) = (
            cost(plain.homography.as_ref().unwrap()),
            cost(refined.homography.as_ref().unwrap()),
        );
        assert!(b <= a, "seed {seed}: {b} > {a}");
        assert!(refined.num_inliers() >= plain.num_inliers());
        improved += usize::from(b < a);
    }
    // The σ-weighted polish is not the least-squares optimum on the inliers, so LM gains.
    assert!(improved >= 3, "{improved}");
}
