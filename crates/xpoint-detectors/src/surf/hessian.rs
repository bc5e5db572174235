//! Box-filter approximation of the Hessian determinant over octaves and layers
//! (Bay et al., CVIU 2008, §3.1–3.3).
//!
//! Octave `o` holds `n_octave_layers + 2` layers whose filters have side
//! `(9 + 6·l) · 2^o` pixels (`l = 0 …`), evaluated on a grid with step `2^o`. Each layer is a
//! row-major `(H / step) × (W / step)` map of `det = Dxx·Dyy − (0.9·Dxy)²` and of the trace
//! `Dxx + Dyy` (the sign of the Laplacian). Grid cell `(i, j)` holds the filter whose top-left
//! table corner is `step · (i − m, j − m)` with `m = (side / 2) / step`; cells closer to the
//! border than `m` stay zero because the filter would leave the image.

use rayon::prelude::*;

use super::integral::{scale_pattern, Integral};

/// Side of the smallest filter, the 9 × 9 approximation of a Gaussian of σ = 1.2.
pub(crate) const BASE_SIZE: usize = 9;
/// Side increase between consecutive layers of the first octave.
pub(crate) const SIZE_INC: usize = 6;

/// `Dxx` on the 9-pixel grid: three lobes 3 wide and 5 tall, weights 1, −2, 1.
const DXX: [[i32; 5]; 3] = [[0, 2, 3, 7, 1], [3, 2, 6, 7, -2], [6, 2, 9, 7, 1]];
/// `Dyy`: `DXX` transposed.
const DYY: [[i32; 5]; 3] = [[2, 0, 7, 3, 1], [2, 3, 7, 6, -2], [2, 6, 7, 9, 1]];
/// `Dxy`: four 3 × 3 quadrants around a one-pixel cross, weights +, −, −, +.
const DXY: [[i32; 5]; 4] = [
    [1, 1, 4, 4, 1],
    [5, 1, 8, 4, -1],
    [1, 5, 4, 8, -1],
    [5, 5, 8, 8, 1],
];
/// Relative weight of `Dxy` that balances the box approximation against true Gaussians.
const DXY_WEIGHT: f32 = 0.81;

/// One scale-space layer: determinant and trace maps on the octave's sampling grid.
#[derive(Clone, Debug)]
pub(crate) struct Layer {
    /// Filter side in pixels.
    pub size: usize,
    /// Sampling step of the grid (`2^octave`).
    pub step: usize,
    /// Grid rows (`H / step`).
    pub rows: usize,
    /// Grid columns (`W / step`).
    pub cols: usize,
    /// `rows × cols` Hessian determinants.
    pub det: Vec<f32>,
    /// `rows × cols` traces (only their sign is used).
    pub trace: Vec<f32>,
}

/// Filter side of layer `layer` in octave `octave`.
pub(crate) fn filter_size(octave: usize, layer: usize) -> usize {
    (BASE_SIZE + SIZE_INC * layer) << octave
}

/// Builds all `n_octaves · (n_octave_layers + 2)` layers, octave-major, in parallel.
pub(crate) fn build_layers(ii: &Integral, n_octaves: usize, n_octave_layers: usize) -> Vec<Layer> {
    let specs: Vec<(usize, usize)> = (0..n_octaves)
        .flat_map(|o| (0..n_octave_layers + 2).map(move |l| (filter_size(o, l), 1usize << o)))
        .collect();
    specs
        .into_par_iter()
        .map(|(size, step)| compute_layer(ii, size, step))
        .collect()
}

fn compute_layer(ii: &Integral, size: usize, step: usize) -> Layer {
    let (w, h) = (ii.width(), ii.height());
    let rows = h / step;
    let cols = w / step;
    let mut det = vec![0.0f32; rows * cols];
    let mut trace = vec![0.0f32; rows * cols];
    if size > w || size > h || rows == 0 || cols == 0 {
        return Layer {
            size,
            step,
            rows,
            cols,
            det,
            trace,
        };
    }
    let s = size as i32;
    let dxx = scale_pattern(&DXX, BASE_SIZE as i32, s, ii.stride);
    let dyy = scale_pattern(&DYY, BASE_SIZE as i32, s, ii.stride);
    let dxy = scale_pattern(&DXY, BASE_SIZE as i32, s, ii.stride);
    let samples_i = 1 + (h - size) / step;
    let samples_j = 1 + (w - size) / step;
    let margin = (size / 2) / step;
    det.par_chunks_mut(cols)
        .zip(trace.par_chunks_mut(cols))
        .enumerate()
        .for_each(|(r, (det_row, trace_row))| {
            if r < margin || r - margin >= samples_i {
                return;
            }
            let row_origin = (r - margin) * step * ii.stride;
            for j in 0..samples_j.min(cols - margin) {
                let origin = row_origin + j * step;
                let fxx = ii.eval(origin, &dxx);
                let fyy = ii.eval(origin, &dyy);
                let fxy = ii.eval(origin, &dxy);
                det_row[j + margin] = fxx * fyy - DXY_WEIGHT * fxy * fxy;
                trace_row[j + margin] = fxx + fyy;
            }
        });
    Layer {
        size,
        step,
        rows,
        cols,
        det,
        trace,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes_follow_the_octave_pyramid() {
        assert_eq!(filter_size(0, 0), 9);
        assert_eq!(filter_size(0, 4), 33);
        assert_eq!(filter_size(1, 1), 30);
        assert_eq!(filter_size(3, 4), 264);
    }

    #[test]
    fn flat_image_has_zero_response() {
        let gray = vec![77u8; 40 * 30];
        let ii = Integral::new(&gray, 40, 30);
        let layers = build_layers(&ii, 2, 3);
        assert_eq!(layers.len(), 10);
        assert!(layers.iter().all(|l| l.det.iter().all(|&d| d.abs() < 1e-3)));
    }
}
