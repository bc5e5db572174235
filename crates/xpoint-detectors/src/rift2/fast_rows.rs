//! FAST-9/16 scores of one image row, 32 pixels at a time with AVX-512 BW: the same
//! doubling-window arc minima as the scalar path in [`super::fast`],
//! on 16-bit lanes (differences of u8 pixels fit), so both give identical score maps.
//!
//! Shapes: the map is row-major `H × W` u8; a row of scores is `W` i32, written at columns
//! `3..W−3` only.

use super::fast::CIRCLE;

/// Writes the scores of row `y` (`3 ≤ y < H − 3`) at threshold `t` into `out` (`W` values),
/// as `score_map` defines them, if the CPU has AVX-512 BW; returns whether it did.
pub(super) fn score_row(map: &[u8], w: usize, y: usize, t: i32, out: &mut [i32]) -> bool {
    #[cfg(target_arch = "x86_64")]
    if xpoint_kernels::simd::avx512bw() && w >= 7 && out.len() == w {
        let h = map.len() / w;
        if y >= 3 && y + 3 < h {
            // SAFETY: AVX-512 F and BW are present; `3 ≤ y < H − 3` and `W ≥ 7`, so every
            // masked load stays inside the map (see `row_avx512`).
            unsafe { row_avx512(map, w, y, t, out) };
            return true;
        }
    }
    let _ = (map, w, y, t, out);
    false
}

/// # Safety
/// The CPU must support AVX-512 F and BW; `W ≥ 7`, `3 ≤ y < H − 3`, `out.len() == W`.
/// Loads of 32 columns starting at `x + dx` (`3 ≤ x`, `|dx| ≤ 3`) are masked to the columns
/// `< W − 3 + dx`, all inside rows `y − 3..=y + 3`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512bw")]
unsafe fn row_avx512(map: &[u8], w: usize, y: usize, t: i32, out: &mut [i32]) {
    use std::arch::x86_64::*;
    let offsets: [isize; 16] = std::array::from_fn(|k| CIRCLE[k].1 * w as isize + CIRCLE[k].0);
    let tv = _mm512_set1_epi16(t as i16);
    let one = _mm512_set1_epi16(1);
    let row = y * w;
    let end = w - 3;
    for x in (3..end).step_by(32) {
        let n = (end - x).min(32);
        let valid: __mmask32 = if n == 32 { u32::MAX } else { (1u32 << n) - 1 };
        let at = row + x;
        // SAFETY: lanes `< n` read columns `x + dx .. x + dx + n ≤ W − 3 + dx` of rows
        // `y + dy`, inside the map; the other lanes are masked off.
        let load = |off: isize| unsafe {
            let p = map.as_ptr().offset(at as isize + off);
            _mm512_cvtepu8_epi16(_mm256_maskz_loadu_epi8(valid, p.cast()))
        };
        let c = load(0);
        // d = centre − circle pixel, in circular order.
        let d: [__m512i; 16] = std::array::from_fn(|k| _mm512_sub_epi16(c, load(offsets[k])));
        let dd = |i: usize| d[i % 16];
        let mn2: [__m512i; 24] = std::array::from_fn(|i| _mm512_min_epi16(dd(i), dd(i + 1)));
        let mx2: [__m512i; 24] = std::array::from_fn(|i| _mm512_max_epi16(dd(i), dd(i + 1)));
        let mn4: [__m512i; 20] = std::array::from_fn(|i| _mm512_min_epi16(mn2[i], mn2[i + 2]));
        let mx4: [__m512i; 20] = std::array::from_fn(|i| _mm512_max_epi16(mx2[i], mx2[i + 2]));
        let mut darkest = _mm512_set1_epi16(i16::MIN);
        let mut brightest = _mm512_set1_epi16(i16::MAX);
        for i in 0..16 {
            let mn9 = _mm512_min_epi16(_mm512_min_epi16(mn4[i], mn4[i + 4]), dd(i + 8));
            let mx9 = _mm512_max_epi16(_mm512_max_epi16(mx4[i], mx4[i + 4]), dd(i + 8));
            darkest = _mm512_max_epi16(darkest, mn9);
            brightest = _mm512_min_epi16(brightest, mx9);
        }
        // max(dark, bright) − 1 with bright = −min(mx9).
        let score = _mm512_sub_epi16(
            _mm512_max_epi16(darkest, _mm512_sub_epi16(_mm512_setzero_si512(), brightest)),
            one,
        );
        // The scalar path's quick rejection needs no vector form: a score `≥ t` means an arc
        // of 9 beyond `t`, which holds two of the compass pixels.
        let keep = _mm512_cmpge_epi16_mask(score, tv) & valid;
        let score = _mm512_maskz_mov_epi16(keep, score);
        let lo = _mm512_cvtepi16_epi32(_mm512_castsi512_si256(score));
        let hi = _mm512_cvtepi16_epi32(_mm512_extracti64x4_epi64::<1>(score));
        // SAFETY: lanes `< n` are columns `x..x + n ≤ W − 3` of `out` (`W` long).
        unsafe {
            let p = out.as_mut_ptr().add(x);
            _mm512_mask_storeu_epi32(p, valid as u16, lo);
            _mm512_mask_storeu_epi32(p.add(16), (valid >> 16) as u16, hi);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::fast::score_map_scalar;
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The vector rows give the scalar score map exactly, on noise and on blocky images, at
    /// several thresholds and widths (tails of every length).
    #[test]
    fn vector_rows_equal_scalar_rows() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        for (w, h) in [(7, 7), (8, 9), (38, 12), (40, 11), (71, 20), (100, 9)] {
            for blocky in [false, true] {
                let map: Vec<u8> = (0..w * h)
                    .map(|i| {
                        if blocky {
                            let v = ((i % w) / 3 + (i / w) / 4) % 3;
                            (v * 100) as u8 + rng.random_range(0..3u8)
                        } else {
                            rng.random_range(0..=255u8)
                        }
                    })
                    .collect();
                for t in [0u8, 1, 10, 40, 120] {
                    let want = score_map_scalar(&map, w, h, t);
                    let mut got = vec![0i32; w * h];
                    let mut any = false;
                    for y in 3..h - 3 {
                        any |= score_row(&map, w, y, i32::from(t), &mut got[y * w..(y + 1) * w]);
                    }
                    if any {
                        assert_eq!(got, want, "{w}×{h}, blocky {blocky}, t {t}");
                    }
                }
            }
        }
    }
}
