//! `grid_sample` with PyTorch's semantics (bilinear / nearest, `align_corners` true / false,
//! zeros / border / reflection padding), with the gradient for both the input and the grid.
//!
//! Shapes: input `N×C×H×W`, grid `N×Ho×Wo×2` holding normalised `(x, y)` in `[-1, 1]`,
//! output `N×C×Ho×Wo`. `align_corners = true` maps ±1 to the centres of the corner pixels,
//! `false` to their outer edges; reflection reflects about those same bounds. Nearest rounds
//! half to even and passes no gradient to the grid (as PyTorch).

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use xpoint_geometry::warp::{taps, GridSampleOptions, Interpolation};

use super::util::{ensure_cpu_f32, f32_slice, to_f32_vec};
use crate::{Error, Result};

#[derive(Clone, Copy, Debug)]
struct GridSample {
    opts: GridSampleOptions,
    /// N, C, H, W of the input and Ho, Wo of the grid.
    dims: (usize, usize, usize, usize, usize, usize),
}

impl GridSample {
    fn forward(&self, input: &[f32], grid: &[f32]) -> Vec<f32> {
        let (n, c, h, w, ho, wo) = self.dims;
        let mut out = vec![0f32; n * c * ho * wo];
        for b in 0..n {
            for p in 0..ho * wo {
                let g = (b * ho * wo + p) * 2;
                let t = taps(grid[g], grid[g + 1], w, h, self.opts);
                for ch in 0..c {
                    let plane = &input[(b * c + ch) * h * w..(b * c + ch + 1) * h * w];
                    out[(b * c + ch) * ho * wo + p] = t.apply(|i| plane[i]);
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
                let t = taps(grid[g], grid[g + 1], w, h, self.opts);
                let (mut sx, mut sy) = (0.0f32, 0.0f32);
                for ch in 0..c {
                    let base = (b * c + ch) * h * w;
                    let go = grad[(b * c + ch) * ho * wo + p];
                    for k in 0..t.len {
                        let i = base + t.idx[k];
                        gin[i] += t.weight[k] * go;
                        sx += t.dweight_dx[k] * input[i] * go;
                        sy += t.dweight_dy[k] * input[i] * go;
                    }
                }
                if self.opts.mode == Interpolation::Bilinear {
                    ggrid[g] = sx * t.dsource_dgrid.0;
                    ggrid[g + 1] = sy * t.dsource_dgrid.1;
                }
            }
        }
        (gin, ggrid)
    }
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
/// `F.grid_sample`, by the sampling rule of [`xpoint_geometry::warp::taps`]. Differentiable
/// with respect to both. f32 on the CPU.
pub fn grid_sample(input: &Tensor, grid: &Tensor, opts: GridSampleOptions) -> Result<Tensor> {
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
        opts,
        dims: (n, c, h, w, gd[1], gd[2]),
    };
    Ok(input.contiguous()?.apply_op2(&grid.contiguous()?, op)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::{Device, Var};
    use xpoint_geometry::warp::Padding;

    /// The PyTorch fixtures are checked on the buffer version (`xpoint_geometry::warp`), which
    /// evaluates the same sampling rule in f64; this holds the op to it.
    #[test]
    fn agrees_with_the_plain_buffer_implementation() {
        use xpoint_geometry::warp;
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
        for mode in [Interpolation::Bilinear, Interpolation::Nearest] {
            for padding in [Padding::Zeros, Padding::Border, Padding::Reflection] {
                for ac in [false, true] {
                    let opts = GridSampleOptions::new(mode, padding, ac);
                    let t: Vec<f32> = grid_sample(&ti, &tg, opts)
                        .unwrap()
                        .flatten_all()
                        .unwrap()
                        .to_vec1()
                        .unwrap();
                    let w = warp::grid_sample(&input, ishape, &grid, gshape, opts).unwrap();
                    let max = t
                        .iter()
                        .zip(&w)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0f32, f32::max);
                    assert!(max <= 1e-6, "{opts:?}: max abs diff {max}");
                }
            }
        }
    }

    #[test]
    fn gradients_match_finite_differences() {
        let input = crate::ops::seeded_normal(1, 0f32, 1., (2, 3, 5, 6)).unwrap();
        // Keep grid points away from pixel boundaries so that the bilinear kinks do not fall
        // inside the finite-difference step.
        for pad in [Padding::Zeros, Padding::Border, Padding::Reflection] {
            for ac in [true, false] {
                let grid = kink_free_grid(ac, 6, 5);
                let g = grid.clone();
                check_gradient(
                    |x| {
                        grid_sample(
                            x,
                            &g,
                            GridSampleOptions::new(Interpolation::Bilinear, pad, ac),
                        )
                    },
                    &input,
                    1e-2,
                    1e-3,
                )
                .unwrap();
                let i = input.clone();
                check_gradient(
                    |gr| {
                        grid_sample(
                            &i,
                            gr,
                            GridSampleOptions::new(Interpolation::Bilinear, pad, ac),
                        )
                    },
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
            GridSampleOptions::new(Interpolation::Nearest, Padding::Zeros, true),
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
