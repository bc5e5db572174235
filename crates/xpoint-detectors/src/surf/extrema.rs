//! 3 × 3 × 3 non-maximum suppression in scale space and quadratic sub-pixel / sub-scale
//! interpolation (Bay et al., CVIU 2008, §3.4; Brown & Lowe, BMVC 2002).
//!
//! Input: the octave-major layers of [`super::hessian::build_layers`]; every layer except the
//! first and last of an octave is searched. Output: candidate keypoints with positions in
//! pixels (centres at integers), the interpolated filter side as `size`, and the Hessian
//! determinant at the grid maximum as `response`.

use rayon::prelude::*;

use super::hessian::Layer;
use super::integral::round_i;

/// A detection before orientation and description.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct RawKeypoint {
    /// Column in pixels.
    pub x: f32,
    /// Row in pixels.
    pub y: f32,
    /// Diameter in pixels: the interpolated filter side, rounded to an integer.
    pub size: f32,
    /// Hessian determinant at the grid maximum.
    pub response: f32,
    /// Octave index.
    pub octave: usize,
    /// Sign of the Laplacian (trace of the Hessian): +1, −1 or 0.
    pub laplacian: i8,
}

/// Finds the interpolated scale-space maxima above `threshold` in every inner layer.
pub(crate) fn find_maxima(
    layers: &[Layer],
    n_octaves: usize,
    n_octave_layers: usize,
    threshold: f32,
) -> Vec<RawKeypoint> {
    let per_octave = n_octave_layers + 2;
    let middle: Vec<(usize, usize)> = (0..n_octaves)
        .flat_map(|o| (1..=n_octave_layers).map(move |l| (o, o * per_octave + l)))
        .filter(|&(_, idx)| idx + 1 < layers.len())
        .collect();
    middle
        .into_par_iter()
        .flat_map_iter(|(octave, idx)| {
            maxima_in_layer(
                &layers[idx - 1],
                &layers[idx],
                &layers[idx + 1],
                octave,
                threshold,
            )
        })
        .collect()
}

fn maxima_in_layer(
    below: &Layer,
    layer: &Layer,
    above: &Layer,
    octave: usize,
    threshold: f32,
) -> Vec<RawKeypoint> {
    let mut out = Vec::new();
    let (rows, cols, step) = (layer.rows, layer.cols, layer.step);
    // The largest filter of the three decides where all 27 neighbours were evaluated.
    let margin = (above.size / 2) / step + 1;
    if rows <= 2 * margin || cols <= 2 * margin {
        return out;
    }
    let size = layer.size;
    let ds = size as f32 - below.size as f32;
    for i in margin..rows - margin {
        for j in margin..cols - margin {
            let c = i * cols + j;
            let v = layer.det[c];
            if v <= threshold {
                continue;
            }
            let n = neighbourhood([&below.det, &layer.det, &above.det], c, cols);
            if !is_strict_max(&n) {
                continue;
            }
            // Centre of the filter whose top-left table corner produced cell (i, j).
            let top = step * (i - (size / 2) / step);
            let left = step * (j - (size / 2) / step);
            let half = (size as f32 - 1.0) * 0.5;
            let cy = top as f32 + half;
            let cx = left as f32 + half;
            let Some(off) = interpolate(&n) else {
                continue;
            };
            let tr = layer.trace[c];
            out.push(RawKeypoint {
                x: cx + off[0] * step as f32,
                y: cy + off[1] * step as f32,
                size: round_i(size as f32 + off[2] * ds) as f32,
                response: v,
                octave,
                laplacian: (tr > 0.0) as i8 - (tr < 0.0) as i8,
            });
        }
    }
    out
}

/// The 3 × 3 × 3 block around cell `c`: `[scale][row-major 3 × 3]`, centre at `[1][4]`.
fn neighbourhood(dets: [&[f32]; 3], c: usize, cols: usize) -> [[f32; 9]; 3] {
    let mut n = [[0.0f32; 9]; 3];
    for (s, det) in dets.iter().enumerate() {
        for dy in 0..3 {
            let base = c + dy * cols - cols - 1;
            n[s][dy * 3..dy * 3 + 3].copy_from_slice(&det[base..base + 3]);
        }
    }
    n
}

fn is_strict_max(n: &[[f32; 9]; 3]) -> bool {
    let v = n[1][4];
    n.iter().enumerate().all(|(s, sl)| {
        sl.iter()
            .enumerate()
            .all(|(k, &u)| (s == 1 && k == 4) || v > u)
    })
}

/// Fits a 3-D quadratic to the block and returns the offset `(dx, dy, ds)` of its extremum in
/// grid units, or `None` when the system is singular or the extremum leaves the block.
fn interpolate(n: &[[f32; 9]; 3]) -> Option<[f32; 3]> {
    let b = [
        -(n[1][5] - n[1][3]) / 2.0,
        -(n[1][7] - n[1][1]) / 2.0,
        -(n[2][4] - n[0][4]) / 2.0,
    ];
    let dxx = n[1][3] - 2.0 * n[1][4] + n[1][5];
    let dxy = (n[1][8] - n[1][6] - n[1][2] + n[1][0]) / 4.0;
    let dxs = (n[2][5] - n[2][3] - n[0][5] + n[0][3]) / 4.0;
    let dyy = n[1][1] - 2.0 * n[1][4] + n[1][7];
    let dys = (n[2][7] - n[2][1] - n[0][7] + n[0][1]) / 4.0;
    let dss = n[0][4] - 2.0 * n[1][4] + n[2][4];
    let a = [[dxx, dxy, dxs], [dxy, dyy, dys], [dxs, dys, dss]];
    let x = solve3(&a, &b)?;
    let moved = x.iter().any(|&v| v != 0.0);
    let inside = x.iter().all(|v| v.abs() <= 1.0);
    (moved && inside).then_some(x)
}

/// Cramer's rule in f32: the 3 × 3 systems here are tiny and the rule keeps the result
/// independent of pivoting choices.
fn solve3(a: &[[f32; 3]; 3], b: &[f32; 3]) -> Option<[f32; 3]> {
    let det = a[0][0] * (a[1][1] * a[2][2] - a[2][1] * a[1][2])
        - a[0][1] * (a[1][0] * a[2][2] - a[2][0] * a[1][2])
        + a[0][2] * (a[1][0] * a[2][1] - a[2][0] * a[1][1]);
    if det == 0.0 || !det.is_finite() {
        return None;
    }
    let d = 1.0 / det;
    let x0 = d
        * (b[0] * (a[1][1] * a[2][2] - a[1][2] * a[2][1])
            - a[0][1] * (b[1] * a[2][2] - a[1][2] * b[2])
            + a[0][2] * (b[1] * a[2][1] - a[1][1] * b[2]));
    let x1 = d
        * (a[0][0] * (b[1] * a[2][2] - a[1][2] * b[2])
            - b[0] * (a[1][0] * a[2][2] - a[1][2] * a[2][0])
            + a[0][2] * (a[1][0] * b[2] - b[1] * a[2][0]));
    let x2 = d
        * (a[0][0] * (a[1][1] * b[2] - b[1] * a[2][1])
            - a[0][1] * (a[1][0] * b[2] - b[1] * a[2][0])
            + b[0] * (a[1][0] * a[2][1] - a[1][1] * a[2][0]));
    Some([x0, x1, x2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadratic_peak_is_recovered() {
        // f = -(x-0.3)² - 2(y+0.2)² - (s-0.1)² sampled on the 3×3×3 grid.
        let mut n = [[0.0f32; 9]; 3];
        for (s, sl) in n.iter_mut().enumerate() {
            for (k, v) in sl.iter_mut().enumerate() {
                let (x, y, z) = ((k % 3) as f32 - 1.0, (k / 3) as f32 - 1.0, s as f32 - 1.0);
                *v = 10.0 - (x - 0.3).powi(2) - 2.0 * (y + 0.2).powi(2) - (z - 0.1).powi(2);
            }
        }
        let off = interpolate(&n).unwrap();
        assert!((off[0] - 0.3).abs() < 1e-4);
        assert!((off[1] + 0.2).abs() < 1e-4);
        assert!((off[2] - 0.1).abs() < 1e-4);
    }
}
