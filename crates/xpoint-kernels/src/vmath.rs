//! Elementwise `exp` and the normal CDF written without calls or branches, so that their slice
//! loops vectorise (libm's `expf` and candle's `erf` are scalar calls, which the attention
//! softmax and the exact GELU spend most of their time in). On x86-64 the loops are compiled a
//! second time for AVX2 + FMA and chosen at run time.
//!
//! The selective scan's softplus (`ln 1p` and `exp`), sigmoid and SiLU are written the same
//! way.
//!
//! Accuracy, checked against f64 in the tests: `exp` within 2 ulp over the whole f32 range
//! (subnormal results included, `-inf → 0`, overflow → `inf`, NaN stays NaN); the normal CDF
//! within 3·10⁻⁷ absolute and 2·10⁻⁶ relative; softplus within 3 ulp where its value is
//! normal (the exp's 2 ulp carry into `ln(1 + z) ≈ z`), and sigmoid within 4·10⁻⁷ relative
//! (results below the normal range may flush to 0).

use rayon::prelude::*;

/// Elements per rayon task.
const CHUNK: usize = 1 << 14;

/// `a·b + c`, fused where the loop is compiled for FMA.
#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, c: f32) -> f32 {
    if FMA {
        a.mul_add(b, c)
    } else {
        a * b + c
    }
}

/// `eˣ` by `2ⁿ·e^r` with `n = round(x·log₂e)` and `|r| ≤ ln2/2`; `e^r` is its Taylor
/// polynomial of degree 7 (truncation below 10⁻⁸). `2ⁿ` is applied as two normal factors so
/// that results down to the smallest subnormal and up to `f32::MAX` stay exact in range.
#[inline(always)]
fn exp_one<const FMA: bool>(x: f32) -> f32 {
    // Round-to-nearest by adding 1.5·2²³: the integer lands in the low mantissa bits.
    const ROUND: f32 = 12_582_912.0;
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    // ln 2 in two parts (Cody–Waite): n·LN2_HI is exact for |n| < 2¹⁵.
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    // Beyond these every result is 0 or inf; NaN passes `clamp` unchanged.
    let xc = x.clamp(-104.0, 88.75);
    let t = madd::<FMA>(xc, LOG2E, ROUND);
    let n = t.to_bits() as i32 - ROUND.to_bits() as i32;
    let nf = t - ROUND;
    let r = madd::<FMA>(nf, -LN2_LO, madd::<FMA>(nf, -LN2_HI, xc));
    let mut p = 1.0 / 5040.0;
    for c in [
        1.0 / 720.0,
        1.0 / 120.0,
        1.0 / 24.0,
        1.0 / 6.0,
        0.5,
        1.0,
        1.0,
    ] {
        p = madd::<FMA>(p, r, c);
    }
    let h = n >> 1;
    let pow2 = |e: i32| f32::from_bits(((e + 127) as u32) << 23);
    p * pow2(h) * pow2(n - h)
}

/// `Φ(x) = (1 + erf(x/√2))/2`, from `erfc(z) = t·exp(−z² + P(t))`, `t = 1/(1 + z/2)`, with the
/// Chebyshev-fitted degree-9 `P` of Numerical Recipes (fractional error below 1.2·10⁻⁷ for all
/// `z ≥ 0`): the lower tail keeps its relative accuracy, the upper is `1 − Φ(−x)`.
#[inline(always)]
fn normal_cdf_one<const FMA: bool>(x: f32) -> f32 {
    const P: [f32; 10] = [
        -1.265_512_2,
        1.000_023_7,
        0.374_091_96,
        0.096_784_18,
        -0.186_288_06,
        0.278_868_07,
        -1.135_204,
        1.488_515_9,
        -0.822_152_23,
        0.170_872_77,
    ];
    let z = x.abs() * std::f32::consts::FRAC_1_SQRT_2;
    let t = 1.0 / madd::<FMA>(0.5, z, 1.0);
    let mut poly = P[9];
    for &c in P[..9].iter().rev() {
        poly = madd::<FMA>(poly, t, c);
    }
    let tail = 0.5 * t * exp_one::<FMA>(madd::<FMA>(-z, z, poly));
    if x < 0.0 {
        tail
    } else {
        1.0 - tail
    }
}

/// `ln(1 + z)` for `z ∈ [0, 1]`: `1 + z = 2ᵉ·m` with `m ∈ [√½, √2)`, `ln m = 2·atanh(s)`,
/// `s = (m − 1)/(m + 1)`, by its odd series to `s⁹` (`|s| ≤ 0.172`, truncation below 10⁻⁹),
/// plus the rounding error of `1 + z` to first order.
#[inline(always)]
fn ln_1p_unit<const FMA: bool>(z: f32) -> f32 {
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let u = 1.0 + z;
    // `u − 1` and `m − 1` are exact (Sterbenz), so `corr` recovers what `1 + z` rounded off.
    let corr = (z - (u - 1.0)) / u;
    let (m, e) = if u > std::f32::consts::SQRT_2 {
        (0.5 * u, 1.0)
    } else {
        (u, 0.0)
    };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = 1.0 / 9.0;
    for c in [1.0 / 7.0, 1.0 / 5.0, 1.0 / 3.0] {
        p = madd::<FMA>(p, s2, c);
    }
    let ln_m = madd::<FMA>(2.0 * s * s2, p, 2.0 * s);
    madd::<FMA>(e, LN2_HI, madd::<FMA>(e, LN2_LO, ln_m) + corr)
}

/// PyTorch's softplus (beta 1, threshold 20): `x` above 20, else `ln(1 + eˣ)`, computed as
/// `max(x, 0) + ln(1 + e^−|x|)` so that neither term overflows.
#[inline(always)]
fn softplus_one<const FMA: bool>(x: f32) -> f32 {
    let soft = x.max(0.0) + ln_1p_unit::<FMA>(exp_one::<FMA>(-x.abs()));
    if x > 20.0 {
        x
    } else {
        soft
    }
}

#[inline(always)]
fn exp_body<const FMA: bool>(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = exp_one::<FMA>(*v));
}

#[inline(always)]
fn softplus_body<const FMA: bool>(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = softplus_one::<FMA>(*v));
}

#[inline(always)]
fn sigmoid_one<const FMA: bool>(x: f32) -> f32 {
    1.0 / (1.0 + exp_one::<FMA>(-x))
}

#[inline(always)]
fn sigmoid_body<const FMA: bool>(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v = sigmoid_one::<FMA>(*v));
}

#[inline(always)]
fn silu_body<const FMA: bool>(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v *= sigmoid_one::<FMA>(*v));
}

#[inline(always)]
fn silu_backward_body<const FMA: bool>(x: &[f32], g: &mut [f32]) {
    for (g, &v) in g.iter_mut().zip(x) {
        // d/dx x·σ(x) = σ(x)·(1 + x·(1 − σ(x))).
        let s = sigmoid_one::<FMA>(v);
        *g *= s * madd::<FMA>(v, 1.0 - s, 1.0);
    }
}

/// `1/√(2π)`.
const INV_SQRT_2PI: f32 = 0.398_942_3;

#[inline(always)]
fn exp_shifted_sum_body<const FMA: bool>(x: &mut [f32], shift: f32) -> f32 {
    // Eight partial sums, so that the reduction vectorises too.
    let mut acc = [0f32; 8];
    let mut chunks = x.chunks_exact_mut(8);
    for ch in &mut chunks {
        for (a, v) in acc.iter_mut().zip(ch.iter_mut()) {
            *v = exp_one::<FMA>(*v - shift);
            *a += *v;
        }
    }
    let mut rest = 0f32;
    for v in chunks.into_remainder() {
        *v = exp_one::<FMA>(*v - shift);
        rest += *v;
    }
    acc.iter().sum::<f32>() + rest
}

#[inline(always)]
fn gelu_body<const FMA: bool>(x: &mut [f32]) {
    x.iter_mut().for_each(|v| *v *= normal_cdf_one::<FMA>(*v));
}

#[inline(always)]
fn gelu_backward_body<const FMA: bool>(x: &[f32], y: &[f32], g: &mut [f32]) {
    for ((g, &v), &out) in g.iter_mut().zip(x).zip(y) {
        // Φ(x) = GELU(x)/x, exact to an ulp or two; near 0 the quotient loses its digits.
        let cdf = if v.abs() > 1e-20 { out / v } else { 0.5 };
        let pdf = exp_one::<FMA>(-0.5 * v * v) * INV_SQRT_2PI;
        *g *= madd::<FMA>(v, pdf, cdf);
    }
}

/// Compiles each body twice (baseline and AVX2 + FMA) and dispatches at run time.
macro_rules! dispatch {
    ($name:ident, $fma:ident, $body:ident, ($($arg:ident: $ty:ty),*) -> $ret:ty) => {
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        fn $fma($($arg: $ty),*) -> $ret {
            $body::<true>($($arg),*)
        }

        fn $name($($arg: $ty),*) -> $ret {
            #[cfg(target_arch = "x86_64")]
            if $crate::simd::avx2_fma() {
                // SAFETY: the CPU has the features the function is compiled for.
                return unsafe { $fma($($arg),*) };
            }
            $body::<false>($($arg),*)
        }
    };
}

dispatch!(exp_run, exp_fma, exp_body, (x: &mut [f32]) -> ());
dispatch!(softplus_run, softplus_fma, softplus_body, (x: &mut [f32]) -> ());
dispatch!(sigmoid_run, sigmoid_fma, sigmoid_body, (x: &mut [f32]) -> ());
dispatch!(silu_run, silu_fma, silu_body, (x: &mut [f32]) -> ());
dispatch!(silu_backward_run, silu_backward_fma, silu_backward_body,
    (x: &[f32], g: &mut [f32]) -> ());
dispatch!(exp_shifted_sum_run, exp_shifted_sum_fma, exp_shifted_sum_body,
    (x: &mut [f32], shift: f32) -> f32);
dispatch!(gelu_run, gelu_fma, gelu_body, (x: &mut [f32]) -> ());

dispatch!(gelu_backward_run, gelu_backward_fma, gelu_backward_body,
    (x: &[f32], y: &[f32], g: &mut [f32]) -> ());

/// `x ← e^(x − shift)` elementwise and returns the sum of the results, on the calling thread:
/// the numerator and denominator of a softmax row whose maximum is `shift`.
pub fn exp_shifted_sum(x: &mut [f32], shift: f32) -> f32 {
    exp_shifted_sum_run(x, shift)
}

/// `x ← eˣ` elementwise, on the calling thread (within 2 ulp, as the module docs say).
pub fn exp_in_place(x: &mut [f32]) {
    exp_run(x)
}

/// `x ← softplus(x)` elementwise (PyTorch's, threshold 20), on the calling thread; within
/// 3 ulp of the exact value where that is a normal number.
pub fn softplus_in_place(x: &mut [f32]) {
    softplus_run(x)
}

/// `x ← 1/(1 + e⁻ˣ)` elementwise, on the calling thread (softplus's derivative).
pub fn sigmoid_in_place(x: &mut [f32]) {
    sigmoid_run(x)
}

/// SiLU `x·σ(x)` in place, parallel.
pub fn silu_in_place(x: &mut [f32]) {
    x.par_chunks_mut(CHUNK).for_each(silu_run);
}

/// `g ← g·SiLU′(x)` elementwise, parallel (`x` and `g` of one length).
pub fn silu_backward_in_place(x: &[f32], g: &mut [f32]) {
    g.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .for_each(|(g, x)| silu_backward_run(x, g));
}

/// The exact (erf) GELU `x·Φ(x)` in place, parallel.
pub fn gelu_in_place(x: &mut [f32]) {
    x.par_chunks_mut(CHUNK).for_each(gelu_run);
}

/// The exact GELU of `x` into a new vector, parallel, in one pass over memory (each task
/// copies a chunk and transforms it in cache).
pub fn gelu_of(x: &[f32]) -> Vec<f32> {
    crate::par_copy_map(x, CHUNK, |_, c| gelu_run(c))
}

/// `g ← g·GELU′(x)` elementwise (the exact GELU's derivative `Φ(x) + x·φ(x)`), parallel, with
/// the forward's output `y = GELU(x)` at hand: `Φ(x)` is `y/x`, which leaves one `exp` per
/// element. All three have the same length.
pub fn gelu_backward_in_place(x: &[f32], y: &[f32], g: &mut [f32]) {
    g.par_chunks_mut(CHUNK)
        .zip(x.par_chunks(CHUNK))
        .zip(y.par_chunks(CHUNK))
        .for_each(|((g, x), y)| gelu_backward_run(x, y, g));
}

#[cfg(test)]
mod tests;
