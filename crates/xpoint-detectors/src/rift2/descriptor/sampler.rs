//! Rotated-patch sampling of the RIFT2 descriptor (Li et al.): bilinear samples of the maximum
//! index map on the grid `(x + u cos t − v sin t, y + u sin t + v cos t)`, each sorted into a
//! category (see the parent module) and counted per descriptor cell.
//!
//! Shapes: the map is an [`IndexMap`]; the scalar and AVX2 rows count into
//! `cells × categories × LANES` u32, the AVX-512 rows into `cells × WIDE` u64 ([`Counts`]).
//! Every path computes exactly the same sample values (the AVX-512 rows twice them, by exact
//! scalings), so all give identical counts.

use super::index_map::IndexMap;
#[cfg(any(target_arch = "x86_64", test))]
use super::wide::counted;
#[cfg(test)]
use super::wide::{segments, wide_fits};
use super::wide::{Segment, WIDE};
use xpoint_geometry::floor_i;

/// Neighbouring samples usually share a category: counting them into separate lanes keeps the
/// increments from waiting on each other through memory.
pub(super) const LANES: usize = 4;

/// Per-keypoint sample counts, as the row kernels leave them.
#[derive(Default)]
pub(super) struct Counts {
    /// `cells × categories × LANES` (scalar and AVX2 rows).
    lanes: Vec<u32>,
    /// `cells × WIDE` (AVX-512 rows).
    wide: Vec<u64>,
}

impl Counts {
    /// Zeroed counts for `cells` cells of `ncat` categories, for the AVX-512 rows (`wide`) or
    /// the others.
    pub fn reset(&mut self, cells: usize, ncat: usize, wide: bool) {
        self.lanes.clear();
        self.wide.clear();
        if wide {
            self.wide.resize(cells * WIDE, 0);
        } else {
            self.lanes.resize(cells * ncat * LANES, 0);
        }
    }

    /// The count of every `(cell, category)`, cell-major, into `out`.
    pub fn per_cell(&self, ncat: usize, out: &mut Vec<u32>) {
        out.clear();
        if self.wide.is_empty() {
            out.extend(
                self.lanes
                    .chunks_exact(LANES)
                    .map(|l| l.iter().sum::<u32>()),
            );
        } else {
            // At most (2r + 1)² samples per cell, far below u32::MAX.
            out.extend(
                self.wide
                    .chunks_exact(WIDE)
                    .flat_map(|c| c[..ncat].iter().map(|&n| n as u32)),
            );
        }
    }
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

/// Whether every sample `(xu[u] − vs[v], yu[u] + vc[v])` has all four bilinear taps in a
/// `w × h` image (`0 ≤ px < w − 1`, `0 ≤ py < h − 1`). Rounding is monotone, so the extreme
/// columns and rows bound every rounded sample position.
pub(super) fn patch_inside(
    (xu, yu): (&[f64], &[f64]),
    (vs, vc): (&[f64], &[f64]),
    (w, h): (usize, usize),
) -> bool {
    // Infinite or NaN positions are never inside (`min` and `max` would pass NaN over).
    let range = |v: &[f64]| {
        v.iter().fold(
            (f64::INFINITY, f64::NEG_INFINITY, true),
            |(lo, hi, ok), &x| (lo.min(x), hi.max(x), ok && x.is_finite()),
        )
    };
    let [(x0, x1, fx), (y0, y1, fy), (s0, s1, fs), (c0, c1, fc)] = [xu, yu, vs, vc].map(range);
    fx && fy
        && fs
        && fc
        && x0 - s1 >= 0.0
        && x1 - s0 < w as f64 - 1.0
        && y0 + c0 >= 0.0
        && y1 + c1 < h as f64 - 1.0
}

/// Everything one patch row needs.
pub(super) struct RowKernel<'a> {
    pub map: &'a IndexMap,
    /// Per patch column `u`: `x + u cos t` and `y + u sin t`.
    pub xu: &'a [f64],
    pub yu: &'a [f64],
    /// Per patch column, `cell column · categories`.
    pub col_cell: &'a [u32],
    /// The row's runs of columns per cell column.
    pub segments: &'a [Segment],
    /// Whether the layout suits the AVX-512 counters (see [`wide_fits`]).
    pub wide: bool,
    /// Whether every sample of the patch lies in the image (see [`patch_inside`]).
    pub inside: bool,
    /// Value of out-of-image samples, and the offset added to the others.
    pub outside: f64,
    pub offset: f64,
    pub nan_cat: usize,
    pub top: i64,
}

impl RowKernel<'_> {
    /// Whether [`Self::count_rows`] counts into the AVX-512 counters (`Counts::reset` needs
    /// to know).
    pub fn uses_wide(&self) -> bool {
        #[cfg(target_arch = "x86_64")]
        // `⌊2v⌋` never exceeds `top`, so that the counters need no clamp.
        let unclamped =
            self.offset >= 0.0 && 2.0 * (f64::from(self.map.max) + self.offset) <= self.top as f64;
        if self.wide && self.map.max < 8 && unclamped && xpoint_kernels::simd::avx512_f_vl_bw() {
            return true;
        }
        false
    }

    /// Counts the rows `(vs, vc, row_base)`, each at `(−v sin t, v cos t)` with its cell row
    /// starting at `row_base`, into `counts`, first reset for `cells` cells and the path taken.
    pub fn count_rows(
        &self,
        cells: usize,
        rows: impl Iterator<Item = (f64, f64, u32)>,
        counts: &mut Counts,
    ) {
        let wide = self.uses_wide();
        counts.reset(cells, self.nan_cat + 1, wide);
        #[cfg(target_arch = "x86_64")]
        if wide {
            // Values lie in `[offset, max + offset]` (a rounded convex combination may end
            // just past the top, hence its fractional category).
            let (cat, outside) = (
                |v: f64| category(v, self.nan_cat, self.top),
                category(self.outside, self.nan_cat, self.top),
            );
            let (lo, hi) = (
                cat(self.offset),
                cat(f64::from(self.map.max) + self.offset) + 1,
            );
            let (base, groups) = counted(lo.min(outside), hi.max(outside));
            let wide = &mut counts.wide;
            for (vs, vc, row_base) in rows {
                // SAFETY: `uses_wide` holds, and `inside` picks the bounds test; the counts'
                // cells are sliced with bounds checks.
                unsafe {
                    match (self.inside, groups) {
                        (true, 3) => self.row_avx512::<true, 3>(base, vs, vc, row_base, wide),
                        (false, 3) => self.row_avx512::<false, 3>(base, vs, vc, row_base, wide),
                        (true, _) => self.row_avx512::<true, 4>(base, vs, vc, row_base, wide),
                        (false, _) => self.row_avx512::<false, 4>(base, vs, vc, row_base, wide),
                    }
                };
            }
            return;
        }
        let counts = &mut counts.lanes;
        #[cfg(target_arch = "x86_64")]
        if xpoint_kernels::simd::avx2() {
            for (vs, vc, row_base) in rows {
                // SAFETY: AVX2 is present; the kernel's loads stay inside the padded map (see
                // `row_avx2`).
                let done = unsafe { self.row_avx2(vs, vc, row_base, counts) };
                self.row_scalar(done, vs, vc, row_base, counts);
            }
            return;
        }
        for (vs, vc, row_base) in rows {
            self.row_scalar(0, vs, vc, row_base, counts);
        }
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
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// The vector path (where the CPU has it) counts exactly what the scalar path counts,
    /// including rows that leave the image.
    #[test]
    fn vector_rows_equal_scalar_rows() {
        // Six bins count three groups of categories in the AVX-512 rows, seven bins four.
        for nbin in [6, 7] {
            rows_equal_scalar_rows(nbin);
        }
    }

    fn rows_equal_scalar_rows(nbin: usize) {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let (w, h) = (41, 37);
        let mim: Vec<u8> = (0..w * h)
            .map(|_| rng.random_range(0..nbin as u8))
            .collect();
        let map = IndexMap::new(&mim, w, h);
        let ncat = categories(nbin);
        let side = 23;
        let col_cell: Vec<u32> = (0..side).map(|u| ((u / 4) * ncat) as u32).collect();
        let segs = segments(&col_cell);
        assert_eq!(segs.len(), 6);
        assert_eq!((segs[5].start, segs[5].end), (20, 23));
        let mut insides = 0;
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
                    // A third of the patches lie inside the image whatever their angle.
                    let (x, y) = if trial % 3 == 0 {
                        (rng.random_range(16.0..24.0), rng.random_range(16.0..20.0))
                    } else {
                        (rng.random_range(-5.0..45.0), rng.random_range(-5.0..40.0))
                    };
                    (
                        x,
                        y,
                        rng.random_range(0.0f64..std::f64::consts::TAU).sin_cos(),
                    )
                };
                let xu: Vec<f64> = (0..side).map(|u| x + (u as f64 - 11.0) * c).collect();
                let yu: Vec<f64> = (0..side).map(|u| y + (u as f64 - 11.0) * s).collect();
                let vs: Vec<f64> = (-11..=11).map(|v| v as f64 * s).collect();
                let vc: Vec<f64> = (-11..=11).map(|v| v as f64 * c).collect();
                let inside = patch_inside((&xu, &yu), (&vs, &vc), (w, h));
                insides += usize::from(inside);
                let k = RowKernel {
                    map: &map,
                    xu: &xu,
                    yu: &yu,
                    col_cell: &col_cell,
                    segments: &segs,
                    wide: wide_fits(ncat, &segs),
                    inside,
                    outside,
                    offset,
                    nan_cat: ncat - 1,
                    top: 2 * nbin as i64,
                };
                let tested = RowKernel { inside: false, ..k };
                let (mut fast, mut bounded, mut plain, mut avx2) = (
                    Counts::default(),
                    Counts::default(),
                    Counts::default(),
                    Counts::default(),
                );
                plain.reset(6, ncat, false);
                avx2.reset(6, ncat, false);
                let rows = || vs.iter().zip(&vc).map(|(&s, &c)| (s, c, 0));
                k.count_rows(6, rows(), &mut fast);
                tested.count_rows(6, rows(), &mut bounded);
                for (&vs, &vc) in vs.iter().zip(&vc) {
                    k.row_scalar(0, vs, vc, 0, &mut plain.lanes);
                    #[cfg(target_arch = "x86_64")]
                    if std::arch::is_x86_feature_detected!("avx2") {
                        // SAFETY: AVX2 is present.
                        let done = unsafe { k.row_avx2(vs, vc, 0, &mut avx2.lanes) };
                        k.row_scalar(done, vs, vc, 0, &mut avx2.lanes);
                    } else {
                        k.row_scalar(0, vs, vc, 0, &mut avx2.lanes);
                    }
                }
                let per_cell = |c: &Counts| {
                    let mut out = Vec::new();
                    c.per_cell(ncat, &mut out);
                    out
                };
                let want = per_cell(&plain);
                assert_eq!(per_cell(&fast), want);
                assert_eq!(per_cell(&bounded), want);
                assert_eq!(per_cell(&avx2), want);
                assert_eq!(want.iter().sum::<u32>() as usize, side * side);
            }
        }
        // Both kinds of patch were tested.
        assert!((10..110).contains(&insides), "{insides} patches inside");
    }

    #[test]
    fn counted_categories() {
        // MATLAB's layout for six bins: values 1..=6 (categories 4..=25) and NaN (26).
        assert_eq!(counted(4, 26), (4, 3));
        assert_eq!(counted(0, 23), (0, 3));
        assert_eq!(counted(4, 28), (0, 4));
        assert_eq!(counted(9, 20), (0, 4));
    }

    #[test]
    fn patches_inside_the_image() {
        let steps: Vec<f64> = (-3..=3).map(f64::from).collect();
        let zeros = vec![0.0; 7];
        // Unrotated 7 × 7 patch centred at (x, y) in a 10 × 8 image: taps need x + 3 < 9.
        let at = |x: f64, y: f64| {
            let xu: Vec<f64> = steps.iter().map(|u| x + u).collect();
            let yu = vec![y; 7];
            patch_inside((&xu, &yu), (&zeros, &steps), (10, 8))
        };
        assert!(at(3.0, 3.0));
        assert!(at(5.9, 3.9));
        assert!(!at(6.0, 3.0));
        assert!(!at(3.0, 4.0));
        assert!(!at(2.9, 3.0));
        assert!(!at(3.0, 2.9));
        assert!(!at(f64::NAN, 3.0));
    }
}
