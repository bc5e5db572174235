//! Products of small row-major matrices (tens of rows and columns) on the calling thread, as the
//! window attention of the transformer encoders runs them: `N×d · d×N` logits and `N×N · N×d`
//! outputs per window and head. A general GEMM spends most of such a call packing its operands;
//! here 4×16 register tiles read the operands in place, with FMA where the CPU has it.

use crate::{Error, Result};

/// Rows and columns of one register tile.
const MR: usize = 4;
const NR: usize = 16;

/// `dst (m×n) = lhs (m×k) · rhs (k×n)`, all row-major.
pub fn matmul_small(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    (m, n, k): (usize, usize, usize),
) -> Result<()> {
    run::<false>(dst, lhs, rhs, (m, n, k))
}

/// `dst (m×n) = lhsᵀ · rhs (k×n)` for `lhs` stored row-major as `k×m`: the product with a
/// transposed left factor without a transposed copy (the tiles read `lhs` down its rows).
pub fn matmul_small_tn(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    (m, n, k): (usize, usize, usize),
) -> Result<()> {
    run::<true>(dst, lhs, rhs, (m, n, k))
}

fn run<const TL: bool>(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    (m, n, k): (usize, usize, usize),
) -> Result<()> {
    if dst.len() != m * n || lhs.len() != m * k || rhs.len() != k * n {
        return Err(Error::SizeMismatch {
            what: format!(
                "small matmul: {m}×{k} · {k}×{n} into {} values, given {} and {}",
                dst.len(),
                lhs.len(),
                rhs.len()
            ),
        });
    }
    #[cfg(target_arch = "x86_64")]
    if crate::simd::avx2_fma() {
        // SAFETY: the CPU has the features the function is compiled for.
        unsafe { product_fma::<TL>(dst, lhs, rhs, m, n, k) };
        return Ok(());
    }
    product::<false, TL>(dst, lhs, rhs, m, n, k);
    Ok(())
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn product_fma<const TL: bool>(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    m: usize,
    n: usize,
    k: usize,
) {
    product::<true, TL>(dst, lhs, rhs, m, n, k);
}

/// Element `(i, kk)` of the left factor (`m×k`, stored transposed when `TL`).
#[inline(always)]
fn at<const TL: bool>(lhs: &[f32], i: usize, kk: usize, m: usize, k: usize) -> f32 {
    if TL {
        lhs[kk * m + i]
    } else {
        lhs[i * k + kk]
    }
}

#[inline(always)]
fn madd<const FMA: bool>(a: f32, b: f32, acc: f32) -> f32 {
    if FMA {
        a.mul_add(b, acc)
    } else {
        acc + a * b
    }
}

#[inline(always)]
fn product<const FMA: bool, const TL: bool>(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    m: usize,
    n: usize,
    k: usize,
) {
    let (mt, nt) = (m / MR * MR, n / NR * NR);
    for i0 in (0..mt).step_by(MR) {
        for j0 in (0..nt).step_by(NR) {
            let mut acc = [[0f32; NR]; MR];
            for kk in 0..k {
                let r = &rhs[kk * n + j0..kk * n + j0 + NR];
                for (ii, row) in acc.iter_mut().enumerate() {
                    let a = at::<TL>(lhs, i0 + ii, kk, m, k);
                    for (o, &b) in row.iter_mut().zip(r) {
                        *o = madd::<FMA>(a, b, *o);
                    }
                }
            }
            for (ii, row) in acc.iter().enumerate() {
                let at = (i0 + ii) * n + j0;
                dst[at..at + NR].copy_from_slice(row);
            }
        }
        // The columns past the last full tile.
        for ii in i0..i0 + MR {
            edge::<FMA, TL>(dst, lhs, rhs, (ii, nt..n), (m, n, k));
        }
    }
    for ii in mt..m {
        edge::<FMA, TL>(dst, lhs, rhs, (ii, 0..n), (m, n, k));
    }
}

/// Row `i`, columns `cols` of the product, one at a time.
#[inline(always)]
fn edge<const FMA: bool, const TL: bool>(
    dst: &mut [f32],
    lhs: &[f32],
    rhs: &[f32],
    (i, cols): (usize, std::ops::Range<usize>),
    (m, n, k): (usize, usize, usize),
) {
    for j in cols {
        let mut acc = 0f32;
        for kk in 0..k {
            acc = madd::<FMA>(at::<TL>(lhs, i, kk, m, k), rhs[kk * n + j], acc);
        }
        dst[i * n + j] = acc;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha12Rng;

    #[test]
    fn matches_the_definition_on_full_and_edge_tiles() {
        let mut rng = ChaCha12Rng::seed_from_u64(5);
        for (m, n, k) in [
            (64, 64, 32),
            (64, 32, 64),
            (49, 49, 32),
            (5, 17, 3),
            (1, 1, 1),
            (0, 4, 2),
        ] {
            let lhs: Vec<f32> = (0..m * k).map(|_| rng.random_range(-1.0..1.0)).collect();
            let rhs: Vec<f32> = (0..k * n).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut dst = vec![f32::NAN; m * n];
            matmul_small(&mut dst, &lhs, &rhs, (m, n, k)).unwrap_or_else(|e| panic!("{e}"));
            let mut generic = vec![f32::NAN; m * n];
            product::<false, false>(&mut generic, &lhs, &rhs, m, n, k);
            // The same product from the stored transpose of the left factor.
            let mut lhs_t = vec![0f32; m * k];
            for i in 0..m {
                for t in 0..k {
                    lhs_t[t * m + i] = lhs[i * k + t];
                }
            }
            let mut tn = vec![f32::NAN; m * n];
            matmul_small_tn(&mut tn, &lhs_t, &rhs, (m, n, k)).unwrap_or_else(|e| panic!("{e}"));
            let mut tn_generic = vec![f32::NAN; m * n];
            product::<false, true>(&mut tn_generic, &lhs_t, &rhs, m, n, k);
            for i in 0..m {
                for j in 0..n {
                    let want: f64 = (0..k)
                        .map(|t| f64::from(lhs[i * k + t]) * f64::from(rhs[t * n + j]))
                        .sum();
                    for got in [&dst, &generic, &tn, &tn_generic].map(|v| v[i * n + j]) {
                        assert!(
                            (f64::from(got) - want).abs() < 1e-4,
                            "{m}×{n}×{k} at {i},{j}"
                        );
                    }
                }
            }
        }
        assert!(matmul_small(&mut [0.0; 3], &[0.0; 2], &[0.0; 2], (1, 2, 2)).is_err());
        assert!(matmul_small_tn(&mut [0.0; 2], &[0.0; 3], &[0.0; 2], (1, 2, 2)).is_err());
    }
}
