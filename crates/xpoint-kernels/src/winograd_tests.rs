#![allow(clippy::unwrap_used)]
use super::*;
use crate::conv_direct::{pad_plane, Plane};

/// Nested-loop 3×3 convolution (f64 sums) of the 1-px padded input, then `f`, then an
/// optional 2×2 floor-mode max pool in which NaN wins.
fn naive(
    x: &[f32],
    k: &[f32],
    g: &Geometry,
    mode: PadMode,
    f: &dyn Fn(usize, f32) -> f32,
) -> Vec<f32> {
    let p = Plane {
        c: g.c,
        h: g.h,
        w: g.w,
        o: g.o,
        kh: 3,
        kw: 3,
        ph: 1,
        pw: 1,
    };
    let padded = pad_plane(x, &p, mode);
    let (hp, wp) = p.padded();
    let mut full = vec![0f32; g.o * g.h * g.w];
    for o in 0..g.o {
        for y in 0..g.h {
            for xx in 0..g.w {
                let mut acc = 0f64;
                for c in 0..g.c {
                    for ky in 0..3 {
                        for kx in 0..3 {
                            acc += f64::from(padded[c * hp * wp + (y + ky) * wp + xx + kx])
                                * f64::from(k[((o * g.c + c) * 3 + ky) * 3 + kx]);
                        }
                    }
                }
                full[(o * g.h + y) * g.w + xx] = f(o, acc as f32);
            }
        }
    }
    if !g.pool {
        return full;
    }
    let (ho, wo) = g.out_hw();
    let mut out = vec![0f32; g.o * ho * wo];
    for o in 0..g.o {
        for y in 0..ho {
            for xx in 0..wo {
                let mut best = f32::NEG_INFINITY;
                for (dy, dx) in [(0, 0), (0, 1), (1, 0), (1, 1)] {
                    let v = full[(o * g.h + 2 * y + dy) * g.w + 2 * xx + dx];
                    if v > best || v.is_nan() {
                        best = v;
                    }
                }
                out[(o * ho + y) * wo + xx] = best;
            }
        }
    }
    out
}

fn data(n: usize, a: usize, b: usize) -> Vec<f32> {
    (0..n)
        .map(|i| ((i * a) % b) as f32 / (b as f32 / 2.0) - 1.0)
        .collect()
}

fn run(g: &Geometry, x: &[f32], k: &[f32], mode: PadMode, epi: &Epilogue) -> Vec<f32> {
    let (ho, wo) = g.out_hw();
    let mut out = vec![f32::NAN; g.o * ho * wo];
    let u = transform_kernel(k, g.o, g.c);
    conv3x3_into(x, &u, g, mode, epi, &mut out);
    out
}

fn identity(o: usize) -> Epilogue {
    Epilogue {
        bias: vec![0.0; o],
        scale: vec![1.0; o],
        shift: vec![0.0; o],
        relu_before: false,
        relu_after: false,
    }
}

/// The epilogue one value at a time, for the nested loops (the kernel applies it to rows).
fn as_fn(e: &Epilogue) -> impl Fn(usize, f32) -> f32 + '_ {
    move |o, v| e.value(o, v)
}

#[test]
fn matches_the_nested_loops_for_paddings_sizes_and_pooling() {
    let mut epi = Epilogue {
        bias: vec![0.25, -0.5, 0.0, 1.0, -0.125],
        scale: vec![1.5, -1.0, 0.5, 2.0, 1.0],
        shift: vec![-0.25, 0.5, 0.0, 0.125, -1.0],
        relu_before: false,
        relu_after: false,
    };
    for (n, (h, w)) in [(9, 23), (8, 8), (2, 2), (7, 3), (16, 5)]
        .into_iter()
        .enumerate()
    {
        (epi.relu_before, epi.relu_after) = (n % 2 == 1, n / 2 % 2 == 1);
        let f = as_fn(&epi);
        for pool in [false, true] {
            let g = Geometry {
                c: 17,
                o: 5,
                h,
                w,
                pool,
            };
            let x = data(g.c * h * w, 37, 101);
            let k = data(g.o * g.c * 9, 53, 89);
            for mode in [PadMode::Zeros, PadMode::Reflect] {
                let want = naive(&x, &k, &g, mode, &f);
                let got = run(&g, &x, &k, mode, &epi);
                assert_eq!(got.len(), want.len());
                let d = want
                    .iter()
                    .zip(&got)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(d < 1e-4, "{h}x{w} pool {pool} {mode:?}: {d}");
            }
        }
    }
}

#[test]
fn bands_split_large_images_without_seams() {
    // Enough tile rows and channels for several bands, so band edges are exercised.
    let g = Geometry {
        c: 64,
        o: 48,
        h: 70,
        w: 61,
        pool: false,
    };
    let x = data(g.c * g.h * g.w, 31, 97);
    let k = data(g.o * g.c * 9, 29, 83);
    let epi = identity(g.o);
    let want = naive(&x, &k, &g, PadMode::Reflect, &as_fn(&epi));
    let got = run(&g, &x, &k, PadMode::Reflect, &epi);
    let d = want
        .iter()
        .zip(&got)
        .map(|(a, b)| (a - b).abs() / a.abs().max(1.0))
        .fold(0f32, f32::max);
    assert!(d < 1e-4, "{d}");
}

#[test]
fn nan_wins_the_fused_pool_and_stays_in_its_window() {
    let g = Geometry {
        c: 16,
        o: 2,
        h: 8,
        w: 8,
        pool: true,
    };
    let mut x = data(g.c * 64, 7, 13);
    x[3 * 8 + 3] = f32::NAN; // channel 0, pixel (3, 3): reaches outputs (2..=4, 2..=4)
    let k = data(g.o * g.c * 9, 5, 11);
    let got = run(&g, &x, &k, PadMode::Zeros, &identity(g.o));
    for o in 0..2 {
        for y in 0..4 {
            for xx in 0..4 {
                let nan = got[(o * 4 + y) * 4 + xx].is_nan();
                assert_eq!(
                    nan,
                    (1..=2).contains(&y) && (1..=2).contains(&xx),
                    "{o} {y} {xx}"
                );
            }
        }
    }
}

#[test]
fn fits_only_padded_3x3_kernels_with_enough_channels() {
    assert!(fits(16, 3, 3, 1, 2, 2));
    assert!(!fits(8, 3, 3, 1, 64, 64));
    assert!(!fits(32, 1, 1, 0, 64, 64));
    assert!(!fits(32, 3, 3, 0, 64, 64));
    assert!(!fits(32, 3, 3, 1, 1, 64));
}
