//! Phase congruency with a log-Gabor filter bank (Kovesi's `phasecong3`), as used by RIFT2
//! (Li et al., "RIFT2: Speeding-up RIFT with a new rotation-invariance technique", 2023).
//!
//! Input: a gray image `H × W` (row-major f64, values 0..255). Output: the maximum moment of
//! phase congruency `M` (`H × W`) and, per orientation `o`, the amplitude summed over the scales
//! `Σ_s |EO[s][o]|` (`norient × H × W`), from which the maximum index map is built.
//!
//! The image is transformed once; each of the `nscale × norient` filters needs one inverse
//! 2-D FFT (f64). Spectra are kept transposed (`W × H`, one line per column frequency) so that
//! both 1-D passes run over contiguous lines.

use std::f64::consts::PI;

use rayon::prelude::*;
use rustfft::num_complex::Complex;

use super::filter_bank::{filter_bank, transpose, FilterBank};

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
    /// `Σ_s |EO[s][o]|` per orientation, `norient` maps of `H × W`.
    pub amplitude: Vec<Vec<f64>>,
}

const EPS: f64 = 1e-4;

pub(crate) type Cplx = Complex<f64>;

/// Runs phase congruency on a gray `w × h` image (values 0..255).
pub fn phase_congruency(gray: &[f64], w: usize, h: usize, p: &PcParams) -> PhaseCongruency {
    let n = w * h;
    let bank = filter_bank(w, h, p);
    // Forward 2-D FFT, kept in both layouts so each orientation can start from either.
    let mut rows: Vec<Cplx> = gray.iter().map(|&v| Cplx::new(v, 0.0)).collect();
    bank.fft_w.process(&mut rows);
    let mut spec_t = vec![Cplx::default(); n];
    transpose(&rows, &mut spec_t, h, w);
    bank.fft_h.process(&mut spec_t);
    let mut spec_n = rows;
    transpose(&spec_t, &mut spec_n, w, h);
    let spec = Spectrum {
        natural: &spec_n,
        transposed: &spec_t,
    };

    let per_orient: Vec<(Vec<f64>, Vec<f64>)> = (0..p.norient)
        .into_par_iter()
        .map(|o| orientation_pc(&spec, &bank, o, w, h, p))
        .collect();

    let mut covx2 = vec![0.0; n];
    let mut covy2 = vec![0.0; n];
    let mut covxy = vec![0.0; n];
    let mut amplitude = Vec::with_capacity(p.norient);
    for (o, (pc, sum_a)) in per_orient.into_iter().enumerate() {
        let (s, c) = (o as f64 * PI / p.norient as f64).sin_cos();
        for i in 0..n {
            let cx = pc[i] * c;
            let cy = pc[i] * s;
            covx2[i] += cx * cx;
            covy2[i] += cy * cy;
            covxy[i] += cx * cy;
        }
        amplitude.push(sum_a);
    }
    let half = p.norient as f64 / 2.0;
    let max_moment = (0..n)
        .map(|i| {
            let x2 = covx2[i] / half;
            let y2 = covy2[i] / half;
            let xy = covxy[i] * 4.0 / p.norient as f64;
            let denom = (xy * xy + (x2 - y2).powi(2)).sqrt() + EPS;
            (x2 + y2 + denom) / 2.0
        })
        .collect();
    PhaseCongruency {
        width: w,
        height: h,
        max_moment,
        amplitude,
    }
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

/// One inverse filter response `IFFT2(F · G_s · spread_o)`, in the layout opposite to the
/// orientation's filter layout (natural `H × W` when the filter is transposed).
fn filter_response(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    s: usize,
    w: usize,
    h: usize,
    scratch: &mut Vec<Cplx>,
) -> Vec<Cplx> {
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
    scratch.resize(w * h, Cplx::default());
    for l in 0..lines {
        let line = &mut scratch[l * len..(l + 1) * len];
        if of.zero_lines[l] {
            line.fill(Cplx::default());
            continue;
        }
        let base = l * len;
        for (k, v) in line.iter_mut().enumerate() {
            let j = base + k;
            *v = spectrum[j] * (radial[j] * of.spread[j]);
        }
        first.process(line);
    }
    let mut out = vec![Cplx::default(); w * h];
    transpose(scratch, &mut out, lines, len);
    second.process(&mut out);
    out
}

/// Phase congruency of orientation `o` and the amplitude summed over scales (natural layout).
fn orientation_pc(
    spec: &Spectrum,
    bank: &FilterBank,
    o: usize,
    w: usize,
    h: usize,
    p: &PcParams,
) -> (Vec<f64>, Vec<f64>) {
    let n = w * h;
    let mut scratch = Vec::new();
    let mut sum_a = vec![0.0; n];
    let mut sum_e = vec![0.0; n];
    let mut sum_o = vec![0.0; n];
    let mut max_a = vec![0.0f64; n];
    let mut tau = 0.0;
    let mut eo = Vec::with_capacity(p.nscale);
    for s in 0..p.nscale {
        let r = filter_response(spec, bank, o, s, w, h, &mut scratch);
        for i in 0..n {
            // √(re² + im²) rather than `hypot` (a slow libm call); same value within an ulp.
            let a = (r[i].re * r[i].re + r[i].im * r[i].im).sqrt();
            sum_a[i] += a;
            sum_e[i] += r[i].re;
            sum_o[i] += r[i].im;
            max_a[i] = max_a[i].max(a);
        }
        if s == 0 {
            let mut a0 = sum_a.clone();
            tau = median(&mut a0) / 4f64.ln().sqrt();
        }
        eo.push(r);
    }
    // Noise model of the Rayleigh-distributed smallest-scale amplitude.
    let inv_mult = 1.0 / p.mult;
    let total_tau = tau * (1.0 - inv_mult.powi(p.nscale as i32)) / (1.0 - inv_mult);
    let noise_mean = total_tau * (PI / 2.0).sqrt();
    let noise_sigma = total_tau * ((4.0 - PI) / 2.0).sqrt();
    let t = (noise_mean + p.k * noise_sigma).max(EPS);
    let mut pc = vec![0.0; n];
    for i in 0..n {
        let x = (sum_e[i] * sum_e[i] + sum_o[i] * sum_o[i]).sqrt() + EPS;
        let me = sum_e[i] / x;
        let mo = sum_o[i] / x;
        let mut energy = 0.0;
        for r in &eo {
            let (e, od) = (r[i].re, r[i].im);
            energy += e * me + od * mo - (e * mo - od * me).abs();
        }
        let energy = (energy - t).max(0.0);
        let width = (sum_a[i] / (max_a[i] + EPS) - 1.0) / (p.nscale as f64 - 1.0);
        let weight = 1.0 / (1.0 + (p.g * (p.cut_off - width)).exp());
        // Kovesi divides without ε; a zero amplitude only occurs with zero energy.
        pc[i] = if sum_a[i] > 0.0 {
            weight * energy / sum_a[i]
        } else {
            0.0
        };
    }
    if bank.orient[o].transposed {
        (pc, sum_a)
    } else {
        // The response came out transposed (`W × H`): bring both maps back.
        let mut pc_n = vec![0.0; n];
        transpose(&pc, &mut pc_n, w, h);
        let mut a_n = vec![0.0; n];
        transpose(&sum_a, &mut a_n, w, h);
        (pc_n, a_n)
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
