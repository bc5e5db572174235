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

use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rustfft::num_complex::Complex;
use rustfft::{Fft, FftPlanner};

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

type Cplx = Complex<f64>;

/// The angular part of one orientation, stored in the layout whose lines hold more zeros.
struct OrientFilter {
    /// True: lines are columns (`W × H`, fixed column frequency); false: rows (`H × W`).
    transposed: bool,
    /// Angular spread in that layout.
    spread: Vec<f64>,
    /// Lines (of that layout) on which the spread is zero everywhere: their first inverse
    /// pass is skipped. The 120° wedge of each orientation empties about half of them.
    zero_lines: Vec<bool>,
}

/// Radial and angular filter parts for one image size.
struct FilterBank {
    /// Log-Gabor × low-pass / (H·W) per scale, natural (`H × W`) layout.
    radial_n: Vec<Vec<f64>>,
    /// The same in the transposed (`W × H`) layout.
    radial_t: Vec<Vec<f64>>,
    orient: Vec<OrientFilter>,
    fft_w: Arc<dyn Fft<f64>>,
    fft_h: Arc<dyn Fft<f64>>,
    ifft_w: Arc<dyn Fft<f64>>,
    ifft_h: Arc<dyn Fft<f64>>,
}

type BankKey = (usize, usize, [u64; 3], usize, usize);

fn bank_cache() -> &'static Mutex<HashMap<BankKey, Arc<FilterBank>>> {
    static CACHE: OnceLock<Mutex<HashMap<BankKey, Arc<FilterBank>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The filter bank for this size, built once and cached (a few sizes at most are kept).
fn filter_bank(w: usize, h: usize, p: &PcParams) -> Arc<FilterBank> {
    let key: BankKey = (
        w,
        h,
        [
            p.min_wavelength.to_bits(),
            p.mult.to_bits(),
            p.sigma_onf.to_bits(),
        ],
        p.nscale,
        p.norient,
    );
    if let Ok(cache) = bank_cache().lock() {
        if let Some(b) = cache.get(&key) {
            return Arc::clone(b);
        }
    }
    let bank = Arc::new(build_bank(w, h, p));
    if let Ok(mut cache) = bank_cache().lock() {
        // A bank for a 640×512 image takes ~40 MB: keep the cache small.
        if cache.len() >= 4 {
            cache.clear();
        }
        cache.insert(key, Arc::clone(&bank));
    }
    bank
}

/// Frequency of index `i` of an `n`-point axis after `ifftshift` (numpy/Kovesi convention:
/// even `n` → `k/n`, odd `n` → `k/(n−1)`, with `k` in `−⌊n/2⌋..`).
fn freq(i: usize, n: usize) -> f64 {
    let k = if i <= (n - 1) / 2 {
        i as f64
    } else {
        i as f64 - n as f64
    };
    let denom = if n % 2 == 0 { n } else { (n - 1).max(1) };
    k / denom as f64
}

fn zero_lines(v: &[f64], len: usize) -> Vec<bool> {
    v.chunks(len)
        .map(|line| line.iter().all(|&x| x == 0.0))
        .collect()
}

fn build_bank(w: usize, h: usize, p: &PcParams) -> FilterBank {
    let n = w * h;
    let mut radius = vec![0.0; n];
    let mut sin_t = vec![0.0; n];
    let mut cos_t = vec![0.0; n];
    for iy in 0..h {
        let fy = freq(iy, h);
        for ix in 0..w {
            let fx = freq(ix, w);
            let j = iy * w + ix;
            radius[j] = (fx * fx + fy * fy).sqrt();
            let (st, ct) = (-fy).atan2(fx).sin_cos();
            sin_t[j] = st;
            cos_t[j] = ct;
        }
    }
    let lowpass: Vec<f64> = radius
        .iter()
        .map(|&r| 1.0 / (1.0 + (r / 0.45).powi(30)))
        .collect();
    radius[0] = 1.0;
    let log_sigma2 = 2.0 * p.sigma_onf.ln().powi(2);
    // The inverse FFT's 1/(H·W) is folded into the radial part.
    let norm = 1.0 / n as f64;
    let radial_n: Vec<Vec<f64>> = (0..p.nscale)
        .into_par_iter()
        .map(|s| {
            let f0 = 1.0 / (p.min_wavelength * p.mult.powi(s as i32));
            let mut g: Vec<f64> = radius
                .iter()
                .zip(&lowpass)
                .map(|(&r, &lp)| (-(r / f0).ln().powi(2) / log_sigma2).exp() * lp * norm)
                .collect();
            g[0] = 0.0;
            g
        })
        .collect();
    let radial_t = radial_n
        .iter()
        .map(|g| {
            let mut t = vec![0.0; n];
            transpose(g, &mut t, h, w);
            t
        })
        .collect();
    let orient = (0..p.norient)
        .into_par_iter()
        .map(|o| {
            let phi = o as f64 * PI / p.norient as f64;
            let (sp, cp) = phi.sin_cos();
            let spread: Vec<f64> = sin_t
                .iter()
                .zip(&cos_t)
                .map(|(&st, &ct)| {
                    let ds = st * cp - ct * sp;
                    let dc = ct * cp + st * sp;
                    let dtheta = (ds.atan2(dc).abs() * p.norient as f64 / 2.0).min(PI);
                    (dtheta.cos() + 1.0) / 2.0
                })
                .collect();
            let mut spread_t = vec![0.0; n];
            transpose(&spread, &mut spread_t, h, w);
            let zero_n = zero_lines(&spread, w);
            let zero_t = zero_lines(&spread_t, h);
            // Skipped work is (zero lines) × (line length) in either layout.
            let saved_n = zero_n.iter().filter(|&&z| z).count() * w;
            let saved_t = zero_t.iter().filter(|&&z| z).count() * h;
            if saved_t >= saved_n {
                OrientFilter {
                    transposed: true,
                    spread: spread_t,
                    zero_lines: zero_t,
                }
            } else {
                OrientFilter {
                    transposed: false,
                    spread,
                    zero_lines: zero_n,
                }
            }
        })
        .collect();
    let mut planner = FftPlanner::<f64>::new();
    FilterBank {
        radial_n,
        radial_t,
        orient,
        fft_w: planner.plan_fft_forward(w),
        fft_h: planner.plan_fft_forward(h),
        ifft_w: planner.plan_fft_inverse(w),
        ifft_h: planner.plan_fft_inverse(h),
    }
}

/// Transposes a `rows × cols` row-major buffer into `cols × rows`, in cache-friendly tiles.
fn transpose<T: Copy>(src: &[T], dst: &mut [T], rows: usize, cols: usize) {
    const TILE: usize = 32;
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                for c in c0..(c0 + TILE).min(cols) {
                    dst[c * rows + r] = src[r * cols + c];
                }
            }
        }
    }
}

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

    #[test]
    fn frequency_grid_follows_numpy() {
        // Even: 0, 1/4, −2/4, −1/4; odd: 0, 1/4, 2/4, −2/4, −1/4 (divided by n − 1).
        let even: Vec<f64> = (0..4).map(|i| freq(i, 4)).collect();
        assert_eq!(even, vec![0.0, 0.25, -0.5, -0.25]);
        let odd: Vec<f64> = (0..5).map(|i| freq(i, 5)).collect();
        assert_eq!(odd, vec![0.0, 0.25, 0.5, -0.5, -0.25]);
    }
}
