//! `grid_sample` with PyTorch's semantics (bilinear / nearest, `align_corners` true / false,
//! zeros / border / reflection padding), with the gradient for both the input and the grid.
//!
//! Shapes: input `N×C×H×W`, grid `N×Ho×Wo×2` holding normalised `(x, y)` in `[-1, 1]`,
//! output `N×C×Ho×Wo`. `align_corners = true` maps ±1 to the centres of the corner pixels,
//! `false` to their outer edges; reflection reflects about those same bounds. Nearest rounds
//! half to even and passes no gradient to the grid (as PyTorch).

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};

use super::util::{ensure_cpu_f32, f32_slice, to_f32_vec};
use crate::{Error, Result};

/// Interpolation of [`grid_sample`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridSampleMode {
    /// Bilinear interpolation of the four neighbours.
    Bilinear,
    /// The nearest pixel (round half to even).
    Nearest,
}

/// What [`grid_sample`] reads outside the input.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GridSamplePadding {
    /// Zero outside.
    Zeros,
    /// Coordinates clamped to the border pixels.
    Border,
    /// Coordinates reflected about the borders, then clamped.
    Reflection,
}

#[derive(Clone, Copy, Debug)]
struct GridSample {
    mode: GridSampleMode,
    padding: GridSamplePadding,
    align_corners: bool,
    /// N, C, H, W of the input and Ho, Wo of the grid.
    dims: (usize, usize, usize, usize, usize, usize),
}

/// Clamps to `[0, size-1]`; the gradient is zero where clamped (PyTorch's convention).
fn clip(x: f32, size: usize) -> (f32, f32) {
    let hi = size as f32 - 1.0;
    if x <= 0.0 {
        (0.0, 0.0)
    } else if x >= hi {
        (hi, 0.0)
    } else {
        (x, 1.0)
    }
}

/// Reflects about `[twice_low/2, twice_high/2]`, returning the coordinate and `d out / d in`.
fn reflect(x: f32, twice_low: f32, twice_high: f32) -> (f32, f32) {
    if twice_low == twice_high {
        return (0.0, 0.0);
    }
    let min = twice_low / 2.0;
    let span = (twice_high - twice_low) / 2.0;
    let shifted = x - min;
    let sign = if shifted < 0.0 { -1.0 } else { 1.0 };
    let a = shifted.abs();
    let extra = a % span;
    let flips = (a / span).floor();
    if flips % 2.0 == 0.0 {
        (extra + min, sign)
    } else {
        (span - extra + min, -sign)
    }
}

impl GridSample {
    /// Pixel coordinate along an axis of `size` for normalised `coord`, and its derivative.
    fn source(&self, coord: f32, size: usize) -> (f32, f32) {
        let s = size as f32;
        let (x, d) = if self.align_corners {
            ((coord + 1.0) / 2.0 * (s - 1.0), (s - 1.0) / 2.0)
        } else {
            (((coord + 1.0) * s - 1.0) / 2.0, s / 2.0)
        };
        match self.padding {
            GridSamplePadding::Zeros => (x, d),
            GridSamplePadding::Border => {
                let (c, dc) = clip(x, size);
                (c, d * dc)
            }
            GridSamplePadding::Reflection => {
                let (r, dr) = if self.align_corners {
                    reflect(x, 0.0, 2.0 * (s - 1.0))
                } else {
                    reflect(x, -1.0, 2.0 * s - 1.0)
                };
                let (c, dc) = clip(r, size);
                (c, d * dr * dc)
            }
        }
    }

    /// The (up to four) taps read for one grid point: plane offsets, weights and the weights'
    /// derivatives along x and y, plus the chain factors `d src / d grid` for x and y.
    fn taps(&self, gx: f32, gy: f32, h: usize, w: usize) -> Taps {
        let (x, mx) = self.source(gx, w);
        let (y, my) = self.source(gy, h);
        let mut t = Taps {
            idx: [None; 4],
            wt: [0.0; 4],
            dx: [0.0; 4],
            dy: [0.0; 4],
            mx,
            my,
        };
        if !x.is_finite() || !y.is_finite() {
            return t;
        }
        let inside = |xi: f32, yi: f32| xi >= 0.0 && yi >= 0.0 && xi < w as f32 && yi < h as f32;
        match self.mode {
            GridSampleMode::Nearest => {
                let (xi, yi) = (x.round_ties_even(), y.round_ties_even());
                if inside(xi, yi) {
                    t.idx[0] = Some(yi as usize * w + xi as usize);
                    t.wt[0] = 1.0;
                }
            }
            GridSampleMode::Bilinear => {
                let (x0, y0) = (x.floor(), y.floor());
                let (tx, ty) = (x - x0, y - y0);
                let corners = [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)];
                for (k, (ox, oy)) in corners.into_iter().enumerate() {
                    let (xi, yi) = (x0 + ox, y0 + oy);
                    let wx = if ox == 0.0 { 1.0 - tx } else { tx };
                    let wy = if oy == 0.0 { 1.0 - ty } else { ty };
                    let sx = if ox == 0.0 { -1.0 } else { 1.0 };
                    let sy = if oy == 0.0 { -1.0 } else { 1.0 };
                    if inside(xi, yi) {
                        t.idx[k] = Some(yi as usize * w + xi as usize);
                        t.wt[k] = wx * wy;
                        t.dx[k] = sx * wy;
                        t.dy[k] = sy * wx;
                    }
                }
            }
        }
        t
    }

    fn forward(&self, input: &[f32], grid: &[f32]) -> Vec<f32> {
        let (n, c, h, w, ho, wo) = self.dims;
        let mut out = vec![0f32; n * c * ho * wo];
        for b in 0..n {
            for p in 0..ho * wo {
                let g = (b * ho * wo + p) * 2;
                let t = self.taps(grid[g], grid[g + 1], h, w);
                for ch in 0..c {
                    let plane = &input[(b * c + ch) * h * w..(b * c + ch + 1) * h * w];
                    let mut v = 0.0;
                    for k in 0..4 {
                        if let Some(i) = t.idx[k] {
                            v += t.wt[k] * plane[i];
                        }
                    }
                    out[(b * c + ch) * ho * wo + p] = v;
                }
            }
        }
        out
    }

    fn backward(&self, input: &[f32], grid: &[f32], grad: &[f32]) -> (Vec<f32>, Vec<f32>) {
        let (n, c, h, w, ho, wo) = self.dims;
        let mut gin = vec![0f32; input.len()];
        let mut ggrid = vec![0f32; grid.len()];
        for b in 0..n {
            for p in 0..ho * wo {
                let g = (b * ho * wo + p) * 2;
                let t = self.taps(grid[g], grid[g + 1], h, w);
                let (mut sx, mut sy) = (0.0f32, 0.0f32);
                for ch in 0..c {
                    let base = (b * c + ch) * h * w;
                    let go = grad[(b * c + ch) * ho * wo + p];
                    for k in 0..4 {
                        if let Some(i) = t.idx[k] {
                            gin[base + i] += t.wt[k] * go;
                            sx += t.dx[k] * input[base + i] * go;
                            sy += t.dy[k] * input[base + i] * go;
                        }
                    }
                }
                if self.mode == GridSampleMode::Bilinear {
                    ggrid[g] = sx * t.mx;
                    ggrid[g + 1] = sy * t.my;
                }
            }
        }
        (gin, ggrid)
    }
}

struct Taps {
    idx: [Option<usize>; 4],
    wt: [f32; 4],
    dx: [f32; 4],
    dy: [f32; 4],
    mx: f32,
    my: f32,
}

impl CustomOp2 for GridSample {
    fn name(&self) -> &'static str {
        "grid-sample"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> candle_core::Result<(CpuStorage, Shape)> {
        let input = f32_slice(s1, l1, self.name())?;
        let grid = f32_slice(s2, l2, self.name())?;
        let (n, c, _, _, ho, wo) = self.dims;
        Ok((
            CpuStorage::F32(self.forward(input, grid)),
            Shape::from((n, c, ho, wo)),
        ))
    }

    fn bwd(
        &self,
        input: &Tensor,
        grid: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<(Option<Tensor>, Option<Tensor>)> {
        let (gi, gg) = self.backward(&to_f32_vec(input)?, &to_f32_vec(grid)?, &to_f32_vec(grad)?);
        let gi = Tensor::from_vec(gi, input.shape(), input.device())?;
        let gg = Tensor::from_vec(gg, grid.shape(), grid.device())?;
        Ok((Some(gi), Some(gg)))
    }
}

/// Samples `input` (`N×C×H×W`) at `grid` (`N×Ho×Wo×2`, normalised `(x, y)`), as PyTorch's
/// `F.grid_sample`. Differentiable with respect to both. f32 on the CPU.
pub fn grid_sample(
    input: &Tensor,
    grid: &Tensor,
    mode: GridSampleMode,
    padding: GridSamplePadding,
    align_corners: bool,
) -> Result<Tensor> {
    ensure_cpu_f32(input, "grid_sample input")?;
    ensure_cpu_f32(grid, "grid_sample grid")?;
    let (n, c, h, w) = input.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("grid_sample: input must be N×C×H×W, got {:?}", input.dims()),
    })?;
    let gd = grid.dims();
    if gd.len() != 4 || gd[0] != n || gd[3] != 2 {
        return Err(Error::SizeMismatch {
            what: format!("grid_sample: grid must be {n}×Ho×Wo×2, got {gd:?}"),
        });
    }
    let op = GridSample {
        mode,
        padding,
        align_corners,
        dims: (n, c, h, w, gd[1], gd[2]),
    };
    Ok(input.contiguous()?.apply_op2(&grid.contiguous()?, op)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::{Device, Var};
    use xpoint_core::testutil::shared_dir;

    /// Reads a `.npy` fixture as an f32 tensor of its shape.
    fn npy_tensor(path: std::path::PathBuf) -> Tensor {
        let a = xpoint_core::testutil::read_npy(&path);
        let data: Vec<f32> = a.data.iter().map(|&v| v as f32).collect();
        Tensor::from_vec(data, a.shape, &Device::Cpu).unwrap()
    }

    #[test]
    fn agrees_with_the_plain_buffer_implementation() {
        use xpoint_geometry::warp::{self, GridSampleOptions, Interpolation, Padding};
        // A small LCG keeps the data deterministic without a dev-dependency.
        let mut state = 12345u64;
        let mut next = move || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((state >> 40) as f32) / (1u64 << 24) as f32
        };
        let (ishape, gshape) = ([2usize, 3, 9, 11], [2usize, 7, 8, 2]);
        let input: Vec<f32> = (0..ishape.iter().product::<usize>())
            .map(|_| next())
            .collect();
        let grid: Vec<f32> = (0..gshape.iter().product::<usize>())
            .map(|_| 2.4 * next() - 1.2)
            .collect();
        let (ti, tg) = (
            Tensor::from_vec(input.clone(), ishape.to_vec(), &Device::Cpu).unwrap(),
            Tensor::from_vec(grid.clone(), gshape.to_vec(), &Device::Cpu).unwrap(),
        );
        let modes = [
            (GridSampleMode::Bilinear, Interpolation::Bilinear),
            (GridSampleMode::Nearest, Interpolation::Nearest),
        ];
        let pads = [
            (GridSamplePadding::Zeros, Padding::Zeros),
            (GridSamplePadding::Border, Padding::Border),
            (GridSamplePadding::Reflection, Padding::Reflection),
        ];
        for (tm, wm) in modes {
            for (tp, wp) in pads {
                for ac in [false, true] {
                    let t: Vec<f32> = grid_sample(&ti, &tg, tm, tp, ac)
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1()
                        .unwrap();
                    let opts = GridSampleOptions {
                        mode: wm,
                        padding: wp,
                        align_corners: ac,
                    };
                    let w = warp::grid_sample(&input, ishape, &grid, gshape, opts).unwrap();
                    let max = t
                        .iter()
                        .zip(&w)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    assert!(
                        max <= 1e-6,
                        "{tm:?} {tp:?} align_corners={ac}: max abs diff {max}"
                    );
                }
            }
        }
    }

    #[test]
    fn matches_pytorch_fixtures() {
        let Some(dir) = shared_dir("grid_sample fixtures") else {
            return;
        };
        let dir = dir.join("fixtures").join("warp");
        let input = npy_tensor(dir.join("gs_input.npy"));
        let grid = npy_tensor(dir.join("gs_grid.npy"));
        for (mode, mname) in [
            (GridSampleMode::Bilinear, "bilinear"),
            (GridSampleMode::Nearest, "nearest"),
        ] {
            for ac in [true, false] {
                for (pad, pname) in [
                    (GridSamplePadding::Zeros, "zeros"),
                    (GridSamplePadding::Border, "border"),
                    (GridSamplePadding::Reflection, "reflection"),
                ] {
                    let file = format!("gs_{mname}_ac{}_{pname}.npy", u8::from(ac));
                    let want = npy_tensor(dir.join(&file));
                    let got = grid_sample(&input, &grid, mode, pad, ac).unwrap();
                    let diff: f32 = (got - want)
                        .unwrap()
                        .abs()
                        .unwrap()
                        .max_all()
                        .unwrap()
                        .to_scalar()
                        .unwrap();
                    let tol = if mode == GridSampleMode::Nearest {
                        0.0
                    } else {
                        1e-5
                    };
                    assert!(diff <= tol, "{file}: max |Δ| {diff}");
                }
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let input = crate::ops::seeded_normal(1, 0f32, 1., (2, 3, 5, 6)).unwrap();
        // Keep grid points away from pixel boundaries so that the bilinear kinks do not fall
        // inside the finite-difference step.
        for pad in [
            GridSamplePadding::Zeros,
            GridSamplePadding::Border,
            GridSamplePadding::Reflection,
        ] {
            for ac in [true, false] {
                let grid = kink_free_grid(ac, 6, 5);
                let g = grid.clone();
                check_gradient(
                    |x| grid_sample(x, &g, GridSampleMode::Bilinear, pad, ac),
                    &input,
                    1e-2,
                    1e-3,
                )
                .unwrap();
                let i = input.clone();
                check_gradient(
                    |gr| grid_sample(&i, gr, GridSampleMode::Bilinear, pad, ac),
                    &grid,
                    1e-3,
                    3e-2,
                )
                .unwrap();
            }
        }
    }

    /// A grid whose pixel coordinates stay 0.1 px or more away from integers and half
    /// integers, where bilinear weights, clamping and reflection have kinks.
    fn kink_free_grid(ac: bool, w: usize, h: usize) -> Tensor {
        let fracs = [0.15f32, 0.3, 0.7, 0.85];
        let norm = |px: f32, size: usize| {
            let s = size as f32;
            if ac {
                px / (s - 1.0) * 2.0 - 1.0
            } else {
                (2.0 * px + 1.0) / s - 1.0
            }
        };
        let mut v = Vec::new();
        for i in 0..2 * 4 * 3 {
            let kx = (i * 5 % (w + 2)) as f32 - 1.0;
            let ky = (i * 3 % (h + 2)) as f32 - 1.0;
            v.push(norm(kx + fracs[i % 4], w));
            v.push(norm(ky + fracs[(i + 1) % 4], h));
        }
        Tensor::from_vec(v, (2, 4, 3, 2), &Device::Cpu).unwrap()
    }

    #[test]
    fn nearest_passes_no_grid_gradient() {
        let dev = Device::Cpu;
        let input = crate::ops::seeded_normal(2, 0f32, 1., (1, 1, 4, 4)).unwrap();
        let grid =
            Var::from_tensor(&Tensor::zeros((1, 2, 2, 2), candle_core::DType::F32, &dev).unwrap())
                .unwrap();
        let y = grid_sample(
            &input,
            grid.as_tensor(),
            GridSampleMode::Nearest,
            GridSamplePadding::Zeros,
            true,
        )
        .unwrap();
        let g = y.sum_all().unwrap().backward().unwrap();
        let gg = g
            .get(grid.as_tensor())
            .unwrap()
            .abs()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert_eq!(gg, 0.0);
    }
}
