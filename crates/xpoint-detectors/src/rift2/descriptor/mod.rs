//! The 216-D descriptor of RIFT2 (Li et al.) on the maximum index map (MIM): per keypoint, a
//! `(2r+1)²` patch of the MIM sampled on a grid rotated by the keypoint angle, shifted relative
//! to its dominant index (the rotation-invariance trick of RIFT2), split into a `grid × grid`
//! cell layout with an `nbin`-bin index histogram per cell.
//!
//! Shapes: MIM row-major `H × W` (values `0..norient` internally); descriptor
//! `grid · grid · nbin` (216 for the defaults), L2-normalised, f32.
//!
//! Every histogram edge, before and after the dominant-index shift, lies at an integer or a
//! half-integer sample value. So one pass sorts each sample into a *category* (`⌊2v⌋` and
//! whether `2v` is whole, or out-of-image) counted per cell, and both histograms follow from
//! the per-cell category counts through small lookup tables.

mod index_map;
mod sampler;
mod wide;

pub use index_map::IndexMap;
use sampler::{categories, patch_inside, representative, Counts, RowKernel};
use wide::{segments, wide_fits, Segment};
use xpoint_geometry::floor_i;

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

/// The sample value after the shift by the dominant index `idx` (0-based in Python, 1-based in
/// MATLAB), wrapped into the histogram's range.
fn shifted(v: f64, idx: f64, nbin: usize, python_compat: bool) -> f64 {
    let n = nbin as f64;
    let s = v - idx + 1.0;
    if python_compat {
        if s < 0.0 {
            return s + n;
        }
    } else if s <= 0.0 {
        // The 0 → nbin wrap fix: MATLAB wraps only s < 0, leaving s = 0 in bin 1.
        return s + n;
    }
    s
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

/// Per-thread scratch space of [`Describer::describe`].
#[derive(Default)]
pub struct Scratch {
    xu: Vec<f64>,
    yu: Vec<f64>,
    /// Per patch row `v`: `v sin t` and `v cos t`.
    vs: Vec<f64>,
    vc: Vec<f64>,
    counts: Counts,
    cells: Vec<u32>,
}

/// The descriptor layout shared by every keypoint: the cell of each patch row and column, and
/// the bin of each sample category before and after the dominant-index shift.
pub struct Describer {
    p: DescParams,
    /// Per patch row, `cell row · grid · categories`.
    row_cell: Vec<u32>,
    /// Per patch column, `cell column · categories`.
    col_cell: Vec<u32>,
    /// The runs of `col_cell`.
    segments: Vec<Segment>,
    /// Whether the AVX-512 counters serve this layout.
    wide: bool,
    /// Per descriptor cell (cell row-major), the offset of its first bin.
    cell_off: Vec<usize>,
    /// Distance between successive bins of one cell.
    bin_stride: usize,
    /// Bin of each category for the dominant index.
    dominant_bin: Vec<Option<usize>>,
    /// Per dominant index, the bin of each category after the shift.
    shifted_bin: Vec<Vec<Option<usize>>>,
}

impl Describer {
    /// The layout for these settings.
    pub fn new(p: DescParams) -> Self {
        let side = 2 * p.radius + 1;
        let (grid, nbin, compat) = (p.grid, p.nbin, p.python_compat);
        let ncat = categories(nbin);
        let bounds = cell_bounds(side, grid, compat);
        let mut cell_of = vec![0usize; side];
        for c in 0..grid {
            cell_of[bounds[c]..bounds[c + 1]].fill(c);
        }
        // Python flattens (cell row, cell col, bin) row-major; MATLAB column-major over the
        // same axes, i.e. (bin, cell col, cell row).
        let (row_stride, col_stride, bin_stride) = if compat {
            (grid * nbin, nbin, 1)
        } else {
            (1, grid, grid * grid)
        };
        let cell_off = (0..grid * grid)
            .map(|k| (k / grid) * row_stride + (k % grid) * col_stride)
            .collect();
        let reps: Vec<f64> = (0..ncat).map(|cat| representative(cat, nbin)).collect();
        // The dominant index as the shift uses it: MATLAB's is 1-based.
        let base = if compat { 0.0 } else { 1.0 };
        let col_cell: Vec<u32> = cell_of.iter().map(|&c| (c * ncat) as u32).collect();
        let segments = segments(&col_cell);
        Describer {
            p,
            row_cell: cell_of.iter().map(|&c| (c * grid * ncat) as u32).collect(),
            wide: wide_fits(ncat, &segments),
            segments,
            col_cell,
            cell_off,
            bin_stride,
            dominant_bin: reps.iter().map(|&v| bin_of(v, nbin, compat)).collect(),
            shifted_bin: (0..nbin)
                .map(|idx| {
                    reps.iter()
                        .map(|&v| bin_of(shifted(v, idx as f64 + base, nbin, compat), nbin, compat))
                        .collect()
                })
                .collect(),
        }
    }

    /// The descriptor of one oriented keypoint at `(x, y)`, L2-normalised (all zeros if the
    /// histogram is empty). The map holds values `0..nbin`.
    pub fn describe(
        &self,
        map: &IndexMap,
        (x, y): (f64, f64),
        angle_deg: f64,
        scratch: &mut Scratch,
    ) -> Vec<f32> {
        let p = &self.p;
        let (nbin, ncat) = (p.nbin, categories(p.nbin));
        let rf = p.radius as f64;
        let (s, c) = angle_deg.to_radians().sin_cos();
        // `x + u cos t − v sin t` evaluates as `(x + u cos t) − v sin t`: the first sum per
        // column is shared by every row, and positions stay bit-identical to the formula.
        let steps = || (0..2 * p.radius + 1).map(|i| i as f64 - rf);
        scratch.xu.clear();
        scratch.yu.clear();
        scratch.xu.extend(steps().map(|u| x + u * c));
        scratch.yu.extend(steps().map(|u| y + u * s));
        scratch.vs.clear();
        scratch.vc.clear();
        scratch.vs.extend(steps().map(|v| v * s));
        scratch.vc.extend(steps().map(|v| v * c));
        // The Python port reads out-of-image samples as index 0 (which its histograms then
        // mostly ignore); the MATLAB variant uses 1-based indices and leaves such samples out
        // (NaN).
        let (outside, offset) = if p.python_compat {
            (0.0, 0.0)
        } else {
            (f64::NAN, 1.0)
        };
        let kernel = RowKernel {
            map,
            xu: &scratch.xu,
            yu: &scratch.yu,
            col_cell: &self.col_cell,
            segments: &self.segments,
            wide: self.wide,
            inside: patch_inside(
                (&scratch.xu, &scratch.yu),
                (&scratch.vs, &scratch.vc),
                (map.width(), map.height()),
            ),
            outside,
            offset,
            nan_cat: ncat - 1,
            top: 2 * nbin as i64,
        };
        let rows = scratch.vs.iter().zip(&scratch.vc).zip(&self.row_cell);
        kernel.count_rows(
            p.grid * p.grid,
            rows.map(|((&vs, &vc), &row_base)| (vs, vc, row_base)),
            &mut scratch.counts,
        );
        scratch.counts.per_cell(ncat, &mut scratch.cells);
        let cells = &scratch.cells;
        let mut dominant = vec![0u32; nbin];
        for cell in cells.chunks_exact(ncat) {
            for (&n, b) in cell.iter().zip(&self.dominant_bin) {
                if let Some(b) = b {
                    dominant[*b] += n;
                }
            }
        }
        // First maximum, as numpy's argmax and MATLAB's max.
        let mut idx = 0;
        for (b, &c) in dominant.iter().enumerate() {
            if c > dominant[idx] {
                idx = b;
            }
        }
        let bins = &self.shifted_bin[idx];
        let mut hist = vec![0u32; p.grid * p.grid * nbin];
        for (cell, &off) in cells.chunks_exact(ncat).zip(&self.cell_off) {
            for (&n, b) in cell.iter().zip(bins) {
                if let Some(b) = b {
                    hist[off + b * self.bin_stride] += n;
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
    use super::sampler::category;
    use super::*;
    use rand::{Rng, SeedableRng};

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

    #[test]
    fn categories_round_trip() {
        let (nbin, ncat) = (6, categories(6));
        let top = 2 * nbin as i64;
        for cat in 0..ncat {
            assert_eq!(category(representative(cat, nbin), ncat - 1, top), cat);
        }
        assert_eq!(category(2.0, ncat - 1, top), 8);
        assert_eq!(category(2.4999, ncat - 1, top), 9);
        assert_eq!(category(2.5, ncat - 1, top), 10);
    }

    /// The descriptor computed the direct way: the whole rotated patch of values, the
    /// dominant-index histogram over it, then the shifted histogram per cell.
    fn describe_direct(
        p: &DescParams,
        mim: &[u8],
        (w, h): (usize, usize),
        (x, y): (f64, f64),
        angle_deg: f64,
    ) -> Vec<f32> {
        let (nbin, compat) = (p.nbin, p.python_compat);
        let (outside, offset) = if compat { (0.0, 0.0) } else { (f64::NAN, 1.0) };
        let side = 2 * p.radius + 1;
        let rf = p.radius as f64;
        let (s, c) = angle_deg.to_radians().sin_cos();
        let mut patch = Vec::with_capacity(side * side);
        for vi in 0..side {
            for ui in 0..side {
                let (u, v) = (ui as f64 - rf, vi as f64 - rf);
                let px = x + u * c - v * s;
                let py = y + u * s + v * c;
                let (fx, fy) = (px.floor(), py.floor());
                patch.push(
                    if fx >= 0.0 && fy >= 0.0 && fx <= (w - 2) as f64 && fy <= (h - 2) as f64 {
                        let (ax, ay) = (px - fx, py - fy);
                        let at = |i: f64, j: f64| f64::from(mim[j as usize * w + i as usize]);
                        let top = at(fx, fy) * (1.0 - ax) + at(fx + 1.0, fy) * ax;
                        let bottom = at(fx, fy + 1.0) * (1.0 - ax) + at(fx + 1.0, fy + 1.0) * ax;
                        top * (1.0 - ay) + bottom * ay + offset
                    } else {
                        outside
                    },
                );
            }
        }
        let mut dominant = vec![0usize; nbin];
        for &v in &patch {
            if let Some(b) = bin_of(v, nbin, compat) {
                dominant[b] += 1;
            }
        }
        let mut idx = 0;
        for b in 0..nbin {
            if dominant[b] > dominant[idx] {
                idx = b;
            }
        }
        let idx = if compat { idx } else { idx + 1 } as f64;
        let bounds = cell_bounds(side, p.grid, compat);
        let cell = |i: usize| (0..p.grid).find(|&c| i < bounds[c + 1]).unwrap_or(0);
        let mut hist = vec![0u32; p.grid * p.grid * nbin];
        for vi in 0..side {
            for ui in 0..side {
                let s = shifted(patch[vi * side + ui], idx, nbin, compat);
                if let Some(b) = bin_of(s, nbin, compat) {
                    let (cr, cc) = (cell(vi), cell(ui));
                    let k = if compat {
                        (cr * p.grid + cc) * nbin + b
                    } else {
                        (b * p.grid + cc) * p.grid + cr
                    };
                    hist[k] += 1;
                }
            }
        }
        let norm = hist
            .iter()
            .map(|&v| f64::from(v).powi(2))
            .sum::<f64>()
            .sqrt();
        hist.iter()
            .map(|&v| {
                if norm > 0.0 {
                    (f64::from(v) / norm) as f32
                } else {
                    0.0
                }
            })
            .collect()
    }

    #[test]
    fn category_counts_equal_the_direct_histograms() {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
        let (w, h, nbin) = (90, 70, 6);
        // Smooth-ish regions of one index with some noise, as a MIM looks.
        let mim: Vec<u8> = (0..w * h)
            .map(|i| {
                let (x, y) = (i % w, i / w);
                if rng.random_bool(0.3) {
                    rng.random_range(0..nbin as u8)
                } else {
                    ((x / 7 + y / 5) % nbin) as u8
                }
            })
            .collect();
        let map = IndexMap::new(&mim, w, h);
        let mut scratch = Scratch::default();
        for compat in [false, true] {
            let p = DescParams {
                radius: 16,
                grid: 6,
                nbin,
                python_compat: compat,
            };
            let d = Describer::new(p);
            let mut angles = vec![0.0, 45.0, 90.0, 180.0, 270.0, 359.9];
            angles.extend((0..40).map(|_| rng.random_range(0.0..360.0)));
            for (k, &a) in angles.iter().enumerate() {
                // Points near the border give out-of-image samples.
                let (x, y) = if k % 3 == 0 {
                    (rng.random_range(0..w) as f64, rng.random_range(0..h) as f64)
                } else {
                    (
                        rng.random_range(20..w - 20) as f64,
                        rng.random_range(20..h - 20) as f64,
                    )
                };
                let got = d.describe(&map, (x, y), a, &mut scratch);
                let want = describe_direct(&p, &mim, (w, h), (x, y), a);
                assert_eq!(got, want, "compat {compat}, ({x}, {y}) at {a}°");
            }
        }
    }
}
