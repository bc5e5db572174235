//! 3×3, stride-1, 1-px-padded convolution of few input channels as a stencil: each output row
//! is `Σ_c Σ_tap w · (shifted padded input row)`, accumulated in a row buffer and written once
//! through the epilogue. With one input channel (the networks' first layer) a GEMM would have
//! an inner dimension of 1 and stream the whole output through memory once per tap; the
//! stencil touches each output value once.
//!
//! Shapes: input `C×H×W` per image, kernel `O×C×3×3` (the PyTorch layout), output `O×H×W`.

use rayon::prelude::*;

use crate::conv_direct::{reflect, PadMode};
use crate::winograd::Epilogue;

/// Output rows per task.
const ROWS: usize = 8;

/// Whether the stencil is the better path: a padded 3×3 kernel with fewer input channels than
/// the GEMM paths need, on an image of at least 2×2.
pub fn fits(c: usize, kh: usize, kw: usize, pad: usize, h: usize, w: usize) -> bool {
    c < 16 && kh == 3 && kw == 3 && pad == 1 && h >= 2 && w >= 2
}

/// Convolves one image `x` (`C×H×W`) with `kernel` (`O×C×3×3`) into `out` (`O×H×W`), every
/// value through `epi` (vectors of length `O`).
#[allow(clippy::too_many_arguments)]
pub fn conv3x3_into(
    x: &[f32],
    kernel: &[f32],
    (c, o, h, w): (usize, usize, usize, usize),
    mode: PadMode,
    epi: &Epilogue,
    out: &mut [f32],
) {
    debug_assert_eq!(x.len(), c * h * w);
    debug_assert_eq!(kernel.len(), o * c * 9);
    debug_assert_eq!(out.len(), o * h * w);
    let wp = w + 2;
    let out_ptr = SendPtr(out.as_mut_ptr());
    (0..h.div_ceil(ROWS)).into_par_iter().for_each(|band| {
        let dst = out_ptr;
        let (y0, y1) = (band * ROWS, ((band + 1) * ROWS).min(h));
        // The band's padded input rows y0 − 1 ..= y1 of every channel.
        let n_rows = y1 - y0 + 2;
        let mut padded = vec![0f32; c * n_rows * wp];
        for ci in 0..c {
            for (r, d) in padded[ci * n_rows * wp..(ci + 1) * n_rows * wp]
                .chunks_exact_mut(wp)
                .enumerate()
            {
                padded_row(x, (c, h, w), mode, ci, y0 + r, d);
            }
        }
        for oc in 0..o {
            for y in y0..y1 {
                // SAFETY: row y of plane oc, inside `out`; other tasks write other rows.
                let acc = unsafe { std::slice::from_raw_parts_mut(dst.0.add((oc * h + y) * w), w) };
                acc.fill(0.0);
                for ci in 0..c {
                    let k = &kernel[(oc * c + ci) * 9..][..9];
                    for ky in 0..3 {
                        let row = &padded[(ci * n_rows + y - y0 + ky) * wp..][..wp];
                        for kx in 0..3 {
                            let wt = k[ky * 3 + kx];
                            for (a, &v) in acc.iter_mut().zip(&row[kx..kx + w]) {
                                *a += wt * v;
                            }
                        }
                    }
                }
                epi.apply(oc, acc);
            }
        }
    });
}

/// Padded row `r` (input row `r − 1`) of channel `ci`, `w + 2` wide, into `dst`.
fn padded_row(
    x: &[f32],
    (_, h, w): (usize, usize, usize),
    mode: PadMode,
    ci: usize,
    r: usize,
    dst: &mut [f32],
) {
    let y = r as isize - 1;
    let row = match mode {
        _ if y >= 0 && (y as usize) < h => Some(y as usize),
        PadMode::Reflect => Some(reflect(y, h)),
        PadMode::Zeros => None,
    };
    let Some(row) = row else {
        dst.fill(0.0);
        return;
    };
    let s = &x[(ci * h + row) * w..][..w];
    dst[1..=w].copy_from_slice(s);
    let (left, right) = match mode {
        PadMode::Reflect => (s[reflect(-1, w)], s[reflect(w as isize, w)]),
        PadMode::Zeros => (0.0, 0.0),
    };
    dst[0] = left;
    dst[w + 1] = right;
}

#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: tasks write disjoint output rows of one buffer.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::conv_direct::{conv_padded, crop_into, pad_plane, Plane};

    #[test]
    fn matches_the_gemm_path_with_its_epilogue() {
        for (c, o, h, w) in [(1, 32, 19, 23), (3, 5, 2, 2), (15, 4, 9, 17)] {
            let p = Plane {
                c,
                h,
                w,
                o,
                kh: 3,
                kw: 3,
                ph: 1,
                pw: 1,
            };
            let x: Vec<f32> = (0..c * h * w)
                .map(|i| ((i * 37) % 101) as f32 / 50.0 - 1.0)
                .collect();
            let k: Vec<f32> = (0..o * c * 9)
                .map(|i| ((i * 53) % 89) as f32 / 44.0 - 1.0)
                .collect();
            let epi = Epilogue {
                bias: (0..o).map(|i| i as f32 * 0.1 - 0.3).collect(),
                scale: (0..o).map(|i| 1.0 + i as f32 * 0.05).collect(),
                shift: (0..o).map(|i| 0.2 - i as f32 * 0.02).collect(),
                relu_before: true,
                relu_after: false,
            };
            for mode in [PadMode::Zeros, PadMode::Reflect] {
                let mut want = vec![0f32; o * h * w];
                let f =
                    |oc: usize, v: f32| (v + epi.bias[oc]).max(0.0) * epi.scale[oc] + epi.shift[oc];
                crop_into(
                    &conv_padded(&pad_plane(&x, &p, mode), &k, &p),
                    &p,
                    &mut want,
                    &f,
                );
                let mut got = vec![f32::NAN; o * h * w];
                conv3x3_into(&x, &k, (c, o, h, w), mode, &epi, &mut got);
                let d = want
                    .iter()
                    .zip(&got)
                    .map(|(a, b)| (a - b).abs())
                    .fold(0f32, f32::max);
                assert!(d < 1e-4, "{c}x{h}x{w} {mode:?}: {d}");
            }
        }
    }
}
