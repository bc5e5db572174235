//! Rotated-patch sampling of the RIFT2 descriptor (Li et al.): bilinear samples of the maximum
//! index map on the grid `(x + u cos t − v sin t, y + u sin t + v cos t)`, each sorted into a
//! category (see the parent module) and counted per descriptor cell.
//!
//! Shapes: the map is row-major `H × W` u8 (padded by [`PAD`] bytes so four-byte gathers stay
//! inside); counts are `cells × categories × LANES` u32. The AVX2 path computes the same IEEE
//! operations in the same order as the scalar one, so both give identical counts.

/// Neighbouring samples usually share a category: counting them into separate lanes keeps the
/// increments from waiting on each other through memory.
pub(super) const LANES: usize = 4;

/// Bytes after the last pixel, so a four-byte load at any valid tap stays inside.
const PAD: usize = 4;

/// `floor(v)` for finite `v` of moderate size, without a libm call (baseline x86-64 has no
/// rounding instruction); the result equals `v.floor()`.
#[inline]
pub(super) fn floor_i(v: f64) -> i64 {
    let t = v as i64;
    t - i64::from(v < t as f64)
}

/// Number of sample categories for `nbin` bins: `2v ∈ [0, 2·nbin]` gives `2·(2·nbin + 1)`
/// (whole or not), plus one for out-of-image samples (the last).
pub(super) fn categories(nbin: usize) -> usize {
    2 * (2 * nbin + 1) + 1
}

/// A value of category `cat` (every other value of it falls in the same bins).
pub(super) fn representative(cat: usize, nbin: usize) -> f64 {
    if cat == categories(nbin) - 1 {
        return f64::NAN;
    }
    let half = (cat / 2) as f64 / 2.0;
    if cat.is_multiple_of(2) {
        half
    } else {
        half + 0.25
    }
}

/// Category of sample value `v ≥ 0` (NaN: out of image; `⌊2v⌋` is clamped to `0..=top`).
#[inline(always)]
pub(super) fn category(v: f64, nan_cat: usize, top: i64) -> usize {
    let t = 2.0 * v;
    let k = t as i64;
    // `v ≥ 0`, so truncation is the floor; `k as f64 != t` marks a fractional value.
    let cat = (2 * k.clamp(0, top)) as usize + usize::from(k as f64 != t);
    if v.is_nan() {
        nan_cat
    } else {
        cat
    }
}

/// The maximum index map, padded for the sampler.
pub struct IndexMap {
    values: Vec<u8>,
    width: usize,
    height: usize,
}

impl IndexMap {
    /// A padded copy of the row-major `w × h` map `mim` (which must hold `w · h` values).
    pub fn new(mim: &[u8], w: usize, h: usize) -> Self {
        let mut values = Vec::with_capacity(w * h + PAD);
        values.extend_from_slice(&mim[..w * h]);
        values.resize(w * h + PAD, 0);
        IndexMap {
            values,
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

/// Everything one patch row needs.
pub(super) struct RowKernel<'a> {
    pub map: &'a IndexMap,
    /// Per patch column `u`: `x + u cos t` and `y + u sin t`.
    pub xu: &'a [f64],
    pub yu: &'a [f64],
    /// Per patch column, `cell column · categories`.
    pub col_cell: &'a [u32],
    /// Value of out-of-image samples, and the offset added to the others.
    pub outside: f64,
    pub offset: f64,
    pub nan_cat: usize,
    pub top: i64,
}

impl RowKernel<'_> {
    /// Counts the row at `(−v sin t, v cos t)` whose cell row starts at `row_base`.
    pub fn count_row(&self, vs: f64, vc: f64, row_base: u32, counts: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx512f")
            && std::arch::is_x86_feature_detected!("avx512vl")
        {
            // SAFETY: AVX-512 F and VL are present; the gathers are masked to in-image taps
            // (see `row_avx512`).
            let done = unsafe { self.row_avx512(vs, vc, row_base, counts) };
            self.row_scalar(done, vs, vc, row_base, counts);
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: AVX2 is present; the kernel's loads stay inside the padded map (see
            // `row_avx2`).
            let done = unsafe { self.row_avx2(vs, vc, row_base, counts) };
            self.row_scalar(done, vs, vc, row_base, counts);
            return;
        }
        self.row_scalar(0, vs, vc, row_base, counts);
    }

    /// Columns `from..` of the row, one sample at a time.
    pub fn row_scalar(&self, from: usize, vs: f64, vc: f64, row_base: u32, counts: &mut [u32]) {
        let (w, values) = (self.map.width, &self.map.values);
        let (wmax, hmax) = (w as i64 - 2, self.map.height as i64 - 2);
        for ui in from..self.xu.len() {
            let px = self.xu[ui] - vs;
            let py = self.yu[ui] + vc;
            let (fx, fy) = (floor_i(px), floor_i(py));
            let val = if fx >= 0 && fy >= 0 && fx <= wmax && fy <= hmax {
                let (ax, ay) = (px - fx as f64, py - fy as f64);
                let i = fy as usize * w + fx as usize;
                let q = &values[i..i + w + 2];
                let t = f64::from(q[0]) * (1.0 - ax) + f64::from(q[1]) * ax;
                let b = f64::from(q[w]) * (1.0 - ax) + f64::from(q[w + 1]) * ax;
                t * (1.0 - ay) + b * ay + self.offset
            } else {
                self.outside
            };
            let cell = row_base as usize + self.col_cell[ui] as usize;
            let cat = cell + category(val, self.nan_cat, self.top);
            counts[cat * LANES + ui % LANES] += 1;
        }
    }

    /// Four columns at a time; returns how many columns it did (a multiple of four).
    ///
    /// # Safety
    /// The CPU must support AVX2. Gathers read four bytes at flat tap indices that lie inside
    /// `[0, W·H − 2]` (out-of-image lanes read index 0), within the padded map.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn row_avx2(&self, vs: f64, vc: f64, row_base: u32, counts: &mut [u32]) -> usize {
        use std::arch::x86_64::*;
        const _: () = assert!(LANES == 4);
        let n4 = self.xu.len() / 4 * 4;
        let (w, values) = (self.map.width, &self.map.values);
        let ptr = values.as_ptr().cast::<i32>();
        let zero = _mm256_setzero_pd();
        let one = _mm256_set1_pd(1.0);
        let two = _mm256_set1_pd(2.0);
        let wmax = _mm256_set1_pd(w as f64 - 2.0);
        let hmax = _mm256_set1_pd(self.map.height as f64 - 2.0);
        let wf = _mm256_set1_pd(w as f64);
        let (vs4, vc4) = (_mm256_set1_pd(vs), _mm256_set1_pd(vc));
        let offset = _mm256_set1_pd(self.offset);
        let outside = _mm256_set1_pd(self.outside);
        let top = _mm256_set1_pd(self.top as f64);
        let nan_cat = _mm256_set1_pd(self.nan_cat as f64);
        let ff = _mm_set1_epi32(0xFF);
        let wi = _mm_set1_epi32(w as i32);
        let base = _mm_set1_epi32(row_base as i32);
        let lanes = _mm_setr_epi32(0, 1, 2, 3);
        let mut idx = [0i32; 4];
        for ui in (0..n4).step_by(4) {
            // SAFETY: `ui + 4 ≤ n4 ≤ len` for the three per-column arrays.
            let (xu, yu, cells) = unsafe {
                (
                    _mm256_loadu_pd(self.xu.as_ptr().add(ui)),
                    _mm256_loadu_pd(self.yu.as_ptr().add(ui)),
                    _mm_loadu_si128(self.col_cell.as_ptr().add(ui).cast()),
                )
            };
            let px = _mm256_sub_pd(xu, vs4);
            let py = _mm256_add_pd(yu, vc4);
            let (fx, fy) = (_mm256_floor_pd(px), _mm256_floor_pd(py));
            let inb = _mm256_and_pd(
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_GE_OQ>(fx, zero),
                    _mm256_cmp_pd::<_CMP_GE_OQ>(fy, zero),
                ),
                _mm256_and_pd(
                    _mm256_cmp_pd::<_CMP_LE_OQ>(fx, wmax),
                    _mm256_cmp_pd::<_CMP_LE_OQ>(fy, hmax),
                ),
            );
            let (ax, ay) = (_mm256_sub_pd(px, fx), _mm256_sub_pd(py, fy));
            // The flat index is exact in f64; masked lanes read pixel 0.
            let flat = _mm256_and_pd(_mm256_add_pd(_mm256_mul_pd(fy, wf), fx), inb);
            let fi = _mm256_cvttpd_epi32(flat);
            // SAFETY: in-image taps have flat index ≤ W·H − W − 2, so both four-byte loads end
            // at most at W·H + 1 < W·H + PAD; masked lanes load at 0 and W.
            let (upper, lower) = unsafe {
                (
                    _mm_i32gather_epi32::<1>(ptr, fi),
                    _mm_i32gather_epi32::<1>(ptr, _mm_add_epi32(fi, wi)),
                )
            };
            let byte = |v: __m128i| _mm256_cvtepi32_pd(_mm_and_si128(v, ff));
            let (q0, q1) = (byte(upper), byte(_mm_srli_epi32::<8>(upper)));
            let (q2, q3) = (byte(lower), byte(_mm_srli_epi32::<8>(lower)));
            let omx = _mm256_sub_pd(one, ax);
            let t = _mm256_add_pd(_mm256_mul_pd(q0, omx), _mm256_mul_pd(q1, ax));
            let b = _mm256_add_pd(_mm256_mul_pd(q2, omx), _mm256_mul_pd(q3, ax));
            let val = _mm256_add_pd(
                _mm256_add_pd(
                    _mm256_mul_pd(t, _mm256_sub_pd(one, ay)),
                    _mm256_mul_pd(b, ay),
                ),
                offset,
            );
            let val = _mm256_blendv_pd(outside, val, inb);
            let t2 = _mm256_mul_pd(two, val);
            let k = _mm256_floor_pd(t2);
            let frac = _mm256_and_pd(_mm256_cmp_pd::<_CMP_NEQ_OQ>(k, t2), one);
            let k = _mm256_min_pd(_mm256_max_pd(k, zero), top);
            let cat = _mm256_add_pd(_mm256_mul_pd(two, k), frac);
            let cat = _mm256_blendv_pd(cat, nan_cat, _mm256_cmp_pd::<_CMP_UNORD_Q>(val, val));
            let at = _mm_add_epi32(_mm_add_epi32(base, cells), _mm256_cvttpd_epi32(cat));
            let at = _mm_add_epi32(_mm_slli_epi32::<2>(at), lanes);
            // SAFETY: `idx` holds four i32.
            unsafe { _mm_storeu_si128(idx.as_mut_ptr().cast(), at) };
            for &i in &idx {
                counts[i as usize] += 1;
            }
        }
        n4
    }

    /// Eight columns at a time; returns how many columns it did (a multiple of eight).
    ///
    /// Same arithmetic as [`Self::row_scalar`]: for an in-image tap `px ≥ 0`, so truncation
    /// is the floor, and `⌊px⌋ ≤ W − 2 ⇔ px < W − 1`. Sample values are never negative, so
    /// the truncation of `2v` is its floor as well.
    ///
    /// # Safety
    /// The CPU must support AVX-512 F and VL. Gathers are masked to in-image lanes, whose
    /// four-byte loads start at flat indices in `[0, W·H − 2]`, within the padded map.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512vl")]
    unsafe fn row_avx512(&self, vs: f64, vc: f64, row_base: u32, counts: &mut [u32]) -> usize {
        use std::arch::x86_64::*;
        const _: () = assert!(LANES == 4);
        let n8 = self.xu.len() / 8 * 8;
        let (w, values) = (self.map.width, &self.map.values);
        let ptr = values.as_ptr().cast::<i32>();
        let zero = _mm512_setzero_pd();
        let one = _mm512_set1_pd(1.0);
        let two = _mm512_set1_pd(2.0);
        let wlim = _mm512_set1_pd(w as f64 - 1.0);
        let hlim = _mm512_set1_pd(self.map.height as f64 - 1.0);
        let (vs8, vc8) = (_mm512_set1_pd(vs), _mm512_set1_pd(vc));
        let offset = _mm512_set1_pd(self.offset);
        let top = _mm256_set1_epi32(self.top as i32);
        let outside_cat = _mm256_set1_epi32(category(self.outside, self.nan_cat, self.top) as i32);
        let ff = _mm256_set1_epi32(0xFF);
        let one_i = _mm256_set1_epi32(1);
        let wi = _mm256_set1_epi32(w as i32);
        let base = _mm256_set1_epi32(row_base as i32);
        let lanes = _mm256_setr_epi32(0, 1, 2, 3, 0, 1, 2, 3);
        let mut idx = [0i32; 8];
        for ui in (0..n8).step_by(8) {
            // SAFETY: `ui + 8 ≤ n8 ≤ len` for the three per-column arrays.
            let (xu, yu, cells) = unsafe {
                (
                    _mm512_loadu_pd(self.xu.as_ptr().add(ui)),
                    _mm512_loadu_pd(self.yu.as_ptr().add(ui)),
                    _mm256_loadu_si256(self.col_cell.as_ptr().add(ui).cast()),
                )
            };
            let px = _mm512_sub_pd(xu, vs8);
            let py = _mm512_add_pd(yu, vc8);
            let inb = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(px, zero)
                & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(py, zero)
                & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(px, wlim)
                & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(py, hlim);
            let (fx, fy) = (_mm512_cvttpd_epi32(px), _mm512_cvttpd_epi32(py));
            let ax = _mm512_sub_pd(px, _mm512_cvtepi32_pd(fx));
            let ay = _mm512_sub_pd(py, _mm512_cvtepi32_pd(fy));
            let flat = _mm256_add_epi32(_mm256_mullo_epi32(fy, wi), fx);
            let none = _mm256_setzero_si256();
            // SAFETY: only in-image lanes load (the mask), inside the padded map.
            let (upper, lower) = unsafe {
                (
                    _mm256_mmask_i32gather_epi32::<1>(none, inb, flat, ptr),
                    _mm256_mmask_i32gather_epi32::<1>(none, inb, _mm256_add_epi32(flat, wi), ptr),
                )
            };
            let byte = |v: __m256i| _mm512_cvtepi32_pd(_mm256_and_si256(v, ff));
            let (q0, q1) = (byte(upper), byte(_mm256_srli_epi32::<8>(upper)));
            let (q2, q3) = (byte(lower), byte(_mm256_srli_epi32::<8>(lower)));
            let omx = _mm512_sub_pd(one, ax);
            let t = _mm512_add_pd(_mm512_mul_pd(q0, omx), _mm512_mul_pd(q1, ax));
            let b = _mm512_add_pd(_mm512_mul_pd(q2, omx), _mm512_mul_pd(q3, ax));
            let val = _mm512_add_pd(
                _mm512_add_pd(
                    _mm512_mul_pd(t, _mm512_sub_pd(one, ay)),
                    _mm512_mul_pd(b, ay),
                ),
                offset,
            );
            let t2 = _mm512_mul_pd(two, val);
            let k = _mm512_cvttpd_epi32(t2);
            let frac = _mm512_cmp_pd_mask::<_CMP_NEQ_OQ>(_mm512_cvtepi32_pd(k), t2);
            let k2 = _mm256_slli_epi32::<1>(_mm256_min_epi32(k, top));
            let cat = _mm256_mask_add_epi32(k2, frac, k2, one_i);
            let cat = _mm256_mask_blend_epi32(inb, outside_cat, cat);
            let at = _mm256_add_epi32(_mm256_add_epi32(base, cells), cat);
            let at = _mm256_add_epi32(_mm256_slli_epi32::<2>(at), lanes);
            // SAFETY: `idx` holds eight i32.
            unsafe { _mm256_storeu_si256(idx.as_mut_ptr().cast(), at) };
            for &i in &idx {
                counts[i as usize] += 1;
            }
        }
        n8
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The vector path (where the CPU has it) counts exactly what the scalar path counts,
    /// including rows that leave the image.
    #[test]
    fn vector_rows_equal_scalar_rows() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (w, h, nbin) = (41, 37, 6);
        let mim: Vec<u8> = (0..w * h)
            .map(|_| rng.random_range(0..nbin as u8))
            .collect();
        let map = IndexMap::new(&mim, w, h);
        let ncat = categories(nbin);
        let side = 23;
        let col_cell: Vec<u32> = (0..side).map(|u| ((u / 4) * ncat) as u32).collect();
        for (outside, offset) in [(0.0, 0.0), (f64::NAN, 1.0)] {
            for trial in 0..60 {
                // The first trials put whole-pixel samples on the image's last rows and columns.
                let (x, y, (s, c)) = if trial < 10 {
                    let centre = [(0.0, 0.0), (40.0, 36.0), (29.0, 25.0), (30.0, 26.0)][trial % 4];
                    (
                        centre.0,
                        centre.1,
                        if trial < 4 { (0.0, 1.0) } else { (1.0, 0.0) },
                    )
                } else {
                    let (x, y) = (rng.random_range(-5.0..45.0), rng.random_range(-5.0..40.0));
                    (
                        x,
                        y,
                        rng.random_range(0.0f64..std::f64::consts::TAU).sin_cos(),
                    )
                };
                let xu: Vec<f64> = (0..side).map(|u| x + (u as f64 - 11.0) * c).collect();
                let yu: Vec<f64> = (0..side).map(|u| y + (u as f64 - 11.0) * s).collect();
                let k = RowKernel {
                    map: &map,
                    xu: &xu,
                    yu: &yu,
                    col_cell: &col_cell,
                    outside,
                    offset,
                    nan_cat: ncat - 1,
                    top: 2 * nbin as i64,
                };
                let len = 6 * ncat * LANES;
                let (mut fast, mut plain) = (vec![0u32; len], vec![0u32; len]);
                let mut avx2 = vec![0u32; len];
                for v in -11..=11 {
                    let (vs, vc) = (v as f64 * s, v as f64 * c);
                    k.count_row(vs, vc, 0, &mut fast);
                    k.row_scalar(0, vs, vc, 0, &mut plain);
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: AVX2 is present.
                        let done = unsafe { k.row_avx2(vs, vc, 0, &mut avx2) };
                        k.row_scalar(done, vs, vc, 0, &mut avx2);
                    } else {
                        k.row_scalar(0, vs, vc, 0, &mut avx2);
                    }
                }
                assert_eq!(fast, plain);
                assert_eq!(avx2, plain);
                assert_eq!(plain.iter().sum::<u32>() as usize, side * side);
            }
        }
    }
}
