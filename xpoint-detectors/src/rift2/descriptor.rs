//! The 216-D descriptor of RIFT2 (Li et al.) on the maximum index map (MIM): per keypoint, a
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

/// `floor(v)` for finite `v` of moderate size, without a libm call (baseline x86-64 has no
/// rounding instruction); the result equals `v.floor()`.
#[inline]
fn floor_i(v: f64) -> i64 {
    let t = v as i64;
    t - i64::from(v < t as f64)
}

/// Bilinear sample of the u8 map at `(px, py)` whose floor is `(fx, fy)`, inside
/// `[0, W−2] × [0, H−2]`.
#[inline(always)]
fn bilinear(values: &[u8], w: usize, px: f64, py: f64, fx: i64, fy: i64) -> f64 {
    let (ax, ay) = (px - fx as f64, py - fy as f64);
    let i = fy as usize * w + fx as usize;
    let q = &values[i..i + w + 2];
    let top = f64::from(q[0]) * (1.0 - ax) + f64::from(q[1]) * ax;
    let bottom = f64::from(q[w]) * (1.0 - ax) + f64::from(q[w + 1]) * ax;
    top * (1.0 - ay) + bottom * ay
}

/// Samples the rotated patch of `values` (`w × h`) into `out`: offset `(u, v)` maps to
/// `(x + u cos t − v sin t, y + u sin t + v cos t)`, bilinear; `outside` where the sample's
/// floor falls outside `[0, W−2] × [0, H−2]`; `offset` is added to every inside sample.
/// Row-major `(2r+1)²` with `v` along rows.
#[allow(clippy::too_many_arguments)]
fn rotated_patch(
    values: &[u8],
    w: usize,
    h: usize,
    (x, y): (f64, f64),
    angle_deg: f64,
    r: usize,
    outside: f64,
    offset: f64,
    out: &mut Vec<f64>,
) {
    let (s, c) = angle_deg.to_radians().sin_cos();
    let side = 2 * r + 1;
    let rf = r as f64;
    let (wmax, hmax) = (w as i64 - 2, h as i64 - 2);
    // The samples span the rotated square; with a pixel of slack for rounding, a square whose
    // corners all lie inside needs no per-sample bounds test.
    let reach = rf * (c.abs() + s.abs());
    let inside = x - reach >= 1.0
        && y - reach >= 1.0
        && x + reach <= wmax as f64 - 1.0
        && y + reach <= hmax as f64 - 1.0;
    out.resize(side * side, 0.0);
    for (vi, line) in out.chunks_exact_mut(side).enumerate() {
        let v = vi as f64 - rf;
        let (vs, vc) = (v * s, v * c);
        for (ui, o) in line.iter_mut().enumerate() {
            let u = ui as f64 - rf;
            // The evaluation order of `x + u cos t − v sin t` is kept, so positions are
            // bit-identical to the direct formula.
            let px = x + u * c - vs;
            let py = y + u * s + vc;
            let (fx, fy) = (floor_i(px), floor_i(py));
            *o = if inside || (fx >= 0 && fy >= 0 && fx <= wmax && fy <= hmax) {
                bilinear(values, w, px, py, fx, fy) + offset
            } else {
                outside
            };
        }
    }
}

/// Histogram bin of value `v`: Python `np.histogram` with edges `1, 2, …, nbin + 1` (last bin
/// closed); MATLAB `hist` with centres `1..nbin` (nearest centre, ends open). `None` for NaN
/// (an out-of-image sample) and, in Python, for values outside the edges.
fn bin_of(v: f64, nbin: usize, python_compat: bool) -> Option<usize> {
    if v.is_nan() {
        return None;
    }
    if python_compat {
        let top = nbin as f64 + 1.0;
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

/// The descriptor layout shared by every keypoint: where each patch row's and column's cell
/// lives in the flattened descriptor.
pub struct Describer {
    p: DescParams,
    /// Per patch row, the offset of its cell row.
    row_off: Vec<usize>,
    /// Per patch column, the offset of its cell column.
    col_off: Vec<usize>,
    /// Distance between successive bins of one cell.
    bin_stride: usize,
}

impl Describer {
    /// The layout for these settings.
    pub fn new(p: DescParams) -> Self {
        let side = 2 * p.radius + 1;
        let (grid, nbin) = (p.grid, p.nbin);
        let bounds = cell_bounds(side, grid, p.python_compat);
        let mut cell_of = vec![0usize; side];
        for c in 0..grid {
            cell_of[bounds[c]..bounds[c + 1]].fill(c);
        }
        // Python flattens (cell row, cell col, bin) row-major; MATLAB column-major over the
        // same axes, i.e. (bin, cell col, cell row).
        let (row_stride, col_stride, bin_stride) = if p.python_compat {
            (grid * nbin, nbin, 1)
        } else {
            (1, grid, grid * grid)
        };
        Describer {
            p,
            row_off: cell_of.iter().map(|&c| c * row_stride).collect(),
            col_off: cell_of.iter().map(|&c| c * col_stride).collect(),
            bin_stride,
        }
    }

    /// The descriptor of one oriented keypoint, L2-normalised (all zeros if the histogram is
    /// empty). `mim` holds values `0..nbin`; `patch` is scratch space.
    #[allow(clippy::too_many_arguments)]
    pub fn describe(
        &self,
        mim: &[u8],
        w: usize,
        h: usize,
        x: f64,
        y: f64,
        angle_deg: f64,
        patch: &mut Vec<f64>,
    ) -> Vec<f32> {
        let p = &self.p;
        let side = 2 * p.radius + 1;
        let (nbin, compat) = (p.nbin, p.python_compat);
        // The Python port reads out-of-image samples as index 0 (which its histograms then
        // mostly ignore); the MATLAB variant uses 1-based indices and leaves such samples out
        // (NaN).
        let (outside, offset) = if compat { (0.0, 0.0) } else { (f64::NAN, 1.0) };
        rotated_patch(
            mim,
            w,
            h,
            (x, y),
            angle_deg,
            p.radius,
            outside,
            offset,
            patch,
        );
        let mut dominant = vec![0usize; nbin];
        for &v in patch.iter() {
            if let Some(b) = bin_of(v, nbin, compat) {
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
        let idx = if compat { idx } else { idx + 1 } as f64;
        let n = nbin as f64;
        let mut hist = vec![0u32; p.grid * p.grid * nbin];
        for (line, &row_off) in patch.chunks_exact(side).zip(&self.row_off) {
            for (&v, &col_off) in line.iter().zip(&self.col_off) {
                let mut s = v - idx + 1.0;
                if compat {
                    if s < 0.0 {
                        s += n;
                    }
                } else if s <= 0.0 {
                    // The 0 → nbin wrap fix: MATLAB wraps only s < 0, leaving s = 0 in bin 1.
                    s += n;
                }
                if let Some(b) = bin_of(s, nbin, compat) {
                    hist[row_off + col_off + b * self.bin_stride] += 1;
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
        assert_eq!(bin_of(0.99, 6, true), None);
        assert_eq!(bin_of(1.0, 6, true), Some(0));
        assert_eq!(bin_of(7.0, 6, true), Some(5));
        assert_eq!(bin_of(6.99, 6, true), Some(5));
        assert_eq!(bin_of(7.01, 6, true), None);
        assert_eq!(bin_of(f64::NAN, 6, true), None);
        assert_eq!(bin_of(0.0, 6, false), Some(0));
        assert_eq!(bin_of(1.49, 6, false), Some(0));
        assert_eq!(bin_of(1.5, 6, false), Some(1));
        assert_eq!(bin_of(9.0, 6, false), Some(5));
        assert_eq!(bin_of(f64::NAN, 6, false), None);
    }
}
