//! Phase congruency with a log-Gabor filter bank (Kovesi's `phasecong3`), as used by RIFT2
//! (Li et al., "RIFT2: Speeding-up RIFT with a new rotation-invariance technique", 2023).
//!
//! Input: a gray image `H × W` (row-major f64, values 0..255). Output: the maximum moment of
//! phase congruency `M` (`H × W`) and the maximum index map: per pixel, the orientation whose
//! amplitude summed over the scales `Σ_s |EO[s][o]|` is largest (`H × W`, u8).
//!
//! The image is transformed once; each of the `nscale × norient` filters needs one inverse
//! 2-D FFT (f64). Spectra are kept transposed (`W × H`, one line per column frequency) so that
//! both 1-D passes run over contiguous lines.

use std::f64::consts::PI;
use std::sync::Arc;

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::Fft;

use super::filter_bank::{filter_bank, transpose, Acc, FilterBank, Workspace};

/// The filter-bank parameters of phase congruency (spec §3.2.1).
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

const EPS: f64 = 1e-4;

pub(crate) type Cplx = Complex<f64>;

/// Runs phase congruency on a gray `w × h` image (values 0..255).
pub fn phase_congruency(gray: &[f64], w: usize, h: usize, p: &PcParams) -> PhaseCongruency {
    let n = w * h;
    let bank = filter_bank(w, h, p);
    // Forward 2-D FFT, kept in both layouts so each orientation can start from either.
    let mut rows: Vec<Cplx> = gray.iter().map(|&v| Cplx::new(v, 0.0)).collect();
    lines_fft(&bank, &bank.fft_w, &mut rows, w);
    let mut spec_t = vec![Cplx::default(); n];
    transpose(&rows, &mut spec_t, h, w);
    lines_fft(&bank, &bank.fft_h, &mut spec_t, h);
    let mut spec_n = rows;
    transpose(&spec_t, &mut spec_n, w, h);
    let spec = Spectrum {
        natural: &spec_n,
        transposed: &spec_t,
    };

    // Every pixel of these maps is written below, so stale contents from the pool are fine.
    let mut maps: Vec<Vec<f64>> = (0..2 * p.norient)
        .map(|_| {
            let mut m = bank.maps.take();
            m.resize(n, 0.0);
            m
        })
        .collect();
    let (pcs, amps) = maps.split_at_mut(p.norient);
    pcs.par_iter_mut()
        .zip(amps.par_iter_mut())
        .enumerate()
        .for_each(|(o, (pc, amp))| {
            let mut ws = bank.workspaces.take();
            orientation_pc(&spec, &bank, o, w, h, p, &mut ws, pc, amp);
            bank.workspaces.give(ws);
        });

    let angles: Vec<(f64, f64)> = (0..p.norient)
        .map(|o| (o as f64 * PI / p.norient as f64).sin_cos())
        .collect();
    let half = p.norient as f64 / 2.0;
    let mut max_moment = vec![0.0; n];
    let mut mim = vec![0u8; n];
    const CHUNK: usize = 4096;
    max_moment
        .par_chunks_mut(CHUNK)
        .zip(mim.par_chunks_mut(CHUNK))
        .enumerate()
        .for_each(|(c, (m_out, i_out))| {
            let at = c * CHUNK;
            for (j, (m, idx)) in m_out.iter_mut().zip(i_out.iter_mut()).enumerate() {
                let i = at + j;
                let (mut covx2, mut covy2, mut covxy) = (0.0, 0.0, 0.0);
                let mut best = f64::NEG_INFINITY;
                for (o, (&(s, c), (pc, amp))) in
                    angles.iter().zip(pcs.iter().zip(amps.iter())).enumerate()
                {
                    let cx = pc[i] * c;
                    let cy = pc[i] * s;
                    covx2 += cx * cx;
                    covy2 += cy * cy;
                    covxy += cx * cy;
                    if amp[i] > best {
                        best = amp[i];
                        *idx = o as u8;
                    }
                }
                let x2 = covx2 / half;
                let y2 = covy2 / half;
                let xy = covxy * 4.0 / p.norient as f64;
                let denom = (xy * xy + (x2 - y2).powi(2)).sqrt() + EPS;
                *m = (x2 + y2 + denom) / 2.0;
            }
        });
    for m in maps {
        bank.maps.give(m);
    }
    PhaseCongruency {
        width: w,
        height: h,
        max_moment,
        mim,
    }
}

/// In-place FFT of every `len`-long line of `data`, lines in parallel.
fn lines_fft(bank: &FilterBank, fft: &Arc<dyn Fft<f64>>, data: &mut [Cplx], len: usize) {
    const LINES: usize = 32;
    data.par_chunks_mut(len * LINES).for_each_init(
        || vec![Cplx::default(); bank.fft_scratch_len],
        |scratch, chunk| fft.process_with_scratch(chunk, scratch),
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

/// One inverse filter response `IFFT2(F · G_s · spread_o)` into `out`, in the layout opposite
/// to the orientation's filter layout (natural `H × W` when the filter is transposed).
#[allow(clippy::too_many_arguments)]
fn filter_response(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    s: usize,
    w: usize,
    h: usize,
    lines_buf: &mut Vec<Cplx>,
    fft_scratch: &mut [Cplx],
    out: &mut Vec<Cplx>,
    mut visit: impl FnMut(usize, &[Cplx]),
) {
    let of = &bank.orient[o];
    let (spectrum, radial, first, second, len, lines) = if of.transposed {
        (
            spec.transposed,
            &bank.radial_t[s],
            &bank.ifft_h,
            &bank.ifft_w,
            h,
            w,
        )
    } else {
        (
            spec.natural,
            &bank.radial_n[s],
            &bank.ifft_w,
            &bank.ifft_h,
            w,
            h,
        )
    };
    lines_buf.resize(w * h, Cplx::default());
    for (l, line) in lines_buf.chunks_exact_mut(len).enumerate() {
        if of.zero_lines[l] {
            line.fill(Cplx::default());
            continue;
        }
        let j = l * len..(l + 1) * len;
        for ((v, &f), (&g, &a)) in line
            .iter_mut()
            .zip(&spectrum[j.clone()])
            .zip(radial[j.clone()].iter().zip(&of.spread[j]))
        {
            *v = f * (g * a);
        }
        first.process_with_scratch(line, fft_scratch);
    }
    // The second pass runs on blocks of output lines, each gathered from the first pass's
    // columns, transformed and handed to `visit` while it is still in cache.
    const BLOCK: usize = 16;
    out.resize(w * h, Cplx::default());
    for b0 in (0..len).step_by(BLOCK) {
        let b1 = (b0 + BLOCK).min(len);
        let block = &mut out[b0 * lines..b1 * lines];
        for (r, src) in lines_buf.chunks_exact(len).enumerate() {
            for (c, &v) in src[b0..b1].iter().enumerate() {
                block[c * lines + r] = v;
            }
        }
        second.process_with_scratch(block, fft_scratch);
        visit(b0 * lines, block);
    }
}

/// Phase congruency of orientation `o` into `pc_out` and the amplitude summed over scales
/// into `amp_out` (both natural layout).
#[allow(clippy::too_many_arguments)]
fn orientation_pc(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    w: usize,
    h: usize,
    p: &PcParams,
    ws: &mut Workspace,
    pc_out: &mut [f64],
    amp_out: &mut [f64],
) {
    let n = w * h;
    let Workspace {
        lines,
        eo,
        fft,
        acc,
        median: a0,
        pc,
    } = ws;
    fft.resize(bank.fft_scratch_len, Cplx::default());
    eo.resize_with(p.nscale, Vec::new);
    acc.resize(n, Acc::default());
    let mut tau = 0.0;
    for (s, r) in eo.iter_mut().enumerate() {
        let visit = |at: usize, block: &[Cplx]| {
            let sums = &mut acc[at..at + block.len()];
            for (k, v) in sums.iter_mut().zip(block) {
                // √(re² + im²) rather than `hypot` (a slow libm call); same value within an
                // ulp.
                let a = (v.re * v.re + v.im * v.im).sqrt();
                if s == 0 {
                    *k = Acc {
                        sum_a: a,
                        sum_e: v.re,
                        sum_o: v.im,
                        max_a: a,
                    };
                } else {
                    k.sum_a += a;
                    k.sum_e += v.re;
                    k.sum_o += v.im;
                    k.max_a = k.max_a.max(a);
                }
            }
        };
        filter_response(spec, bank, o, s, w, h, lines, fft, r, visit);
        if s == 0 {
            a0.clear();
            a0.extend(acc.iter().map(|k| k.sum_a));
            tau = median(a0) / 4f64.ln().sqrt();
        }
    }
    // Noise model of the Rayleigh-distributed smallest-scale amplitude.
    let inv_mult = 1.0 / p.mult;
    let total_tau = tau * (1.0 - inv_mult.powi(p.nscale as i32)) / (1.0 - inv_mult);
    let noise_mean = total_tau * (PI / 2.0).sqrt();
    let noise_sigma = total_tau * ((4.0 - PI) / 2.0).sqrt();
    let t = (noise_mean + p.k * noise_sigma).max(EPS);
    pc.resize(n, 0.0);
    for (i, (out, k)) in pc.iter_mut().zip(acc.iter()).enumerate() {
        let x = (k.sum_e * k.sum_e + k.sum_o * k.sum_o).sqrt() + EPS;
        let me = k.sum_e / x;
        let mo = k.sum_o / x;
        let mut energy = 0.0;
        for r in eo.iter() {
            let (e, od) = (r[i].re, r[i].im);
            energy += e * me + od * mo - (e * mo - od * me).abs();
        }
        let energy = (energy - t).max(0.0);
        let width = (k.sum_a / (k.max_a + EPS) - 1.0) / (p.nscale as f64 - 1.0);
        let weight = 1.0 / (1.0 + (p.g * (p.cut_off - width)).exp());
        // Kovesi divides without ε; a zero amplitude only occurs with zero energy.
        *out = if k.sum_a > 0.0 {
            weight * energy / k.sum_a
        } else {
            0.0
        };
    }
    if bank.orient[o].transposed {
        pc_out.copy_from_slice(pc);
        for (a, k) in amp_out.iter_mut().zip(acc.iter()) {
            *a = k.sum_a;
        }
    } else {
        // The response came out transposed (`W × H`): bring both maps back.
        transpose(pc, pc_out, w, h);
        for (a, k) in a0.iter_mut().zip(acc.iter()) {
            *a = k.sum_a;
        }
        transpose(a0, amp_out, w, h);
    }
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
