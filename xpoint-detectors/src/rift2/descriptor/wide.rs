//! The AVX-512 rows of the RIFT2 descriptor sampler (Li et al.): the samples of one patch
//! row, eight at a time per descriptor cell column, counted in byte counters held in
//! registers rather than by increments in memory.
//!
//! Shapes: counts are `cells × WIDE` u64 (one slot per category), see `Counts`.

#[cfg(target_arch = "x86_64")]
use super::sampler::{category, RowKernel};

/// Category slots per cell of the AVX-512 counts (at most this many categories).
pub(super) const WIDE: usize = 32;

/// A run of patch columns in one descriptor cell column.
#[derive(Clone, Copy, Debug)]
pub(super) struct Segment {
    pub start: usize,
    pub end: usize,
    /// `cell column · categories`, as in `col_cell`.
    pub col_off: u32,
}

/// The segments of a row, from the per-column cell offsets.
pub(super) fn segments(col_cell: &[u32]) -> Vec<Segment> {
    let mut out: Vec<Segment> = Vec::new();
    for (u, &off) in col_cell.iter().enumerate() {
        match out.last_mut() {
            Some(s) if s.col_off == off => s.end = u + 1,
            _ => out.push(Segment {
                start: u,
                end: u + 1,
                col_off: off,
            }),
        }
    }
    out
}

/// Whether the AVX-512 counters serve this layout: every category has a slot, and no byte
/// counter (one sample per eight columns of a segment) can overflow. The rows also need map
/// values below 8 (checked per map).
pub(super) fn wide_fits(ncat: usize, segments: &[Segment]) -> bool {
    ncat <= WIDE && segments.iter().all(|s| s.end - s.start <= 8 * 255)
}

#[cfg(target_arch = "x86_64")]
impl RowKernel<'_> {
    /// The whole row, eight columns of one cell column at a time, counted without memory
    /// increments: each sample's category byte is compared with every category at once (a
    /// 64-byte vector holds eight categories × eight samples), the matches are added to byte
    /// counters, and a sum of absolute differences turns them into per-category counts at the
    /// end of each cell column. Neighbouring samples mostly share a counter, and increments in
    /// memory would each wait for the previous one.
    ///
    /// Same arithmetic as [`Self::row_scalar`]: `0 ≤ ⌊px⌋ ≤ W − 2 ⇔ 0 ≤ px < W − 1`, and
    /// sample values are never negative, so the truncation of `2v` is its floor.
    ///
    /// # Safety
    /// [`Self::uses_wide`] must hold (AVX-512 F, VL and BW, a layout that passes
    /// [`wide_fits`], map values below 8); `wide` is sliced with bounds checks. Gathers
    /// are masked to in-image lanes, whose four-byte loads start at flat indices in
    /// `[0, W·H − 2]`, within the padded map; column loads are masked to the segment.
    #[target_feature(enable = "avx512f,avx512vl,avx512bw")]
    pub(super) unsafe fn row_avx512(&self, vs: f64, vc: f64, row_base: u32, wide: &mut [u64]) {
        use std::arch::x86_64::*;
        // Byte `p` of `MATCH[q]` is category `8q + p / 8`: against eight sample categories
        // repeated eight times, bit `p` of the comparison says whether sample `p % 8` is it.
        const MATCH: [[u8; 64]; 4] = {
            let mut m = [[0u8; 64]; 4];
            let mut q = 0;
            while q < 4 {
                let mut p = 0;
                while p < 64 {
                    m[q][p] = (8 * q + p / 8) as u8;
                    p += 1;
                }
                q += 1;
            }
            m
        };
        let (w, values) = (self.map.width, &self.map.values);
        let ptr = values.as_ptr().cast::<i32>();
        let ncat = self.nan_cat as u32 + 1;
        let zero = _mm512_setzero_pd();
        let one = _mm512_set1_pd(1.0);
        let two = _mm512_set1_pd(2.0);
        let wlim = _mm512_set1_pd(w as f64 - 1.0);
        let hlim = _mm512_set1_pd(self.map.height as f64 - 1.0);
        let (vs8, vc8) = (_mm512_set1_pd(vs), _mm512_set1_pd(vc));
        let offset = _mm512_set1_pd(self.offset);
        let top = _mm256_set1_epi32(self.top as i32);
        let outside_cat = _mm256_set1_epi32(category(self.outside, self.nan_cat, self.top) as i32);
        // Lanes past the segment's end get a category that matches nothing.
        let no_cat = _mm256_set1_epi32(0xFF);
        let values_f = _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let one_i = _mm256_set1_epi32(1);
        let wi = _mm256_set1_epi32(w as i32);
        let wf = _mm512_set1_pd(w as f64);
        let none = _mm256_setzero_si256();
        let ones8 = _mm512_set1_epi8(1);
        let zero8 = _mm512_setzero_si512();
        // SAFETY: each table row holds 64 bytes.
        let cats: [__m512i; 4] =
            std::array::from_fn(|q| unsafe { _mm512_loadu_si512(MATCH[q].as_ptr().cast()) });
        for seg in self.segments {
            let mut acc = [zero8; 4];
            for u in (seg.start..seg.end).step_by(8) {
                let valid = (0xFFu32 >> (8 - (seg.end - u).min(8))) as __mmask8;
                // SAFETY: the masked loads read only columns `u..seg.end` of the arrays.
                let (xu, yu) = unsafe {
                    (
                        _mm512_maskz_loadu_pd(valid, self.xu.as_ptr().add(u)),
                        _mm512_maskz_loadu_pd(valid, self.yu.as_ptr().add(u)),
                    )
                };
                let px = _mm512_sub_pd(xu, vs8);
                let py = _mm512_add_pd(yu, vc8);
                let inb = _mm512_mask_cmp_pd_mask::<_CMP_GE_OQ>(valid, px, zero)
                    & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(py, zero)
                    & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(px, wlim)
                    & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(py, hlim);
                const FLOOR: i32 = _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC;
                let fx = _mm512_roundscale_pd::<FLOOR>(px);
                let fy = _mm512_roundscale_pd::<FLOOR>(py);
                let (ax, ay) = (_mm512_sub_pd(px, fx), _mm512_sub_pd(py, fy));
                // `fy · W + fx` is a whole number below 2^31, exact with one rounding.
                let flat = _mm512_cvttpd_epi32(_mm512_fmadd_pd(fy, wf, fx));
                // SAFETY: only in-image lanes load (the mask), inside the padded map.
                let (upper, lower) = unsafe {
                    (
                        _mm256_mmask_i32gather_epi32::<1>(none, inb, flat, ptr),
                        _mm256_mmask_i32gather_epi32::<1>(
                            none,
                            inb,
                            _mm256_add_epi32(flat, wi),
                            ptr,
                        ),
                    )
                };
                // Map values are below 8 (see `uses_wide`), and a permute reads only the low
                // three bits of each index: one permute turns a tap byte into its f64.
                let bytes01 = |v: __m256i| {
                    let q = _mm512_cvtepu32_epi64(v);
                    (
                        _mm512_permutexvar_pd(q, values_f),
                        _mm512_permutexvar_pd(_mm512_srli_epi64::<8>(q), values_f),
                    )
                };
                let (q0, q1) = bytes01(upper);
                let (q2, q3) = bytes01(lower);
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
                let cat = _mm256_mask_blend_epi32(valid, no_cat, cat);
                let eight = _mm512_broadcastq_epi64(_mm256_cvtepi32_epi8(cat));
                for (a, &c) in acc.iter_mut().zip(&cats) {
                    *a = _mm512_mask_add_epi8(*a, _mm512_cmpeq_epi8_mask(eight, c), *a, ones8);
                }
            }
            // A byte counter sees one sample per eight columns of the segment (see
            // `wide_fits`).
            let cell = ((row_base + seg.col_off) / ncat) as usize;
            let out = &mut wide[cell * WIDE..(cell + 1) * WIDE];
            for (q, a) in acc.iter().enumerate() {
                // SAFETY: `out` holds `WIDE = 4 · 8` u64, so lanes `8q..8q + 8` are inside.
                unsafe {
                    let at = out.as_mut_ptr().add(8 * q).cast::<__m512i>();
                    let sum = _mm512_sad_epu8(*a, zero8);
                    _mm512_storeu_si512(at, _mm512_add_epi64(_mm512_loadu_si512(at), sum));
                }
            }
        }
    }
}
