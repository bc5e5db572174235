//! Seeded uniform minimal samples.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Draws sets of 4 distinct indices out of `0..n`, reproducibly from a seed.
#[derive(Clone, Debug)]
pub struct UniformSampler {
    rng: ChaCha8Rng,
    n: usize,
}

impl UniformSampler {
    /// A sampler over `0..n` (`n ≥ 4` for [`UniformSampler::sample`] to be meaningful).
    pub fn new(n: usize, seed: u64) -> Self {
        UniformSampler {
            rng: ChaCha8Rng::seed_from_u64(seed),
            n,
        }
    }

    /// Four distinct indices, uniformly over all 4-subsets (Floyd's algorithm: exact and
    /// retry-free, which matters when `n` is barely above 4). Returns `None` when `n < 4`.
    pub fn sample(&mut self) -> Option<[usize; 4]> {
        if self.n < 4 {
            return None;
        }
        let mut out = [0usize; 4];
        for (k, j) in (self.n - 4..self.n).enumerate() {
            let t = self.rng.random_range(0..=j);
            out[k] = if out[..k].contains(&t) { j } else { t };
        }
        Some(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distinct_in_range_and_reproducible() {
        let mut a = UniformSampler::new(6, 42);
        let mut b = UniformSampler::new(6, 42);
        let mut seen = [0usize; 6];
        for _ in 0..3000 {
            let s = a.sample().unwrap();
            assert_eq!(Some(s), b.sample());
            for (i, x) in s.iter().enumerate() {
                assert!(*x < 6 && !s[..i].contains(x));
                seen[*x] += 1;
            }
        }
        // Each index is in 4/6 of the samples: 2000 expected.
        assert!(seen.iter().all(|&c| (1850..2150).contains(&c)), "{seen:?}");
        assert_eq!(UniformSampler::new(3, 0).sample(), None);
        assert!(UniformSampler::new(4, 0).sample().is_some());
    }
}
