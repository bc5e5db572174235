//! Phase congruency with a log-Gabor filter bank (Kovesi's `phasecong3`), as used by RIFT2
//! (Li et al., "RIFT2: Speeding-up RIFT with a new rotation-invariance technique", 2023).
//!
//! Input: a gray image `H × W` (row-major f64, values 0..255). Output: the maximum moment of
//! phase congruency `M` (`H × W`) and the maximum index map: per pixel, the orientation whose
//! amplitude summed over the scales `Σ_s |EO[s][o]|` is largest (`H × W`, u8).
//!
//! The image is transformed once; each of the `nscale × norient` filters needs one inverse
//! 2-D FFT (f64). Spectra are kept transposed (`W × H`, one line per column frequency) so that
//! both 1-D passes run over contiguous lines. The second pass of every scale runs on the same
//! block of output lines, and the block's per-pixel energy is computed while it is in cache, so
//! no full-size response is ever stored.

use std::f64::consts::PI;
use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::Fft;

use super::filter_bank::{filter_bank, fold, folded_line, transpose, FilterBank, Workspace};
use super::pc_combine::{combine, Orientation, Sigmoid};
use super::pc_pixels::{pixel, pixels4, PixelTerms, EPS};

/// The filter-bank parameters of phase congruency (fidelity §3.2.1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PcParams {
    /// Number of scales.
    pub nscale: usize,
    /// Number of orientations.
    pub norient: usize,
    /// Wavelength of the smallest filter in pixels.
    pub min_wavelength: f64,
    /// Wavelength ratio between successive scales.
    pub mult: f64,
    /// Radial bandwidth: ratio of the Gaussian's σ to the centre frequency (log domain).
    pub sigma_onf: f64,
    /// Sharpness of the frequency-spread weighting sigmoid.
    pub g: f64,
    /// Noise threshold in standard deviations above the mean noise energy.
    pub k: f64,
    /// Frequency-spread cut-off of the weighting sigmoid.
    pub cut_off: f64,
}

/// Results of phase congruency on one image.
#[derive(Clone, Debug)]
pub struct PhaseCongruency {
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// Maximum moment `M`, row-major `H × W` (not normalised).
    pub max_moment: Vec<f64>,
    /// Maximum index map, row-major `H × W`: argmax over `o` of `Σ_s |EO[s][o]|` (ties →
    /// lowest index), values `0..norient`.
    pub mim: Vec<u8>,
}

pub(crate) type Cplx = Complex<f64>;

/// Builds and caches the filter bank for `w × h` images, so that later runs on that size only
/// look it up.
pub fn prepare(w: usize, h: usize, p: &PcParams) {
    if w > 0 && h > 0 {
        filter_bank(w, h, p);
    }
}

/// Builds the filter bank for `w × h` without the cache and returns its size in bytes: the
/// one-off cost of a new image size, for benchmarks.
#[doc(hidden)]
pub fn build_filter_bank(w: usize, h: usize, p: &PcParams) -> usize {
    super::filter_bank::build_bank(w, h, p).bytes()
}

/// Runs phase congruency on a gray `w × h` image (values 0..255). The image's buffer becomes
/// the maximum moment, so that the run needs no fresh `H·W` map for it.
pub fn phase_congruency(gray: Vec<f64>, w: usize, h: usize, p: &PcParams) -> PhaseCongruency {
    let n = w * h;
    let bank = filter_bank(w, h, p);
    // Forward 2-D FFT, kept in both layouts so each orientation can start from either. Both
    // buffers are overwritten whole, so stale contents from the pool are fine.
    let take = || sized(bank.spectra.take(), n, Cplx::default());
    let (mut spec_n, mut spec_t) = (take(), take());
    lines_fft(&bank, &bank.fft_w, &mut spec_n, w, Some(&gray));
    transpose(&spec_n, &mut spec_t, h, w);
    lines_fft(&bank, &bank.fft_h, &mut spec_t, h, None);
    transpose(&spec_t, &mut spec_n, w, h);
    let spec = Spectrum {
        natural: &spec_n,
        transposed: &spec_t,
    };

    // Every pixel of these maps is written below, so stale contents from the pool are fine.
    // They are taken (and fresh ones first touched) by the thread that fills them.
    let mut maps: Vec<OrientMaps> = (0..p.norient).map(|_| OrientMaps::default()).collect();
    maps.par_iter_mut().enumerate().for_each(|(o, m)| {
        for map in [&mut m.energy, &mut m.width, &mut m.amp] {
            *map = sized(bank.maps.take(), n, 0.0);
        }
        let mut ws = bank.workspaces.take();
        m.threshold = orientation_pc(&spec, &bank, o, w, h, p, &mut ws, m);
        bank.workspaces.give(ws);
    });

    let orients: Vec<Orientation> = maps
        .iter()
        .enumerate()
        .map(|(o, m)| Orientation {
            energy: &m.energy,
            width: &m.width,
            amp: &m.amp,
            threshold: m.threshold,
            sin_cos: (o as f64 * PI / p.norient as f64).sin_cos(),
        })
        .collect();
    let sig = Sigmoid {
        g: p.g,
        cut_off: p.cut_off,
    };
    // `combine` writes every pixel.
    let mut max_moment = gray;
    let mut mim = vec![0u8; n];
    const CHUNK: usize = 4096;
    max_moment
        .par_chunks_mut(CHUNK)
        .zip(mim.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (m_out, i_out))| combine(&orients, sig, c * CHUNK, m_out, i_out));
    drop(orients);
    bank.spectra.give(spec_n);
    bank.spectra.give(spec_t);
    for m in maps {
        bank.maps.give(m.energy);
        bank.maps.give(m.width);
        bank.maps.give(m.amp);
    }
    PhaseCongruency {
        width: w,
        height: h,
        max_moment,
        mim,
    }
}

/// `v` resized to `n` values; when it must change size, it is refilled with `fill` on all
/// threads, so that a fresh buffer's page faults are not taken by one thread alone.
fn sized<T: Copy + Send + Sync>(mut v: Vec<T>, n: usize, fill: T) -> Vec<T> {
    if v.len() != n {
        v.clear();
        v.par_extend(rayon::iter::repeat_n(fill, n));
    }
    v
}

/// The per-pixel results of one orientation (natural layout) from which its phase congruency
/// follows once the noise threshold is known.
#[derive(Default)]
struct OrientMaps {
    /// Energy `Σ_s (e·m̂e + o·m̂o − |e·m̂o − o·m̂e|)` before the noise threshold.
    energy: Vec<f64>,
    /// Frequency spread, from which the weight follows.
    width: Vec<f64>,
    /// Amplitude summed over the scales.
    amp: Vec<f64>,
    /// Noise threshold `T`.
    threshold: f64,
}

/// In-place FFT of every `len`-long line of `data`, lines in parallel; with `real`, the lines
/// are first filled from it (same layout).
fn lines_fft(
    bank: &FilterBank,
    fft: &Arc<dyn Fft<f64>>,
    data: &mut [Cplx],
    len: usize,
    real: Option<&[f64]>,
) {
    const LINES: usize = 32;
    data.par_chunks_mut(len * LINES).enumerate().for_each_init(
        || vec![Cplx::default(); bank.fft_scratch_len],
        |scratch, (i, chunk)| {
            if let Some(real) = real {
                let src = &real[i * len * LINES..][..chunk.len()];
                for (c, &v) in chunk.iter_mut().zip(src) {
                    *c = Cplx::new(v, 0.0);
                }
            }
            fft.process_with_scratch(chunk, scratch)
        },
    );
}

/// numpy's median (mean of the two middle values for even lengths), in O(n).
pub(crate) fn median(values: &mut [f64]) -> f64 {
    let n = values.len();
    if n == 0 {
        return 0.0;
    }
    let (_, &mut upper, _) = values.select_nth_unstable_by(n / 2, f64::total_cmp);
    if n % 2 == 1 {
        return upper;
    }
    // The lower middle value is the largest of the left part after the selection.
    let lower = values[..n / 2]
        .iter()
        .copied()
        .fold(f64::NEG_INFINITY, f64::max);
    (lower + upper) / 2.0
}

/// The image spectrum in both layouts.
struct Spectrum<'a> {
    natural: &'a [Cplx],
    transposed: &'a [Cplx],
}

/// The first inverse passes of orientation `o`, every scale: the spectrum times the filter,
/// transformed along the lines of the orientation's filter layout, into `out`. Each line
/// serves all scales while its spectrum and spread are in cache. All-zero lines are skipped
/// and not stored, so that about half of the responses' pages are never touched.
///
/// `out` is tiled for the second pass, in rows of `BLOCK` entries: row `(t·used + k)·ns + s`
/// holds entries `t·BLOCK..(t + 1)·BLOCK` of stored line `k` at scale `s`. A second-pass
/// block reads one contiguous run, and each line's writes stay on a few pages.
fn first_pass(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    (w, h): (usize, usize),
    fft_scratch: &mut [Cplx],
    line: &mut Vec<Cplx>,
    out: &mut Vec<Cplx>,
) {
    let of = &bank.orient[o];
    // Lines of length `len`, `lines` of them; the radial part is folded along both axes.
    let (spectrum, radial, fft, len, lines) = if of.transposed {
        (spec.transposed, &bank.radial_t, &bank.ifft_h, h, w)
    } else {
        (spec.natural, &bank.radial_n, &bank.ifft_w, w, h)
    };
    let (half, ns, used) = (len / 2 + 1, radial.len(), of.used_lines());
    // A longer buffer from an earlier orientation keeps its tail, which is not read.
    let size = len.div_ceil(BLOCK) * used * ns * BLOCK;
    if out.len() < size {
        out.resize(size, Cplx::default());
    }
    line.resize(len, Cplx::default());
    let (rows, _) = out.as_chunks_mut::<BLOCK>();
    let nonzero = (0..lines).filter(|&l| !of.zero_lines[l]);
    for (k, l) in nonzero.enumerate() {
        let j = l * len..(l + 1) * len;
        for (s, radial) in radial.iter().enumerate() {
            let g = &radial[fold(l, lines) * half..][..half];
            folded_line(line, &spectrum[j.clone()], g, &of.spread[j.clone()]);
            fft.process_with_scratch(line, fft_scratch);
            let (parts, rest) = line.as_chunks::<BLOCK>();
            for (t, part) in parts.iter().enumerate() {
                rows[(t * used + k) * ns + s] = *part;
            }
            if !rest.is_empty() {
                rows[(parts.len() * used + k) * ns + s][..rest.len()].copy_from_slice(rest);
            }
        }
    }
}

/// Output lines per second-pass block: the blocks of all scales stay in L2.
const BLOCK: usize = 16;

/// Phase congruency of orientation `o`: fills `maps` (natural layout) and returns the noise
/// threshold.
#[allow(clippy::too_many_arguments)]
fn orientation_pc(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    w: usize,
    h: usize,
    p: &PcParams,
    ws: &mut Workspace,
    maps: &mut OrientMaps,
) -> f64 {
    let n = w * h;
    let ns = p.nscale;
    let Workspace {
        first,
        line,
        block,
        fft,
        a0,
    } = ws;
    fft.resize(bank.fft_scratch_len, Cplx::default());
    first_pass(spec, bank, o, (w, h), fft, line, first);
    let transposed = bank.orient[o].transposed;
    let zero_lines = &bank.orient[o].zero_lines;
    let used = bank.orient[o].used_lines();
    // First-pass lines have length `len`; `lines` of them. The second pass runs along the other
    // axis: output line `b` of `len` has `lines` entries.
    let (second, len, lines) = if transposed {
        (&bank.ifft_w, h, w)
    } else {
        (&bank.ifft_h, w, h)
    };
    a0.resize(n, 0.0);
    // Block lines are padded by a cache line so that the transposing writes do not all land in
    // one L1 set (the line lengths are often multiples of 4 KB).
    let stride = lines + 4;
    block.resize(ns * BLOCK * stride, Cplx::default());
    let ne = p.nscale as f64 - 1.0;
    // Where each scale's block starts.
    let bases: Vec<usize> = (0..ns).map(|s| s * BLOCK * stride).collect();
    for b0 in (0..len).step_by(BLOCK) {
        let nb = BLOCK.min(len - b0);
        // The first pass stored this block's columns of the non-zero lines as one tile; the
        // zero lines are zero again in every block (the transforms overwrite them).
        let (rows, _) = first.as_chunks::<BLOCK>();
        let mut tile = rows[b0 / BLOCK * used * ns..][..used * ns].chunks_exact(ns);
        let mut blocks: Vec<&mut [Cplx]> = block.chunks_exact_mut(BLOCK * stride).collect();
        for (r, &zero) in zero_lines.iter().enumerate() {
            let scales = if zero { None } else { tile.next() };
            for (s, blk) in blocks.iter_mut().enumerate() {
                let column = blk[r..].iter_mut().step_by(stride).take(nb);
                match scales {
                    Some(scales) => column.zip(&scales[s]).for_each(|(d, &v)| *d = v),
                    None => column.for_each(|d| *d = Cplx::default()),
                }
            }
        }
        for blk in block.chunks_exact_mut(BLOCK * stride) {
            for out in blk.chunks_exact_mut(stride).take(nb) {
                second.process_with_scratch(&mut out[..lines], fft);
            }
        }
        let mut put = |i: usize, t: PixelTerms| {
            a0[i] = t.a0;
            maps.energy[i] = t.energy;
            maps.width[i] = t.width;
            maps.amp[i] = t.amp;
        };
        // Entry `r` of output line `b0 + c` is pixel `(r, b0 + c)` of a natural row when the
        // filter is transposed, else of a natural column. Pixels are written in row order
        // either way: a column at a time, rows would be revisited after their cache lines
        // were gone.
        let at = |r: usize, c: usize| {
            if transposed {
                (b0 + c) * w + r
            } else {
                r * w + b0 + c
            }
        };
        let quads = lines / 4 * 4;
        if transposed {
            for c in 0..nb {
                for r in (0..quads).step_by(4) {
                    let terms = pixels4(block, &bases, c * stride + r, ne);
                    for (k, t) in terms.into_iter().enumerate() {
                        put(at(r + k, c), t);
                    }
                }
                for r in quads..lines {
                    put(at(r, c), pixel(block, &bases, c * stride + r, ne));
                }
            }
        } else {
            for r in (0..quads).step_by(4) {
                for c in 0..nb {
                    let terms = pixels4(block, &bases, c * stride + r, ne);
                    for (k, t) in terms.into_iter().enumerate() {
                        put(at(r + k, c), t);
                    }
                }
            }
            for r in quads..lines {
                for c in 0..nb {
                    put(at(r, c), pixel(block, &bases, c * stride + r, ne));
                }
            }
        }
    }
    // Noise model of the Rayleigh-distributed smallest-scale amplitude.
    let tau = median(a0) / 4f64.ln().sqrt();
    let inv_mult = 1.0 / p.mult;
    let total_tau = tau * (1.0 - inv_mult.powi(p.nscale as i32)) / (1.0 - inv_mult);
    let noise_mean = total_tau * (PI / 2.0).sqrt();
    let noise_sigma = total_tau * ((4.0 - PI) / 2.0).sqrt();
    (noise_mean + p.k * noise_sigma).max(EPS)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_matches_numpy() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }
}
