//! The last step of phase congruency (Kovesi's `phasecong3`, as RIFT2 uses it): per pixel,
//! each orientation's phase congruency from its energy, frequency spread and amplitude, the
//! maximum moment of their covariance, and the maximum index map (the orientation of largest
//! amplitude). With AVX-512, eight pixels at a time: the same IEEE operations in the same
//! order, with the rare `exp` (only above the noise threshold) taken per lane from libm, so
//! both paths give identical maps.
//!
//! Shapes: per orientation three `H·W` f64 maps; outputs `H·W` f64 and `H·W` u8.

use super::pc_pixels::EPS;

/// One orientation's per-pixel results and the constants that turn them into phase congruency.
pub(crate) struct Orientation<'a> {
    /// Energy before the noise threshold.
    pub energy: &'a [f64],
    /// Frequency spread.
    pub width: &'a [f64],
    /// Amplitude summed over the scales.
    pub amp: &'a [f64],
    /// Noise threshold `T`.
    pub threshold: f64,
    /// `(sin, cos)` of the orientation angle.
    pub sin_cos: (f64, f64),
}

/// Sharpness and cut-off of the weighting sigmoid.
#[derive(Clone, Copy)]
pub(crate) struct Sigmoid {
    pub g: f64,
    pub cut_off: f64,
}

impl Sigmoid {
    /// `exp(g · (cut_off − width))`, the weight's exponential.
    #[inline]
    fn exp_term(self, width: f64) -> f64 {
        (self.g * (self.cut_off - width)).exp()
    }
}

/// Phase congruency of one orientation at pixel `i`.
#[inline]
fn pc(o: &Orientation, sig: Sigmoid, i: usize) -> f64 {
    let energy = (o.energy[i] - o.threshold).max(0.0);
    // Kovesi divides without ε; a zero amplitude only occurs with zero energy. Below the
    // noise threshold the result is 0 whatever the weight: its `exp` is skipped.
    if o.amp[i] > 0.0 && energy > 0.0 {
        let weight = 1.0 / (1.0 + sig.exp_term(o.width[i]));
        weight * energy / o.amp[i]
    } else {
        0.0
    }
}

/// Pixels `at..at + m_out.len()`: maximum moment into `m_out`, index map into `i_out`.
pub(crate) fn combine(
    orients: &[Orientation],
    sig: Sigmoid,
    at: usize,
    m_out: &mut [f64],
    i_out: &mut [u8],
) {
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if xpoint_kernels::simd::avx512f() && orients.len() <= u8::MAX as usize {
        // SAFETY: AVX-512 F is present; every map holds the pixels `at..at + len`.
        done = unsafe { combine_avx512(orients, sig, at, m_out, i_out) };
    }
    combine_scalar(orients, sig, at, done, m_out, i_out);
}

/// Pixels from `from` on, one at a time.
pub(crate) fn combine_scalar(
    orients: &[Orientation],
    sig: Sigmoid,
    at: usize,
    from: usize,
    m_out: &mut [f64],
    i_out: &mut [u8],
) {
    let n = orients.len() as f64;
    let half = n / 2.0;
    for (j, (m, idx)) in m_out
        .iter_mut()
        .zip(i_out.iter_mut())
        .enumerate()
        .skip(from)
    {
        let i = at + j;
        let (mut covx2, mut covy2, mut covxy) = (0.0, 0.0, 0.0);
        let mut best = f64::NEG_INFINITY;
        for (k, o) in orients.iter().enumerate() {
            let p = pc(o, sig, i);
            let (s, c) = o.sin_cos;
            let cx = p * c;
            let cy = p * s;
            covx2 += cx * cx;
            covy2 += cy * cy;
            covxy += cx * cy;
            if o.amp[i] > best {
                best = o.amp[i];
                *idx = k as u8;
            }
        }
        let x2 = covx2 / half;
        let y2 = covy2 / half;
        let xy = covxy * 4.0 / n;
        let denom = (xy * xy + (x2 - y2) * (x2 - y2)).sqrt() + EPS;
        *m = (x2 + y2 + denom) / 2.0;
    }
}

/// Eight pixels at a time; returns how many it did (a multiple of eight).
///
/// # Safety
/// The CPU must support AVX-512 F; every map must hold pixels `at..at + m_out.len()`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn combine_avx512(
    orients: &[Orientation],
    sig: Sigmoid,
    at: usize,
    m_out: &mut [f64],
    i_out: &mut [u8],
) -> usize {
    use std::arch::x86_64::*;
    let len = m_out.len().min(i_out.len());
    let n8 = len / 8 * 8;
    let n = orients.len() as f64;
    let (half, nv) = (_mm512_set1_pd(n / 2.0), _mm512_set1_pd(n));
    let (zero, one, four) = (
        _mm512_setzero_pd(),
        _mm512_set1_pd(1.0),
        _mm512_set1_pd(4.0),
    );
    let (two, eps) = (_mm512_set1_pd(2.0), _mm512_set1_pd(EPS));
    let mut ex = [0.0f64; 8];
    let end = at + n8;
    assert!(orients
        .iter()
        .all(|o| end <= o.energy.len() && end <= o.width.len() && end <= o.amp.len()));
    for j in (0..n8).step_by(8) {
        let i = at + j;
        let (mut covx2, mut covy2, mut covxy) = (zero, zero, zero);
        let mut best = _mm512_set1_pd(f64::NEG_INFINITY);
        let mut idx = _mm512_setzero_si512();
        for (k, o) in orients.iter().enumerate() {
            // SAFETY: pixels `i..i + 8` are inside the three maps (asserted above).
            let (e, amp) = unsafe {
                (
                    _mm512_loadu_pd(o.energy.as_ptr().add(i)),
                    _mm512_loadu_pd(o.amp.as_ptr().add(i)),
                )
            };
            let energy = _mm512_max_pd(_mm512_sub_pd(e, _mm512_set1_pd(o.threshold)), zero);
            let live = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(amp, zero)
                & _mm512_cmp_pd_mask::<_CMP_GT_OQ>(energy, zero);
            let p = if live == 0 {
                zero
            } else {
                for (l, v) in ex.iter_mut().enumerate() {
                    *v = if live & (1 << l) != 0 {
                        sig.exp_term(o.width[i + l])
                    } else {
                        0.0
                    };
                }
                // SAFETY: `ex` holds eight f64.
                let exv = unsafe { _mm512_loadu_pd(ex.as_ptr()) };
                let weight = _mm512_div_pd(one, _mm512_add_pd(one, exv));
                let p = _mm512_div_pd(_mm512_mul_pd(weight, energy), amp);
                _mm512_maskz_mov_pd(live, p)
            };
            let (s, c) = o.sin_cos;
            let cx = _mm512_mul_pd(p, _mm512_set1_pd(c));
            let cy = _mm512_mul_pd(p, _mm512_set1_pd(s));
            covx2 = _mm512_add_pd(covx2, _mm512_mul_pd(cx, cx));
            covy2 = _mm512_add_pd(covy2, _mm512_mul_pd(cy, cy));
            covxy = _mm512_add_pd(covxy, _mm512_mul_pd(cx, cy));
            let better = _mm512_cmp_pd_mask::<_CMP_GT_OQ>(amp, best);
            best = _mm512_mask_mov_pd(best, better, amp);
            idx = _mm512_mask_mov_epi64(idx, better, _mm512_set1_epi64(k as i64));
        }
        let x2 = _mm512_div_pd(covx2, half);
        let y2 = _mm512_div_pd(covy2, half);
        let xy = _mm512_div_pd(_mm512_mul_pd(covxy, four), nv);
        let d = _mm512_sub_pd(x2, y2);
        let denom = _mm512_add_pd(
            _mm512_sqrt_pd(_mm512_add_pd(_mm512_mul_pd(xy, xy), _mm512_mul_pd(d, d))),
            eps,
        );
        let m = _mm512_div_pd(_mm512_add_pd(_mm512_add_pd(x2, y2), denom), two);
        // SAFETY: `j + 8 ≤ n8 ≤ len` for both outputs.
        unsafe {
            _mm512_storeu_pd(m_out.as_mut_ptr().add(j), m);
            let bytes = _mm512_cvtepi64_epi8(idx);
            std::ptr::copy_nonoverlapping(
                (&bytes as *const __m128i).cast::<u8>(),
                i_out.as_mut_ptr().add(j),
                8,
            );
        }
    }
    n8
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The vector path gives the scalar maps bit for bit, with pixels above and below the
    /// thresholds, zero amplitudes, ties between orientations and a ragged tail.
    #[test]
    fn vector_pixels_equal_scalar_pixels() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(17);
        let (len, norient) = (203, 6);
        let mut maps: Vec<[Vec<f64>; 3]> = Vec::new();
        for _ in 0..norient {
            let energy: Vec<f64> = (0..len).map(|_| rng.random_range(0.0..2.0)).collect();
            let width: Vec<f64> = (0..len).map(|_| rng.random_range(0.0..1.0)).collect();
            let amp: Vec<f64> = (0..len)
                .map(|i| match i % 7 {
                    0 => 0.0,
                    1 => 1.0,
                    _ => rng.random_range(0.0..3.0),
                })
                .collect();
            maps.push([energy, width, amp]);
        }
        let orients: Vec<Orientation> = maps
            .iter()
            .enumerate()
            .map(|(o, [energy, width, amp])| Orientation {
                energy,
                width,
                amp,
                threshold: 0.8 + 0.1 * o as f64,
                sin_cos: (o as f64 * std::f64::consts::PI / norient as f64).sin_cos(),
            })
            .collect();
        let sig = Sigmoid {
            g: 10.0,
            cut_off: 0.5,
        };
        let at = 3;
        let (mut m1, mut i1) = (vec![0.0; len - at], vec![0u8; len - at]);
        let (mut m2, mut i2) = (vec![0.0; len - at], vec![0u8; len - at]);
        combine(&orients, sig, at, &mut m1, &mut i1);
        combine_scalar(&orients, sig, at, 0, &mut m2, &mut i2);
        assert_eq!(i1, i2);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&m1), bits(&m2));
        assert!(m2.iter().any(|&m| m > EPS));
    }
}
