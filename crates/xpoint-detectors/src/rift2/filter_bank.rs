//! The log-Gabor filter bank of RIFT2's phase congruency (Li et al., RIFT2; Kovesi's
//! `phasecong3`): per scale a radial log-Gabor × low-pass, per orientation an angular spread,
//! on the ifftshifted frequency grid of one image size `H × W`, cached by size.
//!
//! Layouts: "natural" is row-major `H × W` (a line = fixed row frequency), "transposed" is
//! `W × H` (a line = fixed column frequency).
//!
//! The radial part depends only on `|f|`, and the grid's frequencies come in `±` pairs
//! (`freq(n − i) = −freq(i)` exactly), so it is stored folded: `(H/2 + 1) × (W/2 + 1)`, a
//! sixteenth of the two full layouts it replaces, computed once per distinct value.

use std::collections::HashMap;
use std::f64::consts::PI;
use std::sync::{Arc, Mutex, OnceLock};

use rayon::prelude::*;
use rustfft::{Fft, FftPlanner};
use xpoint_kernels::pool::Pool;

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

impl OrientFilter {
    /// The number of lines whose first pass runs.
    pub(crate) fn used_lines(&self) -> usize {
        self.zero_lines.iter().filter(|&&z| !z).count()
    }
}

/// Radial and angular filter parts for one image size.
pub(crate) struct FilterBank {
    /// Log-Gabor × low-pass / (H·W) per scale, folded for natural lines: `(H/2 + 1) ×
    /// (W/2 + 1)`, row `fold(y)` holds entry `fold(x)` (see [`folded_line`]).
    pub(crate) radial_n: Vec<Vec<f64>>,
    /// The same folded for transposed lines: `(W/2 + 1) × (H/2 + 1)`.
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
    /// `H·W` spectra of earlier runs (the image's, in both layouts).
    pub(crate) spectra: Pool<Vec<Cplx>>,
}

impl FilterBank {
    /// Bytes held by the filter parts.
    pub(crate) fn bytes(&self) -> usize {
        let parts = self.radial_n.iter().chain(&self.radial_t);
        let orient = self
            .orient
            .iter()
            .map(|o| o.spread.len() * 8 + o.zero_lines.len());
        parts.map(|v| v.len() * 8).sum::<usize>() + orient.sum::<usize>()
    }
}

/// The buffers of one orientation's phase congruency: the first-pass lines of all scales
/// (tiled) and the line being transformed, one block of second-pass lines per scale, the FFT
/// scratch and the smallest scale's amplitude (for the noise estimate's median).
#[derive(Default)]
pub(crate) struct Workspace {
    pub(crate) first: Vec<Cplx>,
    pub(crate) line: Vec<Cplx>,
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

/// The index of the same `|frequency|` among `0..=n/2`: entries above `n/2` mirror to `n − i`.
pub(crate) fn fold(i: usize, n: usize) -> usize {
    if i > n / 2 {
        n - i
    } else {
        i
    }
}

/// `out[i] = spectrum[i] · (g[fold(i)] · spread[i])` along one line of length `out.len()`,
/// where `g` is that line's folded radial row (`len/2 + 1` entries).
pub(crate) fn folded_line(out: &mut [Cplx], spectrum: &[Cplx], g: &[f64], spread: &[f64]) {
    let len = out.len();
    let half = len / 2 + 1;
    let (lo, hi) = out.split_at_mut(half.min(len));
    for ((v, &f), (&g, &a)) in lo.iter_mut().zip(spectrum).zip(g.iter().zip(spread)) {
        *v = f * (g * a);
    }
    // Entry `i > len/2` takes `g[len − i]`: `g[1..=len − half]` read backwards.
    let mirrored = g[1..=len - lo.len()].iter().rev();
    let tail = spectrum[lo.len()..].iter().zip(&spread[lo.len()..]);
    for ((v, (&f, &a)), &g) in hi.iter_mut().zip(tail).zip(mirrored) {
        *v = f * (g * a);
    }
}

/// The raised-cosine angular offset `Δθ · norient / 2` of frequency angle `t` from
/// orientation `phi` (distance wrapped to `[0, π]`); the spread is zero from `π` on.
fn angular_offset(t: f64, phi: f64, norient: f64) -> f64 {
    let mut d = (t - phi).abs();
    if d > PI {
        d = 2.0 * PI - d;
    }
    d * norient / 2.0
}

/// The angular spread `(cos Δθ + 1) / 2` at offset `dtheta`.
fn spread_value(dtheta: f64) -> f64 {
    // cos π + 1 = 0 exactly: the wedge's outside needs no cosine.
    if dtheta >= PI {
        0.0
    } else {
        (dtheta.cos() + 1.0) / 2.0
    }
}

/// Whether the spread at `dtheta` is non-zero, with a cosine only right at the wedge's edge
/// (where `cos Δθ + 1` can round to 0).
fn spread_nonzero(dtheta: f64) -> bool {
    dtheta < PI && (dtheta < PI - 1e-3 || spread_value(dtheta) != 0.0)
}

/// The angular part of orientation `o` in the layout whose all-zero lines save more work.
/// `theta` holds the frequency angles in the natural layout.
fn orient_filter(theta: &[f64], (w, h): (usize, usize), o: usize, p: &PcParams) -> OrientFilter {
    let phi = o as f64 * PI / p.norient as f64;
    let norient = p.norient as f64;
    let mut row_used = vec![false; h];
    let mut col_used = vec![false; w];
    for (row, used) in theta.chunks_exact(w).zip(row_used.iter_mut()) {
        for (&t, c) in row.iter().zip(col_used.iter_mut()) {
            let nz = spread_nonzero(angular_offset(t, phi, norient));
            *used |= nz;
            *c |= nz;
        }
    }
    let zero_n: Vec<bool> = row_used.iter().map(|u| !u).collect();
    let zero_t: Vec<bool> = col_used.iter().map(|u| !u).collect();
    // Skipped work is (zero lines) × (line length) in either layout.
    let saved_n = zero_n.iter().filter(|&&z| z).count() * w;
    let saved_t = zero_t.iter().filter(|&&z| z).count() * h;
    let transposed = saved_t >= saved_n;
    let (zero_lines, len) = if transposed { (zero_t, h) } else { (zero_n, w) };
    // Zero lines are never read, so their (zeroed, untouched) pages are never faulted in.
    let mut spread = vec![0.0; w * h];
    for (l, (line, &zero)) in spread.chunks_exact_mut(len).zip(&zero_lines).enumerate() {
        if zero {
            continue;
        }
        // Line `l` is column `l` of the natural grid in the transposed layout, else row `l`
        // (a column's angles are read with a stride: its cache lines serve the next columns).
        let (start, step) = if transposed { (l, w) } else { (l * w, 1) };
        for (k, v) in line.iter_mut().enumerate() {
            *v = spread_value(angular_offset(theta[start + k * step], phi, norient));
        }
    }
    OrientFilter {
        transposed,
        spread,
        zero_lines,
    }
}

/// Log-Gabor × low-pass / (H·W) of every scale on the folded natural grid: `(h/2 + 1) ×
/// (w/2 + 1)` entries, entry `(a, b)` at frequencies `(fy, fx) = (freq(a, h), freq(b, w))`.
fn folded_radial(w: usize, h: usize, p: &PcParams) -> Vec<Vec<f64>> {
    let (rows, cols) = (h / 2 + 1, w / 2 + 1);
    let mut ln_r = vec![0.0; rows * cols];
    let mut lowpass = vec![0.0; rows * cols];
    for (a, (lr, lp)) in ln_r
        .chunks_exact_mut(cols)
        .zip(lowpass.chunks_exact_mut(cols))
        .enumerate()
    {
        let fa = freq(a, h);
        for (b, (lr, lp)) in lr.iter_mut().zip(lp.iter_mut()).enumerate() {
            let fb = freq(b, w);
            // The same sum of squares, in the same order, as a full grid would take (x first).
            let r = (fb * fb + fa * fa).sqrt();
            *lp = 1.0 / (1.0 + (r / 0.45).powi(30));
            // ln(r / f0) = ln r − ln f0: one logarithm per frequency serves every scale.
            *lr = if a == 0 && b == 0 { 0.0 } else { r.ln() };
        }
    }
    let log_sigma2 = 2.0 * p.sigma_onf.ln().powi(2);
    // The inverse FFT's 1/(H·W) is folded into the radial part.
    let norm = 1.0 / (w * h) as f64;
    (0..p.nscale)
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
        .collect()
}

pub(crate) fn build_bank(w: usize, h: usize, p: &PcParams) -> FilterBank {
    let n = w * h;
    // Built once per image size, but inside `register`'s time: the parts run on all cores,
    // the radial part beside the angular ones.
    let angular = || {
        let mut theta = vec![0.0; n];
        theta.par_chunks_mut(w).enumerate().for_each(|(iy, row)| {
            let fy = freq(iy, h);
            for (ix, t) in row.iter_mut().enumerate() {
                *t = (-fy).atan2(freq(ix, w));
            }
        });
        (0..p.norient)
            .into_par_iter()
            .map(|o| orient_filter(&theta, (w, h), o, p))
            .collect()
    };
    let radial = || {
        let radial_n = folded_radial(w, h, p);
        let (qw, qh) = (w / 2 + 1, h / 2 + 1);
        let radial_t: Vec<Vec<f64>> = radial_n
            .iter()
            .map(|g| {
                let mut t = vec![0.0; g.len()];
                transpose(g, &mut t, qh, qw);
                t
            })
            .collect();
        (radial_n, radial_t)
    };
    let ((radial_n, radial_t), orient) = rayon::join(radial, angular);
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
        spectra: Pool::new(2),
    }
}

/// Transposes a `rows × cols` row-major buffer into `cols × rows`, in cache-friendly tiles
/// (each tile's source lines stay in L1 while its output runs are written in order), bands of
/// output lines in parallel.
pub(crate) fn transpose<T: Copy + Send + Sync>(src: &[T], dst: &mut [T], rows: usize, cols: usize) {
    const TILE: usize = 16;
    if rows == 0 || cols == 0 {
        return;
    }
    let (src, dst) = (&src[..rows * cols], &mut dst[..rows * cols]);
    dst.par_chunks_mut(TILE * rows)
        .enumerate()
        .for_each(|(band, out_lines)| {
            let c0 = band * TILE;
            for r0 in (0..rows).step_by(TILE) {
                let r1 = (r0 + TILE).min(rows);
                for (dc, line) in out_lines.chunks_exact_mut(rows).enumerate() {
                    let c = c0 + dc;
                    for (k, o) in line[r0..r1].iter_mut().enumerate() {
                        *o = src[(r0 + k) * cols + c];
                    }
                }
            }
        });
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

    /// The full-grid construction the folded and single-layout bank replaces.
    fn full_grid(w: usize, h: usize, p: &PcParams) -> (Vec<Vec<f64>>, Vec<Vec<f64>>) {
        let n = w * h;
        let (mut radius, mut theta) = (vec![0.0; n], vec![0.0; n]);
        for iy in 0..h {
            for ix in 0..w {
                let (fx, fy) = (freq(ix, w), freq(iy, h));
                radius[iy * w + ix] = (fx * fx + fy * fy).sqrt();
                theta[iy * w + ix] = (-fy).atan2(fx);
            }
        }
        let lowpass: Vec<f64> = radius
            .iter()
            .map(|&r| 1.0 / (1.0 + (r / 0.45).powi(30)))
            .collect();
        radius[0] = 1.0;
        let log_sigma2 = 2.0 * p.sigma_onf.ln().powi(2);
        let radial = (0..p.nscale)
            .map(|s| {
                let ln_f0 = (1.0 / (p.min_wavelength * p.mult.powi(s as i32))).ln();
                let mut g: Vec<f64> = radius
                    .iter()
                    .zip(&lowpass)
                    .map(|(&r, &lp)| {
                        (-(r.ln() - ln_f0).powi(2) / log_sigma2).exp() * lp * (1.0 / n as f64)
                    })
                    .collect();
                g[0] = 0.0;
                g
            })
            .collect();
        let spreads = (0..p.norient)
            .map(|o| {
                let phi = o as f64 * PI / p.norient as f64;
                theta
                    .iter()
                    .map(|&t| spread_value(angular_offset(t, phi, p.norient as f64)))
                    .collect()
            })
            .collect();
        (radial, spreads)
    }

    #[test]
    fn folded_bank_reproduces_the_full_grid() {
        let p = PcParams {
            nscale: 4,
            norient: 6,
            min_wavelength: 3.0,
            mult: 1.6,
            sigma_onf: 0.75,
            g: 3.0,
            k: 1.0,
            cut_off: 0.5,
        };
        for (w, h) in [(16, 12), (15, 9), (1, 7), (10, 1), (33, 20)] {
            let bank = build_bank(w, h, &p);
            let (radial, spreads) = full_grid(w, h, &p);
            for (o, (of, full)) in bank.orient.iter().zip(&spreads).enumerate() {
                let (len, lines) = if of.transposed { (h, w) } else { (w, h) };
                let mut layout = full.clone();
                if of.transposed {
                    transpose(full, &mut layout, h, w);
                }
                for (l, zero) in of.zero_lines.iter().enumerate() {
                    let line = &layout[l * len..(l + 1) * len];
                    assert_eq!(*zero, line.iter().all(|&v| v == 0.0), "{w}x{h} o{o} l{l}");
                    if !zero {
                        assert_eq!(&of.spread[l * len..(l + 1) * len], line, "{w}x{h} o{o}");
                    }
                }
                // Each line of the radial part, unfolded through a unit spectrum and spread.
                for (s, full) in radial.iter().enumerate() {
                    let mut full_s = full.clone();
                    let folded = if of.transposed {
                        transpose(full, &mut full_s, h, w);
                        &bank.radial_t[s]
                    } else {
                        &bank.radial_n[s]
                    };
                    let half = len / 2 + 1;
                    let ones = vec![Cplx::new(1.0, 0.0); len];
                    let mut out = vec![Cplx::default(); len];
                    for l in 0..lines {
                        let g = &folded[fold(l, lines) * half..][..half];
                        folded_line(&mut out, &ones, g, &vec![1.0; len]);
                        let want: Vec<Cplx> = full_s[l * len..(l + 1) * len]
                            .iter()
                            .map(|&v| Cplx::new(v, 0.0))
                            .collect();
                        assert_eq!(out, want, "{w}x{h} s{s} line {l}");
                    }
                }
            }
        }
    }

    #[test]
    fn fold_pairs_opposite_frequencies() {
        for n in 1..12 {
            for i in 0..n {
                let f = fold(i, n);
                assert!(f <= n / 2);
                assert_eq!(freq(f, n).abs(), freq(i, n).abs(), "n {n} i {i}");
            }
        }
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
        // Several parallel bands of output lines, with partial tiles in both directions.
        for (rows, cols) in [(37, 50), (50, 37), (16, 33), (1, 40), (40, 1)] {
            let src: Vec<u32> = (0..(rows * cols) as u32).collect();
            let mut t = vec![0; rows * cols];
            transpose(&src, &mut t, rows, cols);
            for r in 0..rows {
                for c in 0..cols {
                    assert_eq!(
                        t[c * rows + r],
                        src[r * cols + c],
                        "{rows}x{cols} ({r}, {c})"
                    );
                }
            }
        }
    }
}
