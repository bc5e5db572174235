//! The one normal transform of xpoint: every normal draw (seeded test tensors, initialisers,
//! photometric noise, synthetic correspondences) goes through it.

/// Box–Muller: two independent standard normals from `u ∈ (0, 1]` and `v ∈ [0, 1)`.
#[inline]
pub fn box_muller(u: f64, v: f64) -> [f64; 2] {
    let r = (-2.0 * u.ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * v).sin_cos();
    [r * c, r * s]
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn draws_have_the_moments_of_a_standard_normal() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let n = 200_000;
        let (mut s1, mut s2, mut s4) = (0.0, 0.0, 0.0);
        for _ in 0..n / 2 {
            for z in box_muller(1.0 - rng.random::<f64>(), rng.random()) {
                s1 += z;
                s2 += z * z;
                s4 += z * z * z * z;
            }
        }
        let nf = n as f64;
        // Mean 0, variance 1, kurtosis 3, each within a few standard errors.
        assert!((s1 / nf).abs() < 0.01, "mean {}", s1 / nf);
        assert!((s2 / nf - 1.0).abs() < 0.015, "variance {}", s2 / nf);
        assert!((s4 / nf - 3.0).abs() < 0.08, "fourth moment {}", s4 / nf);
    }

    #[test]
    fn u_of_one_gives_zeros_and_small_u_stays_finite() {
        assert_eq!(box_muller(1.0, 0.3), [0.0, 0.0]);
        let [a, b] = box_muller(f64::MIN_POSITIVE, 0.1);
        assert!(a.is_finite() && b.is_finite());
    }
}
