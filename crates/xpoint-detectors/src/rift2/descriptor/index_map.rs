//! The maximum index map of RIFT2 (Li et al.) as the descriptor sampler reads it.
//!
//! Shapes: values row-major `H × W` u8 plus [`PAD`] bytes, so that a four-byte load at any
//! in-image tap stays inside; quads `H · W + 1` u16.

use rayon::prelude::*;

/// Bytes after the last pixel, so a four-byte load at any valid tap stays inside.
const PAD: usize = 4;

/// The maximum index map, padded for the sampler.
pub struct IndexMap {
    pub(super) values: Vec<u8>,
    /// Per pixel `i`, its four bilinear taps `values[i], [i + 1], [i + W], [i + W + 1]` in
    /// three bits each, lowest first, so that one load fetches a sample's taps; zero where a
    /// tap would leave the image, and one entry of padding. Empty unless every value is
    /// below 8.
    pub(super) quads: Vec<u16>,
    /// The largest value.
    pub(super) max: u8,
    pub(super) width: usize,
    pub(super) height: usize,
}

impl IndexMap {
    /// A padded copy of the row-major `w × h` map `mim` (which must hold `w · h` values).
    pub fn new(mim: &[u8], w: usize, h: usize) -> Self {
        let mut values = Vec::with_capacity(w * h + PAD);
        values.extend_from_slice(&mim[..w * h]);
        values.resize(w * h + PAD, 0);
        let max = values.iter().copied().max().unwrap_or(0);
        let mut quads = Vec::new();
        if max < 8 && w > 0 {
            quads.resize(w * h + 1, 0u16);
            // The last row and column keep zeros: their taps would leave the image.
            let rows = h.saturating_sub(1);
            quads[..rows * w]
                .par_chunks_mut(w)
                .enumerate()
                .for_each(|(y, out)| {
                    let (top, bottom) = (&values[y * w..][..w], &values[(y + 1) * w..][..w]);
                    let pairs = top.windows(2).zip(bottom.windows(2));
                    for (q, (t, b)) in out.iter_mut().zip(pairs) {
                        let tap = |v: u8, shift: u16| u16::from(v) << shift;
                        *q = tap(t[0], 0) | tap(t[1], 3) | tap(b[0], 6) | tap(b[1], 9);
                    }
                });
        }
        IndexMap {
            max,
            values,
            quads,
            width: w,
            height: h,
        }
    }

    /// Width.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height.
    pub fn height(&self) -> usize {
        self.height
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quads_hold_the_four_taps() {
        let (w, h) = (5, 4);
        let mim: Vec<u8> = (0..w * h).map(|i| (i * 3 % 8) as u8).collect();
        let map = IndexMap::new(&mim, w, h);
        assert_eq!(map.quads.len(), w * h + 1);
        for y in 0..h {
            for x in 0..w {
                let q = map.quads[y * w + x];
                if x + 1 < w && y + 1 < h {
                    let i = y * w + x;
                    let taps = [mim[i], mim[i + 1], mim[i + w], mim[i + w + 1]];
                    for (k, &t) in taps.iter().enumerate() {
                        assert_eq!((q >> (3 * k)) & 7, u16::from(t), "({x}, {y}) tap {k}");
                    }
                } else {
                    assert_eq!(q, 0, "({x}, {y})");
                }
            }
        }
        // Values of 8 or more do not fit three bits: no quads.
        assert!(IndexMap::new(&[0, 8, 1, 2], 2, 2).quads.is_empty());
    }
}
