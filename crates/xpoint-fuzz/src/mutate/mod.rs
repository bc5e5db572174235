//! The seeded mutator: byte-level changes for every format, plus cheap structure-aware ones
//! (text tokens and lines, zip members, the safetensors header, PNG checksums).

mod container;
mod text;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::Format;

/// The largest input handed to a target (the default of `--max-len`).
pub const DEFAULT_MAX_LEN: usize = 64 << 10;

/// Values at the edges of the integer types, tried at random offsets.
const INTERESTING: [u64; 14] = [
    0,
    1,
    0x7f,
    0x80,
    0xff,
    0x100,
    0x7fff,
    0x8000,
    0xffff,
    0x1_0000,
    0x7fff_ffff,
    0x8000_0000,
    0xffff_ffff,
    u64::MAX,
];

/// Derives inputs from corpus entries, reproducibly from a seed.
#[derive(Debug)]
pub struct Mutator {
    rng: ChaCha8Rng,
    max_len: usize,
}

impl Mutator {
    /// A mutator drawing from `seed`, whose outputs are at most `max_len` bytes.
    pub fn new(seed: u64, max_len: usize) -> Self {
        Mutator {
            rng: ChaCha8Rng::seed_from_u64(seed),
            max_len: max_len.max(1),
        }
    }

    /// A variant of `base`; `other` (another corpus entry) is the material for splicing.
    pub fn mutate(&mut self, base: &[u8], other: &[u8], format: Format) -> Vec<u8> {
        let mut data = base.to_vec();
        let structured = self.rng.random_bool(0.5);
        match format {
            Format::Zip if structured => container::mutate_zip_member(self, &mut data),
            Format::Safetensors if structured => container::mutate_safetensors(self, &mut data),
            _ => self.stack(&mut data, other, format),
        }
        // Mostly repaired, so the decoders get past the checksums; sometimes not, so the
        // checksum errors stay covered.
        if format == Format::Image && self.rng.random_bool(0.8) {
            container::fix_png_crcs(&mut data);
        }
        data.truncate(self.max_len);
        data
    }

    /// One to eight stacked mutations, mostly few (shallow variants of a valid file get
    /// deepest into a parser).
    fn stack(&mut self, data: &mut Vec<u8>, other: &[u8], format: Format) {
        let rounds = 1 << self.rng.random_range(0..4);
        for _ in 0..self.rng.random_range(1..=rounds) {
            if format == Format::Text && self.rng.random_bool(0.6) {
                text::mutate(self, data);
            } else {
                self.bytes(data, other);
            }
        }
    }

    /// One byte-level mutation.
    pub(crate) fn bytes(&mut self, data: &mut Vec<u8>, other: &[u8]) {
        if data.is_empty() {
            let n = self.rng.random_range(1..=16);
            data.extend((0..n).map(|_| self.rng.random::<u8>()));
            return;
        }
        let len = data.len();
        match self.rng.random_range(0..11) {
            0 => {
                let i = self.index(len);
                data[i] ^= 1 << self.rng.random_range(0..8);
            }
            1 => {
                let i = self.index(len);
                data[i] = self.rng.random();
            }
            2 => self.interesting(data),
            3 => {
                // Small arithmetic on one byte: lengths and counts off by a little.
                let i = self.index(len);
                let d = self.rng.random_range(1..=16u8);
                data[i] = if self.rng.random() {
                    data[i].wrapping_add(d)
                } else {
                    data[i].wrapping_sub(d)
                };
            }
            4 => {
                let at = self.rng.random_range(0..=len);
                let n = self.small_len();
                let fill: Vec<u8> = if self.rng.random() {
                    (0..n).map(|_| self.rng.random()).collect()
                } else {
                    vec![self.rng.random(); n]
                };
                splice_in(data, at, &fill, self.max_len);
            }
            5 => {
                let (a, b) = self.range(len);
                data.drain(a..b);
            }
            6 => {
                // Duplicate a range in place: repeated chunks, records, tags.
                let (a, b) = self.range(len);
                let chunk = data[a..b].to_vec();
                splice_in(data, b, &chunk, self.max_len);
            }
            7 => {
                // Copy a range over another.
                let (a, b) = self.range(len);
                let chunk = data[a..b].to_vec();
                let at = self.index(len);
                let n = chunk.len().min(len - at);
                data[at..at + n].copy_from_slice(&chunk[..n]);
            }
            8 => data.truncate(self.index(len)),
            9 if !other.is_empty() => {
                // Splice: this entry's head with another's tail.
                let cut = self.rng.random_range(0..=len);
                let from = self.index(other.len());
                data.truncate(cut);
                data.extend_from_slice(&other[from..other.len().min(from + self.max_len)]);
            }
            _ if !other.is_empty() => {
                // A chunk of another entry inserted.
                let (a, b) = self.range(other.len());
                let at = self.rng.random_range(0..=len);
                splice_in(data, at, &other[a..b], self.max_len);
            }
            _ => data.reverse(),
        }
    }

    /// An edge value written at a random offset as 1, 2, 4 or 8 bytes, either byte order.
    fn interesting(&mut self, data: &mut [u8]) {
        let v = INTERESTING[self.rng.random_range(0..INTERESTING.len())];
        let width = 1usize << self.rng.random_range(0..4);
        let width = width.min(data.len());
        // The value's low `width` bytes.
        let (le, be) = (v.to_le_bytes(), v.to_be_bytes());
        let src = if self.rng.random() {
            &le[..width]
        } else {
            &be[8 - width..]
        };
        let at = self.index(data.len() - width + 1);
        data[at..at + width].copy_from_slice(src);
    }

    pub(crate) fn index(&mut self, len: usize) -> usize {
        if len == 0 {
            0
        } else {
            self.rng.random_range(0..len)
        }
    }

    /// A non-empty range of `0..len` (`len > 0`), mostly short.
    pub(crate) fn range(&mut self, len: usize) -> (usize, usize) {
        let a = self.index(len);
        let n = self.small_len().min(len - a).max(1);
        (a, a + n)
    }

    /// A length between 1 and 4096, small ones far more likely.
    fn small_len(&mut self) -> usize {
        let bits = self.rng.random_range(0..=12);
        self.rng.random_range(1..=1usize << bits)
    }

    pub(crate) fn rng(&mut self) -> &mut ChaCha8Rng {
        &mut self.rng
    }

    pub(crate) fn max_len(&self) -> usize {
        self.max_len
    }
}

/// Inserts `chunk` at `at`, keeping the result within `max_len`.
pub(crate) fn splice_in(data: &mut Vec<u8>, at: usize, chunk: &[u8], max_len: usize) {
    let room = max_len.saturating_sub(data.len());
    let chunk = &chunk[..chunk.len().min(room)];
    data.splice(at..at, chunk.iter().copied());
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_inputs_within_the_cap() {
        let base = b"labels:\n  num_homographies: 10\n  detector: { type: rift2 }\n".to_vec();
        let run = |seed| {
            let mut m = Mutator::new(seed, 64);
            (0..200)
                .map(|_| m.mutate(&base, b"other", Format::Text))
                .collect::<Vec<_>>()
        };
        let a = run(7);
        assert_eq!(a, run(7));
        assert_ne!(a, run(8));
        assert!(a.iter().all(|d| d.len() <= 64));
        assert!(a.iter().any(|d| d != &base[..64.min(base.len())]));
    }

    #[test]
    fn empty_inputs_grow() {
        let mut m = Mutator::new(1, 1024);
        for format in [
            Format::Binary,
            Format::Image,
            Format::Zip,
            Format::Safetensors,
        ] {
            for _ in 0..50 {
                m.mutate(&[], &[], format);
            }
        }
        let mut data = Vec::new();
        m.bytes(&mut data, &[]);
        assert!(!data.is_empty());
    }
}
