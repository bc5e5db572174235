//! AVX-512 rows of the rotated SURF window (Bay et al., CVIU 2008, §4.2, as OpenCV samples
//! it): eight window rows at once, one per f64 lane. Each lane runs its row's own scalar
//! arithmetic (the positions accumulate step by step in f64, the weights and the sum are the
//! same f32 operations in the same order, without fused multiply-adds), so the bytes equal
//! those of `RotatedRows::next`.
//!
//! Shapes: `out` is `lanes × win` bytes, row-major; the image is `height × width` bytes in a
//! buffer padded by [`PAD`] bytes, so that a lane's four-byte gather never leaves it.

#[cfg(target_arch = "x86_64")]
use std::arch::x86_64::*;

use super::window::GrayView;

/// Bytes after the image that the gathers may touch.
pub(crate) const PAD: usize = 4;

/// Whether the vector rows serve this image: the CPU has them, and every flat index (with
/// one more row) fits an i32.
pub(crate) fn usable(img: &GrayView<'_>) -> bool {
    img.padded.len() >= img.data.len() + PAD
        && img.width.saturating_mul(img.height + 1) < i32::MAX as usize
        && xpoint_kernels::simd::avx512_f_vl_bw()
}

/// Samples `lanes` (1..=8) rows of `win` samples starting at `(start_x[l], start_y[l])`.
///
/// # Safety
/// [`usable`] must hold for `img`, `lanes ≤ 8` and `out.len() ≥ lanes · win`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512vl")]
#[allow(clippy::too_many_arguments)]
pub(crate) unsafe fn rows(
    img: &GrayView<'_>,
    start_x: &[f64; 8],
    start_y: &[f64; 8],
    step_x: f64,
    step_y: f64,
    win: usize,
    lanes: usize,
    out: &mut [u8],
) {
    const FLOOR: i32 = _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC;
    const NEAREST: i32 = _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC;
    // Adding 1.5 · 2^23 to |v| < 2^22 leaves round-half-even(v) + 2^22 in the low bits.
    const MAGIC: f32 = 12_582_912.0;
    let width = img.width;
    let ptr = img.padded.as_ptr().cast::<i32>();
    let zero = _mm512_setzero_pd();
    let last_col = _mm512_set1_pd(width as f64 - 1.0);
    let last_row = _mm512_set1_pd(img.height as f64 - 1.0);
    let wf = _mm512_set1_pd(width as f64);
    let w32 = _mm256_set1_epi32(width as i32);
    let byte = _mm256_set1_epi32(0xFF);
    let one = _mm256_set1_ps(1.0);
    let magic = _mm256_set1_ps(MAGIC);
    let low_bits = _mm256_set1_epi32(0x007F_FFFF);
    let bias = _mm256_set1_epi32(0x0040_0000);
    let (top_level, none) = (_mm256_set1_epi32(255), _mm256_setzero_si256());
    let (sx, sy) = (_mm512_set1_pd(step_x), _mm512_set1_pd(step_y));
    // SAFETY: both arrays hold eight f64.
    let mut px = unsafe { _mm512_loadu_pd(start_x.as_ptr()) };
    let mut py = unsafe { _mm512_loadu_pd(start_y.as_ptr()) };
    let mut bytes = [0u8; 16];
    for j in 0..win {
        let fx = _mm512_roundscale_pd::<FLOOR>(px);
        let fy = _mm512_roundscale_pd::<FLOOR>(py);
        let inside = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(fx, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(fx, last_col)
            & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(fy, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(fy, last_row);
        // Whole numbers below 2^31: the product and sum are exact.
        let flat = _mm512_cvttpd_epi32(_mm512_add_pd(_mm512_mul_pd(fy, wf), fx));
        // SAFETY: only inside lanes load; their four bytes start at most at `W·H − W − 2`
        // (top) and `W·H − 2` (bottom), within the padded buffer.
        let (top, bottom) = unsafe {
            (
                _mm256_mmask_i32gather_epi32::<1>(none, inside, flat, ptr),
                _mm256_mmask_i32gather_epi32::<1>(none, inside, _mm256_add_epi32(flat, w32), ptr),
            )
        };
        let p00 = _mm256_cvtepi32_ps(_mm256_and_si256(top, byte));
        let p01 = _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32::<8>(top), byte));
        let p10 = _mm256_cvtepi32_ps(_mm256_and_si256(bottom, byte));
        let p11 = _mm256_cvtepi32_ps(_mm256_and_si256(_mm256_srli_epi32::<8>(bottom), byte));
        let a = _mm512_cvtpd_ps(_mm512_sub_pd(px, fx));
        let b = _mm512_cvtpd_ps(_mm512_sub_pd(py, fy));
        let (oa, ob) = (_mm256_sub_ps(one, a), _mm256_sub_ps(one, b));
        let val = _mm256_add_ps(
            _mm256_add_ps(
                _mm256_add_ps(
                    _mm256_mul_ps(_mm256_mul_ps(p00, oa), ob),
                    _mm256_mul_ps(_mm256_mul_ps(p01, a), ob),
                ),
                _mm256_mul_ps(_mm256_mul_ps(p10, oa), b),
            ),
            _mm256_mul_ps(_mm256_mul_ps(p11, a), b),
        );
        let rounded = _mm256_sub_epi32(
            _mm256_and_si256(_mm256_castps_si256(_mm256_add_ps(val, magic)), low_bits),
            bias,
        );
        let level = _mm256_min_epi32(_mm256_max_epi32(rounded, none), top_level);
        // Outside lanes take the nearest pixel, clamped into the image.
        let level = if inside == 0xFF {
            level
        } else {
            let nx = _mm512_min_pd(
                _mm512_max_pd(_mm512_roundscale_pd::<NEAREST>(px), zero),
                last_col,
            );
            let ny = _mm512_min_pd(
                _mm512_max_pd(_mm512_roundscale_pd::<NEAREST>(py), zero),
                last_row,
            );
            let near = _mm512_cvttpd_epi32(_mm512_add_pd(_mm512_mul_pd(ny, wf), nx));
            // SAFETY: clamped lanes index a pixel of the image (plus three padded bytes).
            let near = unsafe { _mm256_mmask_i32gather_epi32::<1>(none, !inside, near, ptr) };
            _mm256_mask_blend_epi32(inside, _mm256_and_si256(near, byte), level)
        };
        // SAFETY: the eight bytes go to a 16-byte array.
        unsafe { _mm_storeu_si128(bytes.as_mut_ptr().cast(), _mm256_cvtepi32_epi8(level)) };
        for (l, &v) in bytes.iter().take(lanes).enumerate() {
            out[l * win + j] = v;
        }
        px = _mm512_add_pd(px, sx);
        py = _mm512_add_pd(py, sy);
    }
}
