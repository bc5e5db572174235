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

/// The counted category range of the AVX-512 rows: `(base, groups)` for categories
/// `base..base + 8 · groups` within the `WIDE` slots, three groups where the categories that
/// occur (`lo..=hi`) fit them.
pub(super) fn counted(lo: usize, hi: usize) -> (usize, usize) {
    if hi - lo < 24 && lo + 24 <= WIDE {
        (lo, 3)
    } else {
        (0, 4)
    }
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
    /// sample values are never negative, so the truncation of `2v` is its floor. `INSIDE`
    /// skips the image bounds test, for patches that [`Self::inside`] says lie inside.
    ///
    /// # Safety
    /// [`Self::uses_wide`] must hold (AVX-512 F, VL and BW, a layout that passes
    /// [`wide_fits`], map values below 8, so the quads are built), and `INSIDE` only with
    /// [`Self::inside`]; `wide` is sliced with bounds checks. Gathers are masked to in-image
    /// lanes, whose four-byte loads start at quads `[0, W·H − W − 2]`, within the padded
    /// quads; column loads are masked to the segment.
    #[target_feature(enable = "avx512f,avx512vl,avx512bw")]
    pub(super) unsafe fn row_avx512<const INSIDE: bool, const GROUPS: usize>(
        &self,
        base: usize,
        vs: f64,
        vc: f64,
        row_base: u32,
        wide: &mut [u64],
    ) {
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
        // Adding 2^52 to a whole number below 2^52 leaves it in the low mantissa bits.
        const MAGIC: f64 = 4_503_599_627_370_496.0;
        let w = self.map.width;
        let qptr = self.map.quads.as_ptr().cast::<i32>();
        let ncat = self.nan_cat as u32 + 1;
        let zero = _mm512_setzero_pd();
        let one = _mm512_set1_pd(1.0);
        let two = _mm512_set1_pd(2.0);
        let wlim = _mm512_set1_pd(w as f64 - 1.0);
        let hlim = _mm512_set1_pd(self.map.height as f64 - 1.0);
        let (vs8, vc8) = (_mm512_set1_pd(vs), _mm512_set1_pd(vc));
        let offset2 = _mm512_set1_pd(2.0 * self.offset);
        // Counted categories are `base..base + 8 · GROUPS`, as bytes from zero.
        let magic = _mm512_set1_pd(MAGIC - base as f64);
        let outside_cat = category(self.outside, self.nan_cat, self.top) as f64;
        let outside = _mm512_set1_pd(MAGIC + outside_cat - base as f64);
        // Lanes past the segment's end get a category that matches nothing.
        let no_cat = _mm512_set1_pd(MAGIC + 255.0);
        let values_f = _mm512_setr_pd(0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0);
        let wf = _mm512_set1_pd(w as f64);
        let none = _mm256_setzero_si256();
        let zero8 = _mm512_setzero_si512();
        let ones8 = _mm512_set1_epi8(1);
        // SAFETY: each table row holds 64 bytes.
        let cats: [__m512i; GROUPS] =
            std::array::from_fn(|q| unsafe { _mm512_loadu_si512(MATCH[q].as_ptr().cast()) });
        for seg in self.segments {
            let mut acc = [zero8; GROUPS];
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
                let inb = if INSIDE {
                    valid
                } else {
                    _mm512_mask_cmp_pd_mask::<_CMP_GE_OQ>(valid, px, zero)
                        & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(py, zero)
                        & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(px, wlim)
                        & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(py, hlim)
                };
                const FLOOR: i32 = _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC;
                const CEIL: i32 = _MM_FROUND_TO_POS_INF | _MM_FROUND_NO_EXC;
                let fx = _mm512_roundscale_pd::<FLOOR>(px);
                let fy = _mm512_roundscale_pd::<FLOOR>(py);
                let (ax, ay) = (_mm512_sub_pd(px, fx), _mm512_sub_pd(py, fy));
                // `fy · W + fx` is a whole number below 2^31, exact with one rounding.
                let flat = _mm512_cvttpd_epi32(_mm512_fmadd_pd(fy, wf, fx));
                // SAFETY: only in-image lanes load (the mask); their four bytes lie inside
                // the padded quads.
                let code = unsafe { _mm256_mmask_i32gather_epi32::<2>(none, inb, flat, qptr) };
                // Taps are below 8 (see `uses_wide`), and a permute reads only the low three
                // bits of each index: one shift and one permute turn a tap into its f64.
                let code = _mm512_cvtepu32_epi64(code);
                let q0 = _mm512_permutexvar_pd(code, values_f);
                let q1 = _mm512_permutexvar_pd(_mm512_srli_epi64::<3>(code), values_f);
                let q2 = _mm512_permutexvar_pd(_mm512_srli_epi64::<6>(code), values_f);
                let q3 = _mm512_permutexvar_pd(_mm512_srli_epi64::<9>(code), values_f);
                let omx = _mm512_sub_pd(one, ax);
                let t = _mm512_add_pd(_mm512_mul_pd(q0, omx), _mm512_mul_pd(q1, ax));
                let b = _mm512_add_pd(_mm512_mul_pd(q2, omx), _mm512_mul_pd(q3, ax));
                // `2v = (t · 2(1 − ay) + b · 2ay) + 2·offset`: `1 − ay` is exact, and scaling
                // by two commutes with every rounding, so this is twice the scalar `v`.
                let ay2 = _mm512_add_pd(ay, ay);
                let t2 = _mm512_add_pd(
                    _mm512_add_pd(
                        _mm512_mul_pd(t, _mm512_sub_pd(two, ay2)),
                        _mm512_mul_pd(b, ay2),
                    ),
                    offset2,
                );
                // `⌊2v⌋ + ⌈2v⌉` is `2⌊2v⌋` plus one when `2v` is not whole: the category, as
                // `⌊2v⌋ ≤ top` here (see `uses_wide`).
                let cat = _mm512_add_pd(
                    _mm512_roundscale_pd::<FLOOR>(t2),
                    _mm512_roundscale_pd::<CEIL>(t2),
                );
                let rest = _mm512_mask_blend_pd(valid, no_cat, outside);
                let cat = _mm512_mask_add_pd(rest, inb, cat, magic);
                let cat = _mm512_cvtepi64_epi8(_mm512_castpd_si512(cat));
                let eight = _mm512_broadcastq_epi64(cat);
                for (a, &c) in acc.iter_mut().zip(&cats) {
                    *a = _mm512_mask_add_epi8(*a, _mm512_cmpeq_epi8_mask(eight, c), *a, ones8);
                }
            }
            // A byte counter sees one sample per eight columns of the segment (see
            // `wide_fits`).
            let cell = ((row_base + seg.col_off) / ncat) as usize;
            let out = &mut wide[cell * WIDE + base..][..8 * GROUPS];
            for (q, a) in acc.iter().enumerate() {
                // SAFETY: `out` holds `8 · GROUPS` u64, so lanes `8q..8q + 8` are inside.
                unsafe {
                    let at = out.as_mut_ptr().add(8 * q).cast::<__m512i>();
                    let sum = _mm512_sad_epu8(*a, zero8);
                    _mm512_storeu_si512(at, _mm512_add_epi64(_mm512_loadu_si512(at), sum));
                }
            }
        }
    }
}
