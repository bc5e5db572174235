//! How a forward pass runs, and where its randomness comes from.
//!
//! No network component keeps a generator of its own: a training step passes [`Mode::Train`]
//! with a seed it draws from its own (checkpointed) generator, and each stochastic part (drop
//! path, dropout, the hard label assignment) makes its generator from that seed and a fixed
//! stream id. A pass is then a function of the weights, the inputs and the seed, so a resumed
//! run repeats the uninterrupted one exactly.

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// Evaluation, or training with the seed of this pass.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// Running statistics, no dropout or drop path.
    Eval,
    /// Batch statistics, dropout and drop path, drawn from `seed`.
    Train {
        /// The seed of this pass.
        seed: u64,
    },
}

impl Mode {
    /// A training pass with `seed`.
    pub fn train(seed: u64) -> Self {
        Mode::Train { seed }
    }

    /// Whether this pass trains.
    pub fn is_train(self) -> bool {
        matches!(self, Mode::Train { .. })
    }

    /// The generator of the stochastic part `stream` (an id fixed per part) in this pass. An
    /// evaluation pass gets a fixed generator, for parts that draw even then.
    pub fn rng(self, stream: u64) -> ChaCha8Rng {
        let seed = match self {
            Mode::Eval => 0,
            Mode::Train { seed } => seed,
        };
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        rng
    }

    /// The mode of a sub-part (one image of a pair, one head): training stays training, with
    /// a seed of its own derived from `salt`.
    pub fn derive(self, salt: u64) -> Self {
        match self {
            Mode::Eval => Mode::Eval,
            Mode::Train { seed } => Mode::Train {
                seed: mix(seed ^ mix(salt.wrapping_add(0x9e37_79b9_7f4a_7c15))),
            },
        }
    }
}

/// SplitMix64's finaliser: distinct inputs give well-spread, distinct outputs.
fn mix(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::Rng;

    #[test]
    fn generators_depend_on_the_seed_and_the_stream_only() {
        let draw = |m: Mode, s: u64| m.rng(s).random::<u64>();
        assert_eq!(draw(Mode::train(7), 1), draw(Mode::train(7), 1));
        assert_ne!(draw(Mode::train(7), 1), draw(Mode::train(7), 2));
        assert_ne!(draw(Mode::train(7), 1), draw(Mode::train(8), 1));
        assert_eq!(draw(Mode::Eval, 3), draw(Mode::Eval, 3));
    }

    #[test]
    fn derived_modes_keep_the_kind_and_split_the_seed() {
        assert_eq!(Mode::Eval.derive(1), Mode::Eval);
        let m = Mode::train(5);
        assert!(m.derive(1).is_train() && !Mode::Eval.is_train());
        assert_ne!(m.derive(1), m.derive(2));
        assert_ne!(m.derive(1), m);
        assert_eq!(m.derive(1), Mode::train(5).derive(1));
    }
}
