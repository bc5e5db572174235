//! The per-pixel terms of phase congruency (Kovesi's `phasecong3`, as RIFT2 uses it) from the
//! responses of one orientation at every scale: the amplitude sum, the energy before the noise
//! threshold, the frequency spread and the smallest scale's amplitude.
//!
//! Input: `nscale` response lines of complex f64 (even part `re`, odd part `im`), one pixel per
//! entry. The AVX2 path takes four pixels at a time with the same IEEE operations in the same
//! order as the scalar path (no fused multiply-add), so both give identical bits.

use super::phase_congruency::Cplx;

/// Kovesi's ε against division by zero.
pub(crate) const EPS: f64 = 1e-4;

/// The terms of one pixel.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub(crate) struct PixelTerms {
    /// `Σ_s (e·m̂e + o·m̂o − |e·m̂o − o·m̂e|)`, before the noise threshold.
    pub energy: f64,
    /// Frequency spread `(Σ_s A_s / (max_s A_s + ε) − 1) / (nscale − 1)`.
    pub width: f64,
    /// `Σ_s A_s`.
    pub amp: f64,
    /// `A_0`, the smallest scale's amplitude (for the noise estimate).
    pub a0: f64,
}

/// The terms of the pixel at `at` of the lines starting at `bases` in `block`.
pub(crate) fn pixel(block: &[Cplx], bases: &[usize], at: usize, ne: f64) -> PixelTerms {
    let (mut sum_a, mut sum_e, mut sum_o, mut max_a, mut a0) = (0.0, 0.0, 0.0, 0.0, 0.0);
    for (s, &b) in bases.iter().enumerate() {
        let v = block[b + at];
        // √(re² + im²) rather than `hypot` (a slow libm call); same value within an ulp.
        let a = (v.re * v.re + v.im * v.im).sqrt();
        if s == 0 {
            (sum_a, sum_e, sum_o, max_a, a0) = (a, v.re, v.im, a, a);
        } else {
            sum_a += a;
            sum_e += v.re;
            sum_o += v.im;
            max_a = f64::max(max_a, a);
        }
    }
    let x = (sum_e * sum_e + sum_o * sum_o).sqrt() + EPS;
    let me = sum_e / x;
    let mo = sum_o / x;
    let mut energy = 0.0;
    for &b in bases {
        let v = block[b + at];
        let (e, od) = (v.re, v.im);
        energy += e * me + od * mo - (e * mo - od * me).abs();
    }
    PixelTerms {
        energy,
        width: (sum_a / (max_a + EPS) - 1.0) / ne,
        amp: sum_a,
        a0,
    }
}

/// The terms of the four pixels `at..at + 4`, vectorised where the CPU has AVX2.
pub(crate) fn pixels4(block: &[Cplx], bases: &[usize], at: usize, ne: f64) -> [PixelTerms; 4] {
    #[cfg(target_arch = "x86_64")]
    if xpoint_kernels::simd::avx2() && bases.iter().all(|&b| b + at + 4 <= block.len()) {
        // SAFETY: AVX2 is present and every line holds the four pixels (checked above).
        return unsafe { pixels4_avx2(block, bases, at, ne) };
    }
    std::array::from_fn(|k| pixel(block, bases, at + k, ne))
}

/// # Safety
/// The CPU must support AVX2 and `block[b + at .. b + at + 4]` must exist for every base `b`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn pixels4_avx2(block: &[Cplx], bases: &[usize], at: usize, ne: f64) -> [PixelTerms; 4] {
    use std::arch::x86_64::*;
    // Four complex values load as (re0 im0 re1 im1), (re2 im2 re3 im3); the unpacks give the
    // lanes in the order 0, 2, 1, 3, which the end undoes.
    let load = |b: usize| {
        let p = block[b + at..b + at + 4].as_ptr().cast::<f64>();
        // SAFETY: the slice above holds four complex values, eight f64.
        let (lo, hi) = unsafe { (_mm256_loadu_pd(p), _mm256_loadu_pd(p.add(4))) };
        (_mm256_unpacklo_pd(lo, hi), _mm256_unpackhi_pd(lo, hi))
    };
    let amplitude = |re: __m256d, im: __m256d| {
        _mm256_sqrt_pd(_mm256_add_pd(_mm256_mul_pd(re, re), _mm256_mul_pd(im, im)))
    };
    let eps = _mm256_set1_pd(EPS);
    let (re, im) = load(bases[0]);
    let a0 = amplitude(re, im);
    let (mut sum_a, mut sum_e, mut sum_o, mut max_a) = (a0, re, im, a0);
    for &b in &bases[1..] {
        let (re, im) = load(b);
        let a = amplitude(re, im);
        sum_a = _mm256_add_pd(sum_a, a);
        sum_e = _mm256_add_pd(sum_e, re);
        sum_o = _mm256_add_pd(sum_o, im);
        // Amplitudes are never NaN, so `maxpd` equals `f64::max`.
        max_a = _mm256_max_pd(max_a, a);
    }
    let x = _mm256_add_pd(amplitude(sum_e, sum_o), eps);
    let me = _mm256_div_pd(sum_e, x);
    let mo = _mm256_div_pd(sum_o, x);
    let sign = _mm256_set1_pd(-0.0);
    let mut energy = _mm256_setzero_pd();
    for &b in bases {
        let (e, od) = load(b);
        let dot = _mm256_add_pd(_mm256_mul_pd(e, me), _mm256_mul_pd(od, mo));
        let cross = _mm256_sub_pd(_mm256_mul_pd(e, mo), _mm256_mul_pd(od, me));
        energy = _mm256_add_pd(energy, _mm256_sub_pd(dot, _mm256_andnot_pd(sign, cross)));
    }
    let one = _mm256_set1_pd(1.0);
    let width = _mm256_div_pd(
        _mm256_sub_pd(_mm256_div_pd(sum_a, _mm256_add_pd(max_a, eps)), one),
        _mm256_set1_pd(ne),
    );
    let lanes = |v: __m256d| {
        let mut out = [0.0; 4];
        // Back to pixel order 0, 1, 2, 3.
        let v = _mm256_permute4x64_pd::<0b11_01_10_00>(v);
        // SAFETY: `out` holds four f64.
        unsafe { _mm256_storeu_pd(out.as_mut_ptr(), v) };
        out
    };
    let (e, w, a, z) = (lanes(energy), lanes(width), lanes(sum_a), lanes(a0));
    std::array::from_fn(|k| PixelTerms {
        energy: e[k],
        width: w[k],
        amp: a[k],
        a0: z[k],
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn four_pixels_at_once_equal_one_at_a_time() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(11);
        let len = 37;
        let block: Vec<Cplx> = (0..4 * len)
            .map(|k| {
                // Some exact zeros, as outside a filter's support.
                if k % 17 == 0 {
                    Cplx::new(0.0, 0.0)
                } else {
                    Cplx::new(rng.random_range(-3.0..3.0), rng.random_range(-3.0..3.0))
                }
            })
            .collect();
        for ns in [2, 3, 4] {
            let bases: Vec<usize> = (0..ns).map(|s| s * len).collect();
            for at in 0..len - 4 {
                let want: [PixelTerms; 4] =
                    std::array::from_fn(|k| pixel(&block, &bases, at + k, ns as f64 - 1.0));
                assert_eq!(
                    pixels4(&block, &bases, at, ns as f64 - 1.0),
                    want,
                    "at {at}"
                );
            }
        }
    }
}
