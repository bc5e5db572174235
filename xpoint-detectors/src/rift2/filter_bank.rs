//! The log-Gabor filter bank of RIFT2's phase congruency (Li et al., RIFT2; Kovesi's
//! `phasecong3`): per scale a radial log-Gabor × low-pass, per orientation an angular spread,
//! on the ifftshifted frequency grid of one image size `H × W`, cached by size.
//!
//! Layouts: "natural" is row-major `H × W` (a line = fixed row frequency), "transposed" is
//! `W × H` (a line = fixed column frequency).

use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use xpoint_core::pool::Pool;

use super::phase_congruency::{Cplx, PcParams};

/// The angular part of one orientation, stored in the layout whose lines hold more zeros.
pub(crate) struct OrientFilter {
    /// True: lines are columns (`W × H`, fixed column frequency); false: rows (`H × W`).
    pub(crate) transposed: bool,
    /// Angular spread in that layout.
    pub(crate) spread: Vec<f64>,
    /// Lines (of that layout) on which the spread is zero everywhere: their first inverse
    /// pass is skipped. The 120° wedge of each orientation empties about half of them.
    pub(crate) zero_lines: Vec<bool>,
}

/// Radial and angular filter parts for one image size.
pub(crate) struct FilterBank {
    /// Log-Gabor × low-pass / (H·W) per scale, natural (`H × W`) layout.
    pub(crate) radial_n: Vec<Vec<f64>>,
    /// The same in the transposed (`W × H`) layout.
    pub(crate) radial_t: Vec<Vec<f64>>,
    pub(crate) orient: Vec<OrientFilter>,
    pub(crate) fft_w: Arc<dyn Fft<f64>>,
    pub(crate) fft_h: Arc<dyn Fft<f64>>,
    pub(crate) ifft_w: Arc<dyn Fft<f64>>,
    pub(crate) ifft_h: Arc<dyn Fft<f64>>,
    /// Scratch length that serves every plan above.
    pub(crate) fft_scratch_len: usize,
    /// Work buffers of earlier runs on this size, reused so that a run neither allocates nor
    /// touches fresh pages (each response is `H·W` complex values: 5 MB at 640×512); one per
    /// orientation running at once.
    pub(crate) workspaces: Pool<Workspace>,
    /// `H·W` maps of earlier runs (per orientation: energy, frequency spread and amplitude).
    pub(crate) maps: Pool<Vec<f64>>,
}

/// The buffers of one orientation's phase congruency: the first-pass lines of every scale,
/// one block of second-pass lines per scale, the FFT scratch and the smallest scale's
/// amplitude (for the noise estimate's median).
#[derive(Default)]
pub(crate) struct Workspace {
    pub(crate) lines: Vec<Vec<Cplx>>,
    pub(crate) block: Vec<Cplx>,
    pub(crate) fft: Vec<Cplx>,
    pub(crate) a0: Vec<f64>,
}

type BankKey = (usize, usize, [u64; 3], usize, usize);

fn bank_cache() -> &'static Mutex<HashMap<BankKey, Arc<FilterBank>>> {
    static CACHE: OnceLock<Mutex<HashMap<BankKey, Arc<FilterBank>>>> = OnceLock::new();
    CACHE.get_or_init(|| Mutex::new(HashMap::new()))
}

/// The filter bank for this size, built once and cached (a few sizes at most are kept).
pub(crate) fn filter_bank(w: usize, h: usize, p: &PcParams) -> Arc<FilterBank> {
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
    let denom = if n.is_multiple_of(2) {
        n
    } else {
        (n - 1).max(1)
    };
    k / denom as f64
}

fn zero_lines(v: &[f64], len: usize) -> Vec<bool> {
    v.chunks(len)
        .map(|line| line.iter().all(|&x| x == 0.0))
        .collect()
}

fn build_bank(w: usize, h: usize, p: &PcParams) -> FilterBank {
    let n = w * h;
    // Built once per image size, but inside `register`'s time: every per-pixel pass runs
    // on all cores.
    let mut radius = vec![0.0; n];
    let mut theta = vec![0.0; n];
    radius
        .par_chunks_mut(w)
        .zip(theta.par_chunks_mut(w))
        .enumerate()
        .for_each(|(iy, (r_row, t_row))| {
            let fy = freq(iy, h);
            for (ix, (r, t)) in r_row.iter_mut().zip(t_row.iter_mut()).enumerate() {
                let fx = freq(ix, w);
                *r = (fx * fx + fy * fy).sqrt();
                *t = (-fy).atan2(fx);
            }
        });
    let lowpass: Vec<f64> = radius
        .par_iter()
        .map(|&r| 1.0 / (1.0 + (r / 0.45).powi(30)))
        .collect();
    radius[0] = 1.0;
    // ln(r / f0) = ln r − ln f0: one logarithm per frequency serves every scale.
    let ln_r: Vec<f64> = radius.par_iter().map(|&r| r.ln()).collect();
    let log_sigma2 = 2.0 * p.sigma_onf.ln().powi(2);
    // The inverse FFT's 1/(H·W) is folded into the radial part.
    let norm = 1.0 / n as f64;
    let radial_n: Vec<Vec<f64>> = (0..p.nscale)
        .into_par_iter()
        .map(|s| {
            let ln_f0 = (1.0 / (p.min_wavelength * p.mult.powi(s as i32))).ln();
            let mut g: Vec<f64> = ln_r
                .iter()
                .zip(&lowpass)
                .map(|(&lr, &lp)| (-(lr - ln_f0).powi(2) / log_sigma2).exp() * lp * norm)
                .collect();
            g[0] = 0.0;
            g
        })
        .collect();
    let radial_t = radial_n
        .par_iter()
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
            let spread: Vec<f64> = theta
                .iter()
                .map(|&t| {
                    // Angular distance to the orientation, wrapped to [0, π].
                    let mut d = (t - phi).abs();
                    if d > PI {
                        d = 2.0 * PI - d;
                    }
                    let dtheta = d * p.norient as f64 / 2.0;
                    // cos π + 1 = 0 exactly: the wedge's outside needs no cosine.
                    if dtheta >= PI {
                        0.0
                    } else {
                        (dtheta.cos() + 1.0) / 2.0
                    }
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
    let plans = [
        planner.plan_fft_forward(w),
        planner.plan_fft_forward(h),
        planner.plan_fft_inverse(w),
        planner.plan_fft_inverse(h),
    ];
    let fft_scratch_len = plans
        .iter()
        .map(|f| f.get_inplace_scratch_len())
        .max()
        .unwrap_or(0);
    let [fft_w, fft_h, ifft_w, ifft_h] = plans;
    FilterBank {
        radial_n,
        radial_t,
        orient,
        fft_w,
        fft_h,
        ifft_w,
        ifft_h,
        fft_scratch_len,
        workspaces: Pool::new(p.norient),
        maps: Pool::new(3 * p.norient),
    }
}

/// Transposes a `rows × cols` row-major buffer into `cols × rows`, in cache-friendly tiles
/// (each tile's source lines stay in L1 while its output runs are written in order).
pub(crate) fn transpose<T: Copy>(src: &[T], dst: &mut [T], rows: usize, cols: usize) {
    const TILE: usize = 16;
    let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
    for r0 in (0..rows).step_by(TILE) {
        let r1 = (r0 + TILE).min(rows);
        for c0 in (0..cols).step_by(TILE) {
            for c in c0..(c0 + TILE).min(cols) {
                let out = &mut dst[c * rows + r0..c * rows + r1];
                for (k, o) in out.iter_mut().enumerate() {
                    *o = src[(r0 + k) * cols + c];
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn frequency_grid_follows_numpy() {
        // Even: 0, 1/4, −2/4, −1/4; odd: 0, 1/4, 2/4, −2/4, −1/4 (divided by n − 1).
        let even: Vec<f64> = (0..4).map(|i| freq(i, 4)).collect();
        assert_eq!(even, vec![0.0, 0.25, -0.5, -0.25]);
        let odd: Vec<f64> = (0..5).map(|i| freq(i, 5)).collect();
        assert_eq!(odd, vec![0.0, 0.25, 0.5, -0.5, -0.25]);
    }

    #[test]
    fn transpose_round_trips() {
        let src: Vec<u32> = (0..35).collect();
        let mut t = vec![0; 35];
        let mut back = vec![0; 35];
        transpose(&src, &mut t, 5, 7);
        assert_eq!(t[1], src[7]);
        transpose(&t, &mut back, 7, 5);
        assert_eq!(back, src);
    }
}
