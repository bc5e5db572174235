//! Row-major single-precision GEMM `C = op(A)·op(B)` (or `C += …`) for the row kernels of
//! [`crate::rows`] and the network layer's row gradients.
//!
//! With the `openblas` feature the product is OpenBLAS's `cblas_sgemm`, one single-threaded
//! call per block of rows of `C`, the blocks spread over rayon's workers: OpenBLAS's own
//! thread pool would compete with rayon's for the cores. On two AVX2 cores its kernels ran the
//! Swin layer shapes 1.3–1.8× faster than the `gemm` crate, which is the fallback: without
//! the feature, and at run time when the OpenBLAS found is a single-threaded build (Debian's
//! `libopenblas0-serial`), whose calls share unlocked buffers and so must not overlap.

use crate::{Error, Result};

/// A row-major matrix operand: `data` with leading dimension `ld`, read transposed when
/// `trans` (then `data` holds `op(X)ᵀ`).
#[derive(Clone, Copy, Debug)]
pub struct Operand<'a> {
    pub data: &'a [f32],
    pub ld: usize,
    pub trans: bool,
}

impl Operand<'_> {
    /// Whether `op(X)` of `rows × cols` lies inside `data`.
    fn fits(&self, rows: usize, cols: usize) -> bool {
        let (r, c) = if self.trans {
            (cols, rows)
        } else {
            (rows, cols)
        };
        r == 0 || c == 0 || (self.ld >= c && (r - 1) * self.ld + c <= self.data.len())
    }
}

/// `C (m×n, row-major, tight) = op(A)·op(B)`, or `C += op(A)·op(B)` when `accumulate`;
/// `op(A)` is `m×k`, `op(B)` `k×n`.
pub fn sgemm(
    (m, n, k): (usize, usize, usize),
    a: Operand<'_>,
    b: Operand<'_>,
    c: &mut [f32],
    accumulate: bool,
) -> Result<()> {
    if !a.fits(m, k) || !b.fits(k, n) || c.len() != m * n {
        return Err(Error::SizeMismatch {
            what: format!(
                "gemm {m}×{n}×{k}: operands of {} (ld {}) and {} (ld {}), output of {}",
                a.data.len(),
                a.ld,
                b.data.len(),
                b.ld,
                c.len()
            ),
        });
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    if k == 0 {
        if !accumulate {
            c.fill(0.0);
        }
        return Ok(());
    }
    // SAFETY: `c` holds the m × n values the product writes.
    unsafe { product((m, n, k), a, b, c.as_mut_ptr(), accumulate) };
    Ok(())
}

/// `op(A)·op(B)` (`m×n`, row-major, tight) into a new vector, without filling it first: a
/// product with β = 0 writes every element of C and reads none, and the zero fill of
/// `vec![0.0; m·n]` was a pass over the whole output for nothing.
pub fn sgemm_new(
    (m, n, k): (usize, usize, usize),
    a: Operand<'_>,
    b: Operand<'_>,
) -> Result<Vec<f32>> {
    let mut out = Vec::with_capacity(m * n);
    if k == 0 || !a.fits(m, k) || !b.fits(k, n) {
        // Zeros for an empty sum; the size error comes from `sgemm`.
        out.resize(m * n, 0.0);
        sgemm((m, n, k), a, b, &mut out, false)?;
        return Ok(out);
    }
    if m > 0 && n > 0 {
        // SAFETY: the spare capacity holds m × n values, the operands fit (checked above) and
        // the product writes all of C (β = 0) before `set_len` exposes it.
        unsafe {
            product(
                (m, n, k),
                a,
                b,
                out.spare_capacity_mut().as_mut_ptr().cast::<f32>(),
                false,
            );
            out.set_len(m * n);
        }
    }
    Ok(out)
}

/// # Safety
/// `c` points to `m × n` writable values (read too when `accumulate`), and both operands
/// fit their dimensions (`Operand::fits`).
unsafe fn product(
    shape: (usize, usize, usize),
    a: Operand<'_>,
    b: Operand<'_>,
    c: *mut f32,
    accumulate: bool,
) {
    #[cfg(feature = "openblas")]
    if openblas::reentrant() {
        // SAFETY: as this function's.
        return unsafe { openblas::sgemm(shape, a, b, c, accumulate) };
    }
    // SAFETY: as this function's.
    unsafe { gemm_crate::sgemm(shape, a, b, c, accumulate) }
}

#[cfg(feature = "openblas")]
mod openblas {
    use std::os::raw::c_int;
    use std::sync::OnceLock;

    use rayon::prelude::*;

    use super::Operand;

    const ROW_MAJOR: c_int = 101;
    const NO_TRANS: c_int = 111;
    const TRANS: c_int = 112;

    #[link(name = "openblas")]
    extern "C" {
        fn cblas_sgemm(
            order: c_int,
            trans_a: c_int,
            trans_b: c_int,
            m: c_int,
            n: c_int,
            k: c_int,
            alpha: f32,
            a: *const f32,
            lda: c_int,
            b: *const f32,
            ldb: c_int,
            beta: f32,
            c: *mut f32,
            ldc: c_int,
        );
        fn openblas_set_num_threads(n: c_int);
        fn openblas_get_parallel() -> c_int;
    }

    static SETUP: OnceLock<bool> = OnceLock::new();

    /// Whether the library may be entered from several threads at once: its threaded builds
    /// (pthreads or OpenMP) lock their buffer pool, the single-threaded build does not. The
    /// first call also turns OpenBLAS's own threads off, rayon's workers splitting the work.
    pub(super) fn reentrant() -> bool {
        *SETUP.get_or_init(|| {
            // SAFETY: documented OpenBLAS entry points, taking and returning plain integers.
            unsafe {
                openblas_set_num_threads(1);
                openblas_get_parallel() != 0
            }
        })
    }

    /// Multiply-adds below which one call does the whole product.
    const SPLIT_WORK: usize = 1 << 18;

    /// # Safety
    /// As [`super::product`]'s; [`reentrant`] has returned true.
    pub(super) unsafe fn sgemm(
        (m, n, k): (usize, usize, usize),
        a: Operand<'_>,
        b: Operand<'_>,
        c: *mut f32,
        accumulate: bool,
    ) {
        let out = Out(c);
        // The product of rows r0..r0+mr and columns c0..c0+nc of C.
        let block = |r0: usize, mr: usize, c0: usize, nc: usize| {
            // Rows r0.. of op(A) (rows of A, or columns of the stored Aᵀ) and columns c0.. of
            // op(B) (columns of B, or rows of the stored Bᵀ).
            let a_at = if a.trans { r0 } else { r0 * a.ld };
            let b_at = if b.trans { c0 * b.ld } else { c0 };
            // SAFETY: the caller checked both operands against their slices and that C holds
            // m × n values; the blocks of the tasks below are disjoint, so no two calls write
            // the same element, and `c` outlives them (the tasks end before this returns).
            unsafe {
                cblas_sgemm(
                    ROW_MAJOR,
                    if a.trans { TRANS } else { NO_TRANS },
                    if b.trans { TRANS } else { NO_TRANS },
                    mr as c_int,
                    nc as c_int,
                    k as c_int,
                    1.0,
                    a.data.as_ptr().add(a_at),
                    a.ld as c_int,
                    b.data.as_ptr().add(b_at),
                    b.ld as c_int,
                    if accumulate { 1.0 } else { 0.0 },
                    out.at(r0 * n + c0),
                    n as c_int,
                );
            }
        };
        if m * n * k < SPLIT_WORK {
            return block(0, m, 0, n);
        }
        // Split the longer side of C: each task packs all of the operand along the other side,
        // so that operand should be the smaller one.
        let rows = m >= n;
        let len = if rows { m } else { n };
        let tasks = rayon::current_num_threads().clamp(1, len.div_ceil(8));
        let step = len.div_ceil(tasks);
        (0..tasks).into_par_iter().for_each(|t| {
            let (s0, s1) = (t * step, ((t + 1) * step).min(len));
            if s0 < s1 {
                if rows {
                    block(s0, s1 - s0, 0, n)
                } else {
                    block(0, m, s0, s1 - s0)
                }
            }
        });
    }

    /// C's data, shared by tasks that write disjoint blocks of it.
    struct Out(*mut f32);

    // SAFETY: the tasks of one product write disjoint elements (see `sgemm`).
    unsafe impl Sync for Out {}

    impl Out {
        fn at(&self, offset: usize) -> *mut f32 {
            self.0.wrapping_add(offset)
        }
    }
}

mod gemm_crate {
    use gemm::{gemm, Parallelism};

    use super::Operand;

    /// Strides (column, row) of `op(X)`.
    fn strides(x: &Operand<'_>) -> (isize, isize) {
        if x.trans {
            (x.ld as isize, 1)
        } else {
            (1, x.ld as isize)
        }
    }

    /// # Safety
    /// As [`super::product`]'s.
    pub(super) unsafe fn sgemm(
        (m, n, k): (usize, usize, usize),
        a: Operand<'_>,
        b: Operand<'_>,
        c: *mut f32,
        accumulate: bool,
    ) {
        // Computed as Cᵀ = op(B)ᵀ·op(A)ᵀ: with the weight as gemm's left factor gemm packs
        // less, which measured 4–8 % faster on the Swin forwards than C = op(A)·op(B).
        let (a_cs, a_rs) = strides(&a);
        let (b_cs, b_rs) = strides(&b);
        // SAFETY: dst is the n × m transpose of C (column stride n, row stride 1), lhs op(B)ᵀ
        // and rhs op(A)ᵀ with their strides swapped; the caller checked every access. With
        // `accumulate` false gemm does not read dst.
        unsafe {
            gemm(
                n,
                m,
                k,
                c,
                n as isize,
                1,
                accumulate,
                b.data.as_ptr(),
                b_rs,
                b_cs,
                a.data.as_ptr(),
                a_rs,
                a_cs,
                1.0,
                1.0,
                false,
                false,
                false,
                Parallelism::Rayon(0),
            );
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// Every transpose combination, with and without accumulation, against a plain triple
    /// loop, at sizes that split over rows and over columns.
    #[test]
    fn products_match_the_definition() {
        for shape in [(67, 45, 91), (45, 67, 91)] {
            check_products(shape);
        }
    }

    /// An empty sum is zeros, an empty output empty, and operands that do not fit an error.
    #[test]
    fn new_products_at_the_edges() {
        let op = |data, ld| Operand {
            data,
            ld,
            trans: false,
        };
        let a = [1f32; 6];
        assert_eq!(
            sgemm_new((2, 3, 0), op(&a, 1), op(&a, 3)).unwrap(),
            [0f32; 6]
        );
        assert!(sgemm_new((0, 3, 2), op(&a, 2), op(&a, 3))
            .unwrap()
            .is_empty());
        assert!(sgemm_new((4, 3, 2), op(&a, 2), op(&a, 3)).is_err());
    }

    fn check_products((m, n, k): (usize, usize, usize)) {
        let val = |i: usize, s: usize| ((i * s) % 13) as f32 * 0.25 - 1.5;
        for (ta, tb) in [(false, false), (true, false), (false, true), (true, true)] {
            let a: Vec<f32> = (0..m * k).map(|i| val(i, 7)).collect();
            let b: Vec<f32> = (0..k * n).map(|i| val(i, 5)).collect();
            let at = |i: usize, l: usize| if ta { a[l * m + i] } else { a[i * k + l] };
            let bt = |l: usize, j: usize| if tb { b[j * k + l] } else { b[l * n + j] };
            let ops = (
                Operand {
                    data: &a,
                    ld: if ta { m } else { k },
                    trans: ta,
                },
                Operand {
                    data: &b,
                    ld: if tb { k } else { n },
                    trans: tb,
                },
            );
            for accumulate in [false, true] {
                let mut c = vec![2f32; m * n];
                sgemm((m, n, k), ops.0, ops.1, &mut c, accumulate).unwrap();
                if !accumulate {
                    // The unfilled output gives the same product.
                    assert_eq!(sgemm_new((m, n, k), ops.0, ops.1).unwrap(), c);
                }
                // The gemm crate, the fallback, whichever backend the product above took.
                let mut fallback = vec![2f32; m * n];
                // SAFETY: the operands fit (the checked product above succeeded).
                unsafe {
                    gemm_crate::sgemm((m, n, k), ops.0, ops.1, fallback.as_mut_ptr(), accumulate)
                };
                for i in 0..m {
                    for j in 0..n {
                        let want: f32 = (0..k).map(|l| at(i, l) * bt(l, j)).sum::<f32>()
                            + if accumulate { 2.0 } else { 0.0 };
                        for got in [c[i * n + j], fallback[i * n + j]] {
                            assert!(
                                (got - want).abs() < 1e-3,
                                "{ta} {tb} {accumulate} ({i}, {j})"
                            );
                        }
                    }
                }
            }
        }
    }

    /// Products run at once from many threads give what each gives alone: the row kernels call
    /// `sgemm` from rayon's workers, and a BLAS that is not safe to enter from several threads
    /// (OpenBLAS built single-threaded) hands one call's buffers to another.
    #[test]
    fn concurrent_products_match_single_ones() {
        use rayon::prelude::*;
        struct Case {
            shape: (usize, usize, usize),
            a: Vec<f32>,
            b: Vec<f32>,
        }
        // Small products (one call each, no split) so that calls start and end often.
        let shapes = [(64, 48, 96), (40, 72, 64), (96, 32, 48)];
        let cases: Vec<Case> = (0..600)
            .map(|s| {
                let (m, n, k) = shapes[s % shapes.len()];
                let val = |i: usize, f: usize| (((i + s) * f) % 23) as f32 * 0.125 - 1.25;
                Case {
                    shape: (m, n, k),
                    a: (0..m * k).map(|i| val(i, 7)).collect(),
                    b: (0..k * n).map(|i| val(i, 11)).collect(),
                }
            })
            .collect();
        let product = |case: &Case| {
            let (_, n, k) = case.shape;
            let op = |data, ld| Operand {
                data,
                ld,
                trans: false,
            };
            sgemm_new(case.shape, op(&case.a, k), op(&case.b, n)).unwrap()
        };
        let alone: Vec<Vec<f32>> = cases.iter().map(product).collect();
        for _ in 0..16 {
            let together: Vec<Vec<f32>> = cases.par_iter().map(product).collect();
            for (i, (x, y)) in alone.iter().zip(&together).enumerate() {
                let worst = x
                    .iter()
                    .zip(y)
                    .map(|(p, q)| (p - q).abs())
                    .fold(0f32, f32::max);
                assert!(worst < 1e-3, "product {i}: off by {worst}");
            }
        }
    }

    #[test]
    fn operands_that_do_not_fit_are_errors() {
        let a = [0f32; 6];
        let op = Operand {
            data: &a,
            ld: 3,
            trans: false,
        };
        let mut c = vec![0f32; 4];
        assert!(sgemm((2, 2, 3), op, op, &mut c, false).is_err());
    }
}
