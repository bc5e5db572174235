//! The 216-D descriptor of RIFT2 (Li et al.) on the maximum index map (MIM): per keypoint, a
//! `(2r+1)²` patch of the MIM sampled on a grid rotated by the keypoint angle, shifted relative
//! to its dominant index (the rotation-invariance trick of RIFT2), split into a `grid × grid`
//! cell layout with an `nbin`-bin index histogram per cell.
//!
//! Shapes: MIM row-major `H × W` (values `0..norient` internally); descriptor
//! `grid · grid · nbin` (216 for the defaults), L2-normalised, f32.

/// The most histogram bins a descriptor may have (`norient` is at most 32).
pub const MAX_BINS: usize = 32;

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
/// closed); MATLAB `hist` with centres `1..nbin` (nearest centre, ends open). `nbin` stands
/// for "not counted" (outside the Python edges, or NaN). Branch-free but for NaN.
#[inline(always)]
fn bin_of(v: f64, nbin: usize, python_compat: bool) -> usize {
    if v.is_nan() {
        return nbin;
    }
    if python_compat {
        let top = nbin as f64 + 1.0;
        let b = (floor_i(v - 1.0).max(0) as usize).min(nbin - 1);
        if (1.0..=top).contains(&v) {
            b
        } else {
            nbin
        }
    } else {
        // Centres 1..nbin: the edges are the midpoints 1.5, 2.5, …
        floor_i(v - 0.5).clamp(0, nbin as i64 - 1) as usize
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

/// The descriptor layout shared by every keypoint: which cell each patch row and column falls
/// in, and where each (cell, bin) count goes in the flattened descriptor.
pub struct Describer {
    p: DescParams,
    /// Per patch row, its cell row's first slot in the working histogram.
    row_slot: Vec<usize>,
    /// Per patch column, its cell column's offset in the working histogram.
    col_slot: Vec<usize>,
    /// Descriptor index of each working slot `cell · (nbin + 1) + bin` (`usize::MAX` for the
    /// extra "not counted" bin of each cell).
    out_index: Vec<usize>,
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
        let slots = nbin + 1;
        let mut out_index = vec![usize::MAX; grid * grid * slots];
        for row in 0..grid {
            for col in 0..grid {
                for b in 0..nbin {
                    // Python flattens (cell row, cell col, bin) row-major; MATLAB column-major
                    // over the same axes, i.e. (bin, cell col, cell row).
                    out_index[(row * grid + col) * slots + b] = if p.python_compat {
                        (row * grid + col) * nbin + b
                    } else {
                        b * grid * grid + col * grid + row
                    };
                }
            }
        }
        Describer {
            p,
            row_slot: cell_of.iter().map(|&c| c * grid * slots).collect(),
            col_slot: cell_of.iter().map(|&c| c * slots).collect(),
            out_index,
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
        // Consecutive samples often hit the same bin: counting into four interleaved copies
        // keeps the increments from waiting on each other. Slot `nbin` collects the samples
        // that are not counted.
        let mut dominant = [[0u32; MAX_BINS + 1]; 4];
        for (i, &v) in patch.iter().enumerate() {
            dominant[i & 3][bin_of(v, nbin, compat)] += 1;
        }
        // First maximum, as numpy's argmax and MATLAB's max; MATLAB's index is 1-based.
        let count = |b: usize| dominant.iter().map(|d| d[b]).sum::<u32>();
        let mut idx = 0;
        let mut best = count(0);
        for b in 1..nbin {
            let c = count(b);
            if c > best {
                (idx, best) = (b, c);
            }
        }
        let idx = if compat { idx } else { idx + 1 } as f64;
        let n = nbin as f64;
        let len = self.out_index.len();
        let mut copies = vec![0u32; 4 * len];
        for (line, &row_slot) in patch.chunks_exact(side).zip(&self.row_slot) {
            for (j, (&v, &col_slot)) in line.iter().zip(&self.col_slot).enumerate() {
                let s = v - idx + 1.0;
                // Python wraps s < 0; the MATLAB variant also wraps s = 0 (the 0 → nbin fix:
                // MATLAB itself leaves s = 0 in bin 1). Adding 0 leaves s unchanged.
                let wrap = if compat { s < 0.0 } else { s <= 0.0 };
                let s = s + n * f64::from(u8::from(wrap));
                copies[(j & 3) * len + row_slot + col_slot + bin_of(s, nbin, compat)] += 1;
            }
        }
        let mut hist = vec![0u32; p.grid * p.grid * nbin];
        for (k, &o) in self.out_index.iter().enumerate() {
            if o != usize::MAX {
                hist[o] = copies[k] + copies[len + k] + copies[2 * len + k] + copies[3 * len + k];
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
        assert_eq!(bin_of(0.0, 6, true), 6);
        assert_eq!(bin_of(0.99, 6, true), 6);
        assert_eq!(bin_of(1.0, 6, true), 0);
        assert_eq!(bin_of(7.0, 6, true), 5);
        assert_eq!(bin_of(6.99, 6, true), 5);
        assert_eq!(bin_of(7.01, 6, true), 6);
        assert_eq!(bin_of(f64::NAN, 6, true), 6);
        assert_eq!(bin_of(0.0, 6, false), 0);
        assert_eq!(bin_of(1.49, 6, false), 0);
        assert_eq!(bin_of(1.5, 6, false), 1);
        assert_eq!(bin_of(9.0, 6, false), 5);
        assert_eq!(bin_of(f64::NAN, 6, false), 6);
    }
}
