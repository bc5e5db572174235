//! Keypoint orientation of RIFT2 (Li et al.): a 24-bin gradient-orientation histogram of the
//! normalised phase-congruency map around each keypoint, with one output per histogram peak.
//!
//! Input: the normalised max-moment map `Mn` (row-major `H × W`, f64) and integer keypoints.
//! Output: `(keypoint index, angle in degrees in [0, 360))` pairs, keypoints in input order and
//! peaks in increasing bin order, so a location with several peaks appears consecutively.

use std::f64::consts::PI;

use rayon::prelude::*;

/// Number of orientation histogram bins (15° each).
pub const ORI_BINS: usize = 24;

/// Gradient magnitude and angle bin of every pixel.
pub struct Gradients {
    width: usize,
    height: usize,
    magnitude: Vec<f64>,
    bin: Vec<u8>,
}

/// Sobel gradients (correlation, replicated border) of `map`, with the angle quantised to
/// `round(A · 24 / 360) mod 24` (ties to even as numpy rounds with `python_compat`, else half
/// away from zero as MATLAB does).
pub fn gradients(map: &[f64], w: usize, h: usize, python_compat: bool) -> Gradients {
    let at = |x: isize, y: isize| {
        let x = x.clamp(0, w as isize - 1) as usize;
        let y = y.clamp(0, h as isize - 1) as usize;
        map[y * w + x]
    };
    let mut magnitude = vec![0.0; w * h];
    let mut bin = vec![0u8; w * h];
    magnitude
        .par_chunks_mut(w)
        .zip(bin.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (mag_row, bin_row))| {
            let y = y as isize;
            for x in 0..w as isize {
                let gx = (at(x + 1, y - 1) - at(x - 1, y - 1))
                    + 2.0 * (at(x + 1, y) - at(x - 1, y))
                    + (at(x + 1, y + 1) - at(x - 1, y + 1));
                let gy = (at(x - 1, y + 1) - at(x - 1, y - 1))
                    + 2.0 * (at(x, y + 1) - at(x, y - 1))
                    + (at(x + 1, y + 1) - at(x + 1, y - 1));
                mag_row[x as usize] = (gx * gx + gy * gy).sqrt();
                let mut deg = gy.atan2(gx) * 180.0 / PI;
                if deg < 0.0 {
                    deg += 360.0;
                }
                let b = deg * ORI_BINS as f64 / 360.0;
                let b = if python_compat {
                    b.round_ties_even()
                } else {
                    b.round()
                };
                bin_row[x as usize] = (b as usize % ORI_BINS) as u8;
            }
        });
    Gradients {
        width: w,
        height: h,
        magnitude,
        bin,
    }
}

/// Gaussian (σ = r/3) times the disk mask of the `(2r+1)²` window, row-major.
pub fn window_weights(r: usize, matlab_disk: bool) -> Vec<f64> {
    let side = 2 * r + 1;
    let sigma = r as f64 / 3.0;
    let mut wts = vec![0.0; side * side];
    for i in 0..side {
        let dy = i as isize - r as isize;
        // OpenCV's MORPH_ELLIPSE: row i spans columns c ± round(c·√(1 − dy²/r²)).
        let half = ((r * r) as f64 - (dy * dy) as f64).max(0.0).sqrt();
        let span = half.round_ties_even() as isize;
        for j in 0..side {
            let dx = j as isize - r as isize;
            let inside = if matlab_disk {
                dx * dx + dy * dy <= (r * r) as isize
            } else {
                dx.abs() <= span
            };
            if inside {
                let d2 = (dx * dx + dy * dy) as f64;
                wts[i * side + j] = (-d2 / (2.0 * sigma * sigma)).exp();
            }
        }
    }
    wts
}

/// Whether the keypoint at `(x, y)` keeps its full window: Python port `[r+1, W−r−1]`, MATLAB
/// `[r, W−r−1]` (0-based, both axes).
pub fn fits(x: usize, y: usize, w: usize, h: usize, r: usize, python_compat: bool) -> bool {
    let lo = if python_compat { r + 1 } else { r };
    x >= lo && y >= lo && x + r < w && y + r < h
}

/// Peak angles (degrees) of the smoothed orientation histogram around `(x, y)`.
pub fn peak_angles(
    g: &Gradients,
    weights: &[f64],
    x: usize,
    y: usize,
    r: usize,
    peak_ratio: f64,
) -> Vec<f64> {
    let side = 2 * r + 1;
    let mut hist = [0.0f64; ORI_BINS];
    for i in 0..side {
        let yy = y + i - r;
        if yy >= g.height {
            continue;
        }
        let row = yy * g.width;
        for j in 0..side {
            let xx = x + j - r;
            let wgt = weights[i * side + j];
            if xx >= g.width || wgt == 0.0 {
                continue;
            }
            let b = g.bin[row + xx] as usize;
            hist[b] += g.magnitude[row + xx] * wgt;
        }
    }
    // MATLAB's accumulation loop never visits bin 0. That quirk is not reproduced: it breaks
    // the rotation equivariance of the angle (a 90° rotation moves the skipped bin), and the
    // Python port counts bin 0 as done here.
    let n = ORI_BINS;
    let smooth: Vec<f64> = (0..n)
        .map(|i| {
            let at = |k: isize| hist[(i as isize + k).rem_euclid(n as isize) as usize];
            (at(-2) + at(2)) / 16.0 + 4.0 * (at(-1) + at(1)) / 16.0 + 6.0 * at(0) / 16.0
        })
        .collect();
    let max = smooth.iter().copied().fold(0.0, f64::max);
    let mut out = Vec::new();
    for k in 0..n {
        let prev = smooth[(k + n - 1) % n];
        let next = smooth[(k + 1) % n];
        let c = smooth[k];
        if c > prev && c > next && c > peak_ratio * max {
            let mut b = k as f64 - 1.0 + 0.5 * (prev - next) / (prev + next - 2.0 * c);
            if b < 0.0 {
                b += n as f64;
            } else if b >= n as f64 {
                b -= n as f64;
            }
            out.push(b * 360.0 / n as f64);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ellipse_mask_is_mirror_symmetric_and_full_on_axes() {
        let w = window_weights(48, false);
        let side = 97;
        assert!(w[48 * side] > 0.0 && w[48 * side + 96] > 0.0);
        assert!(w[48] > 0.0 && w[0] == 0.0);
        for i in 0..side {
            for j in 0..side {
                assert_eq!(w[i * side + j], w[(side - 1 - i) * side + j]);
                assert_eq!(w[i * side + j], w[i * side + side - 1 - j]);
            }
        }
    }

    #[test]
    fn border_window_bounds() {
        assert!(!fits(48, 60, 200, 200, 48, true));
        assert!(fits(49, 60, 200, 200, 48, true));
        assert!(fits(48, 60, 200, 200, 48, false));
        assert!(fits(151, 151, 200, 200, 48, true));
        assert!(!fits(152, 151, 200, 200, 48, true));
    }
}
