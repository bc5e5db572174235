//! The maximum index map (MIM) and the 216-D descriptor of RIFT2 (Li et al.): per keypoint, a
//! `(2r+1)²` patch of the MIM sampled on a grid rotated by the keypoint angle, shifted relative
//! to its dominant index (the rotation-invariance trick of RIFT2), split into a `grid × grid`
//! cell layout with an `nbin`-bin index histogram per cell.
//!
//! Shapes: MIM row-major `H × W` (values `0..norient` internally); descriptor
//! `grid · grid · nbin` (216 for the defaults), L2-normalised, f32.

/// Descriptor settings shared by every keypoint.
#[derive(Clone, Copy, Debug)]
pub struct DescParams {
    /// Patch radius `r` (the patch is `(2r+1)²`).
    pub radius: usize,
    /// Cells per patch side.
    pub grid: usize,
    /// Histogram bins (= number of orientations).
    pub nbin: usize,
    /// Reproduce the Python port (0-based values with 1-based histogram edges, banker's cell
    /// boundaries, row-major flattening) instead of the MATLAB original.
    pub python_compat: bool,
}

/// The maximum index map: per pixel, the orientation with the largest amplitude summed over
/// scales (ties → lowest index). Values `0..norient`.
pub fn maximum_index_map(amplitude: &[Vec<f64>], n: usize) -> Vec<u8> {
    let mut mim = vec![0u8; n];
    for (i, m) in mim.iter_mut().enumerate() {
        let mut best = f64::NEG_INFINITY;
        for (o, a) in amplitude.iter().enumerate() {
            if a[i] > best {
                best = a[i];
                *m = o as u8;
            }
        }
    }
    mim
}

/// `floor(v)` for finite `v` of moderate size, without a libm call (baseline x86-64 has no
/// rounding instruction); the result equals `v.floor()`.
#[inline]
fn floor_i(v: f64) -> i64 {
    let t = v as i64;
    t - i64::from(v < t as f64)
}

/// Samples the rotated patch of `values` (`w × h`) into `out`: offset `(u, v)` maps to
/// `(x + u cos t − v sin t, y + u sin t + v cos t)`, bilinear; `outside` where the sample's
/// floor falls outside `[0, W−2] × [0, H−2]`. Row-major `(2r+1)²` with `v` along rows.
#[allow(clippy::too_many_arguments)]
fn rotated_patch(
    values: &[f64],
    w: usize,
    h: usize,
    (x, y): (f64, f64),
    angle_deg: f64,
    r: usize,
    outside: f64,
    out: &mut Vec<f64>,
) {
    let (s, c) = angle_deg.to_radians().sin_cos();
    let side = 2 * r + 1;
    let (wmax, hmax) = (w as i64 - 2, h as i64 - 2);
    // Per-column terms u·cos t and u·sin t; the sums below keep the evaluation order of
    // `x + u cos t − v sin t`, so positions are bit-identical to the direct formula.
    let cols: Vec<(f64, f64)> = (0..side)
        .map(|ui| {
            let u = ui as f64 - r as f64;
            (u * c, u * s)
        })
        .collect();
    out.clear();
    out.reserve(side * side);
    for vi in 0..side {
        let v = vi as f64 - r as f64;
        let (vs, vc) = (v * s, v * c);
        out.extend(cols.iter().map(|&(uc, us)| {
            let px = x + uc - vs;
            let py = y + us + vc;
            let (fx, fy) = (floor_i(px), floor_i(py));
            if fx < 0 || fy < 0 || fx > wmax || fy > hmax {
                return outside;
            }
            let (ax, ay) = (px - fx as f64, py - fy as f64);
            let i = fy as usize * w + fx as usize;
            let top = values[i] * (1.0 - ax) + values[i + 1] * ax;
            let bottom = values[i + w] * (1.0 - ax) + values[i + w + 1] * ax;
            top * (1.0 - ay) + bottom * ay
        }));
    }
}

/// Histogram bin of value `v`: Python `np.histogram` with edges `1, 2, …, nbin + 1` (last bin
/// closed); MATLAB `hist` with centres `1..nbin` (nearest centre, ends open).
fn bin_of(v: f64, nbin: usize, python_compat: bool) -> Option<usize> {
    let top = nbin as f64 + 1.0;
    if python_compat {
        if !(1.0..=top).contains(&v) {
            return None;
        }
        Some(((v - 1.0) as usize).min(nbin - 1))
    } else {
        // Centres 1..nbin: the edges are the midpoints 1.5, 2.5, …
        Some(floor_i(v - 0.5).clamp(0, nbin as i64 - 1) as usize)
    }
}

/// Cell boundaries along one side: `round(j · side / grid)`, banker's rounding in the Python
/// port, half away from zero in MATLAB.
fn cell_bounds(side: usize, grid: usize, python_compat: bool) -> Vec<usize> {
    (0..=grid)
        .map(|j| {
            let v = j as f64 * side as f64 / grid as f64;
            if python_compat {
                v.round_ties_even() as usize
            } else {
                v.round() as usize
            }
        })
        .collect()
}

/// The descriptor of one oriented keypoint, L2-normalised (all zeros if the histogram is
/// empty). `mim` holds values `0..nbin`.
pub fn describe(
    mim: &[f64],
    w: usize,
    h: usize,
    x: f64,
    y: f64,
    angle_deg: f64,
    p: &DescParams,
) -> Vec<f32> {
    let r = p.radius;
    let side = 2 * r + 1;
    let nbin = p.nbin;
    // The Python port reads out-of-image samples as index 0 (which its histograms then mostly
    // ignore); the MATLAB variant uses 1-based indices and leaves such samples out (NaN).
    let mut patch = Vec::with_capacity(side * side);
    let outside = if p.python_compat { 0.0 } else { f64::NAN };
    rotated_patch(mim, w, h, (x, y), angle_deg, r, outside, &mut patch);
    if !p.python_compat {
        for v in &mut patch {
            *v += 1.0;
        }
    }
    let mut dominant = vec![0usize; nbin];
    for &v in &patch {
        if v.is_nan() {
            continue;
        }
        if let Some(b) = bin_of(v, nbin, p.python_compat) {
            dominant[b] += 1;
        }
    }
    // First maximum, as numpy's argmax and MATLAB's max; MATLAB's index is 1-based.
    let mut idx = 0;
    for (b, &c) in dominant.iter().enumerate() {
        if c > dominant[idx] {
            idx = b;
        }
    }
    let idx = if p.python_compat { idx } else { idx + 1 } as f64;
    let n = nbin as f64;
    let bounds = cell_bounds(side, p.grid, p.python_compat);
    let mut cell_of = vec![0usize; side];
    for c in 0..p.grid {
        cell_of[bounds[c]..bounds[c + 1]].fill(c);
    }
    let grid = p.grid;
    // Offsets of the cell column in the flattened descriptor: Python (cell row, cell col, bin)
    // row-major; MATLAB column-major over the same axes, i.e. (bin, cell col, cell row).
    let col_off: Vec<usize> = cell_of
        .iter()
        .map(|&col| {
            if p.python_compat {
                col * nbin
            } else {
                col * grid
            }
        })
        .collect();
    let (row_stride, bin_stride) = if p.python_compat {
        (grid * nbin, 1)
    } else {
        (1, grid * grid)
    };
    let mut hist = vec![0u32; grid * grid * nbin];
    for (vi, line) in patch.chunks_exact(side).enumerate() {
        let base = cell_of[vi] * row_stride;
        for (&v, &co) in line.iter().zip(&col_off) {
            if v.is_nan() {
                continue;
            }
            let mut s = v - idx + 1.0;
            if p.python_compat {
                if s < 0.0 {
                    s += n;
                }
            } else if s <= 0.0 {
                // The 0 → nbin wrap fix: MATLAB wraps only s < 0, leaving s = 0 in bin 1.
                s += n;
            }
            if let Some(b) = bin_of(s, nbin, p.python_compat) {
                hist[base + co + b * bin_stride] += 1;
            }
        }
    }
    let norm = hist
        .iter()
        .map(|&v| f64::from(v).powi(2))
        .sum::<f64>()
        .sqrt();
    if norm > 0.0 {
        hist.iter().map(|&v| (f64::from(v) / norm) as f32).collect()
    } else {
        vec![0.0; hist.len()]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_cell_bounds_use_bankers_rounding() {
        assert_eq!(cell_bounds(97, 6, true), vec![0, 16, 32, 48, 65, 81, 97]);
        assert_eq!(cell_bounds(97, 6, false), vec![0, 16, 32, 49, 65, 81, 97]);
    }

    #[test]
    fn histogram_bins() {
        assert_eq!(bin_of(0.0, 6, true), None);
        assert_eq!(bin_of(1.0, 6, true), Some(0));
        assert_eq!(bin_of(7.0, 6, true), Some(5));
        assert_eq!(bin_of(6.99, 6, true), Some(5));
        assert_eq!(bin_of(0.0, 6, false), Some(0));
        assert_eq!(bin_of(1.49, 6, false), Some(0));
        assert_eq!(bin_of(1.5, 6, false), Some(1));
        assert_eq!(bin_of(9.0, 6, false), Some(5));
    }
}
