//! Row kernels of the last-dimension layer norm, written so that they vectorise: the row
//! reductions keep several partial sums (lanes) instead of one sequential chain, and on x86-64
//! the loops are compiled a second time for AVX2 + FMA and chosen at run time (the crate
//! itself targets baseline x86-64, whose SSE2 is four lanes wide).

/// Partial sums per reduction.
const LANES: usize = 8;

/// Mean and `1/√(var + eps)` of one row, accumulated in f64 lanes.
#[inline(always)]
fn row_stats(x: &[f32], eps: f64) -> (f32, f32) {
    let n = x.len().max(1) as f64;
    let lanes_sum = |f: &dyn Fn(f32) -> f64| {
        let mut acc = [0f64; LANES];
        let mut chunks = x.chunks_exact(LANES);
        for ch in &mut chunks {
            for (a, &v) in acc.iter_mut().zip(ch) {
                *a += f(v);
            }
        }
        acc.iter().sum::<f64>() + chunks.remainder().iter().map(|&v| f(v)).sum::<f64>()
    };
    let mean = lanes_sum(&|v| v as f64) / n;
    let var = lanes_sum(&|v| {
        let d = v as f64 - mean;
        d * d
    }) / n;
    (mean as f32, (1.0 / (var + eps).sqrt()) as f32)
}

/// Backward of rows `xc` (`rows × c`) for the gradient `gc`: writes `dxc` and adds the rows'
/// weight and bias gradients to `dw`, `db`.
#[inline(always)]
fn backward_body(
    (xc, gc, w): (&[f32], &[f32], &[f32]),
    dxc: &mut [f32],
    (dw, db): (&mut [f32], &mut [f32]),
    eps: f64,
) {
    let c = w.len();
    for ((dxr, xr), gr) in dxc.chunks_mut(c).zip(xc.chunks(c)).zip(gc.chunks(c)) {
        let (mean, inv) = row_stats(xr, eps);
        let (mut s1, mut s2) = ([0f32; LANES], [0f32; LANES]);
        let (mut t1, mut t2) = (0f32, 0f32);
        let split = c - c % LANES;
        for ((xs, gs), ws) in xr[..split]
            .chunks_exact(LANES)
            .zip(gr[..split].chunks_exact(LANES))
            .zip(w[..split].chunks_exact(LANES))
        {
            for l in 0..LANES {
                let gw = gs[l] * ws[l];
                s1[l] += gw;
                s2[l] += gw * ((xs[l] - mean) * inv);
            }
        }
        for j in split..c {
            let gw = gr[j] * w[j];
            t1 += gw;
            t2 += gw * ((xr[j] - mean) * inv);
        }
        let a1 = (s1.iter().sum::<f32>() + t1) / c as f32;
        let a2 = (s2.iter().sum::<f32>() + t2) / c as f32;
        for j in 0..c {
            let xhat = (xr[j] - mean) * inv;
            dxr[j] = inv * (gr[j] * w[j] - a1 - xhat * a2);
            dw[j] += gr[j] * xhat;
            db[j] += gr[j];
        }
    }
}

/// Forward of rows: `y = LayerNorm(y)·w + b`, plus `res` when given.
#[inline(always)]
fn forward_body(yc: &mut [f32], res: Option<&[f32]>, (w, b): (&[f32], &[f32]), eps: f64) {
    let c = w.len();
    for (r, yr) in yc.chunks_mut(c).enumerate() {
        let (mean, inv) = row_stats(yr, eps);
        for ((v, &wj), &bj) in yr.iter_mut().zip(w).zip(b) {
            *v = (*v - mean) * inv * wj + bj;
        }
        if let Some(res) = res {
            let rr = &res[r * c..(r + 1) * c];
            yr.iter_mut().zip(rr).for_each(|(o, &v)| *o += v);
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn backward_avx2(
    inputs: (&[f32], &[f32], &[f32]),
    dxc: &mut [f32],
    grads: (&mut [f32], &mut [f32]),
    eps: f64,
) {
    backward_body(inputs, dxc, grads, eps)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn forward_avx2(yc: &mut [f32], res: Option<&[f32]>, wb: (&[f32], &[f32]), eps: f64) {
    forward_body(yc, res, wb, eps)
}

#[cfg(target_arch = "x86_64")]
fn has_avx2() -> bool {
    crate::simd::avx2_fma()
}

/// See [`backward_body`]; `dw`, `db` have `w.len()` values.
pub fn backward_rows(
    inputs: (&[f32], &[f32], &[f32]),
    dxc: &mut [f32],
    grads: (&mut [f32], &mut [f32]),
    eps: f64,
) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU has the features the function is compiled for.
        return unsafe { backward_avx2(inputs, dxc, grads, eps) };
    }
    backward_body(inputs, dxc, grads, eps)
}

/// See [`forward_body`]; `res`, when given, has `yc.len()` values.
pub fn forward_rows(yc: &mut [f32], res: Option<&[f32]>, wb: (&[f32], &[f32]), eps: f64) {
    #[cfg(target_arch = "x86_64")]
    if has_avx2() {
        // SAFETY: the CPU has the features the function is compiled for.
        return unsafe { forward_avx2(yc, res, wb, eps) };
    }
    forward_body(yc, res, wb, eps)
}
