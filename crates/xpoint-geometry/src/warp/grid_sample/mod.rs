//! PyTorch's `grid_sample` on plain buffers (no tensors), for the reference-compatible tensor
//! warper (fidelity §1.4), and its sampling rule ([`taps`]), which the network layer's
//! differentiable `grid_sample` evaluates too.

mod taps;

use rayon::prelude::*;

pub use taps::{taps, SampleFloat, Taps};

use crate::warp::Interpolation;
use crate::{Error, Result};

/// What `grid_sample` reads for sample positions outside the input (PyTorch `padding_mode`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Padding {
    /// Taps outside the input read 0.
    Zeros,
    /// Positions are clamped to the input (`border`).
    Border,
    /// Positions are reflected about the input's bounds, which are the corner-pixel centres
    /// with `align_corners` and the outer pixel edges without it (`reflection`).
    Reflection,
}

/// The sampling rule of [`grid_sample`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GridSampleOptions {
    /// Bilinear, or nearest with ties rounded to even (as PyTorch's `nearbyint`).
    pub mode: Interpolation,
    /// How outside positions are handled.
    pub padding: Padding,
    /// True: grid −1/+1 are the centres of the corner pixels; false: their outer edges.
    pub align_corners: bool,
}

impl GridSampleOptions {
    /// The rule of these three settings.
    pub const fn new(mode: Interpolation, padding: Padding, align_corners: bool) -> Self {
        GridSampleOptions {
            mode,
            padding,
            align_corners,
        }
    }
}

/// Samples `input` (shape `[N, C, H, W]`, row-major) at `grid` (shape `[N, Ho, Wo, 2]`, last
/// axis `(x, y)` normalised to `[−1, 1]`), returning `[N, C, Ho, Wo]` with PyTorch's
/// `torch.nn.functional.grid_sample` semantics (4-D case).
///
/// Arithmetic is f64, so results agree with PyTorch's f32 kernel to rounding (≈ 1e-7).
/// Non-finite grid values sample 0. Errors when a shape is empty or disagrees with its buffer
/// or with the other shape.
pub fn grid_sample(
    input: &[f32],
    input_shape: [usize; 4],
    grid: &[f32],
    grid_shape: [usize; 4],
    opts: GridSampleOptions,
) -> Result<Vec<f32>> {
    let [n, c, h, w] = input_shape;
    let [gn, ho, wo, two] = grid_shape;
    if input_shape.contains(&0) {
        return Err(Error::invalid(
            "grid_sample input shape",
            format!("{input_shape:?}"),
            "every dimension must be positive",
        ));
    }
    if ho == 0 || wo == 0 {
        return Err(Error::invalid(
            "grid_sample grid shape",
            format!("{grid_shape:?}"),
            "output height and width must be positive",
        ));
    }
    if gn != n || two != 2 {
        return Err(Error::SizeMismatch {
            what: format!(
                "grid_sample grid shape {grid_shape:?} must be [{n}, Ho, Wo, 2] for input shape \
                 {input_shape:?}"
            ),
        });
    }
    check_len("grid_sample input", input.len(), &input_shape)?;
    check_len("grid_sample grid", grid.len(), &grid_shape)?;
    let plane_in = h * w;
    let plane_out = ho * wo;
    let mut out = vec![0.0f32; n * c * plane_out];
    out.par_chunks_mut(plane_out)
        .enumerate()
        .for_each(|(nc, plane)| {
            let (b, ch) = (nc / c, nc % c);
            let src = &input[(b * c + ch) * plane_in..(b * c + ch + 1) * plane_in];
            let g = &grid[b * plane_out * 2..(b + 1) * plane_out * 2];
            for (o, xy) in plane.iter_mut().zip(g.chunks_exact(2)) {
                let t = taps(f64::from(xy[0]), f64::from(xy[1]), w, h, opts);
                *o = t.apply(|i| src[i]) as f32;
            }
        });
    Ok(out)
}

fn check_len(what: &str, len: usize, shape: &[usize]) -> Result<()> {
    let need = shape
        .iter()
        .try_fold(1usize, |acc, &d| acc.checked_mul(d))
        .ok_or_else(|| Error::invalid(what, format!("{shape:?}"), "shape is too large"))?;
    if len != need {
        return Err(Error::SizeMismatch {
            what: format!("{what} of shape {shape:?} needs {need} values, got {len}"),
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_core::testutil::read_npy as read_fixture;
    use xpoint_core::testutil::shared_dir;

    #[test]
    fn matches_pytorch_fixtures() {
        let Some(shared) = shared_dir("grid_sample::matches_pytorch_fixtures") else {
            return;
        };
        let dir = shared.join("fixtures").join("warp");
        let input = read_fixture(dir.join("gs_input.npy"));
        let grid = read_fixture(dir.join("gs_grid.npy"));
        let shape = |v: &[usize]| -> [usize; 4] { v.try_into().unwrap() };
        let inp: Vec<f32> = input.data.iter().map(|&v| v as f32).collect();
        let g: Vec<f32> = grid.data.iter().map(|&v| v as f32).collect();
        let mut checked = 0;
        for (mname, mode) in [
            ("bilinear", Interpolation::Bilinear),
            ("nearest", Interpolation::Nearest),
        ] {
            for ac in [0, 1] {
                for (pname, pad) in [
                    ("zeros", Padding::Zeros),
                    ("border", Padding::Border),
                    ("reflection", Padding::Reflection),
                ] {
                    let want = read_fixture(dir.join(format!("gs_{mname}_ac{ac}_{pname}.npy")));
                    let got = grid_sample(
                        &inp,
                        shape(&input.shape),
                        &g,
                        shape(&grid.shape),
                        GridSampleOptions::new(mode, pad, ac == 1),
                    )
                    .unwrap();
                    assert_eq!(got.len(), want.data.len());
                    let err = got
                        .iter()
                        .zip(&want.data)
                        .map(|(a, b)| (f64::from(*a) - b).abs())
                        .fold(0.0, f64::max);
                    let tol = if mode == Interpolation::Nearest {
                        0.0
                    } else {
                        1e-5
                    };
                    eprintln!("gs {mname} ac{ac} {pname}: max |err| = {err:e}");
                    assert!(err <= tol, "{mname} ac{ac} {pname}: {err}");
                    checked += 1;
                }
            }
        }
        assert_eq!(checked, 12);
    }

    #[test]
    fn corners_follow_align_corners() {
        // 1×1×1×2 input [a, b]; grid x = −1 and +1.
        let input = [1.0f32, 3.0];
        let grid = [-1.0f32, 0.0, 1.0, 0.0];
        let run = |p, ac| {
            grid_sample(
                &input,
                [1, 1, 1, 2],
                &grid,
                [1, 1, 2, 2],
                GridSampleOptions::new(Interpolation::Bilinear, p, ac),
            )
            .unwrap()
        };
        assert_eq!(run(Padding::Zeros, true), vec![1.0, 3.0]);
        // Outer edges: half of each corner pixel is zero padding.
        assert_eq!(run(Padding::Zeros, false), vec![0.5, 1.5]);
        assert_eq!(run(Padding::Border, false), vec![1.0, 3.0]);
        assert_eq!(run(Padding::Reflection, false), vec![1.0, 3.0]);
    }

    #[test]
    fn reflection_folds_about_the_bounds() {
        use taps::reflect;
        assert_eq!(reflect(-0.75f64, -1.0, 9.0), (-0.25, -1.0));
        assert_eq!(reflect(4.75f64, -1.0, 9.0), (4.25, -1.0));
        assert_eq!(reflect(7.0f64, 0.0, 8.0), (1.0, -1.0));
        assert_eq!(reflect(2.5f32, 0.0, 8.0), (2.5, 1.0));
        assert_eq!(reflect(3.0f64, 0.0, 0.0), (0.0, 0.0));
    }

    #[test]
    fn bad_shapes_are_errors() {
        let o = GridSampleOptions::new(Interpolation::Nearest, Padding::Zeros, false);
        assert!(grid_sample(&[0.0; 4], [1, 1, 2, 2], &[0.0; 2], [1, 1, 1, 2], o).is_ok());
        assert!(grid_sample(&[0.0; 3], [1, 1, 2, 2], &[0.0; 2], [1, 1, 1, 2], o).is_err());
        assert!(grid_sample(&[0.0; 4], [1, 1, 2, 2], &[0.0; 2], [2, 1, 1, 2], o).is_err());
        assert!(grid_sample(&[0.0; 4], [1, 1, 2, 2], &[0.0; 3], [1, 1, 1, 3], o).is_err());
        assert!(grid_sample(&[], [0, 1, 2, 2], &[], [0, 1, 1, 2], o).is_err());
        let e = grid_sample(&[0.0; 4], [1, 1, 2, 2], &[], [1, 0, 1, 2], o).unwrap_err();
        assert!(e.to_string().contains("grid shape"), "{e}");
        let nan = grid_sample(&[1.0; 4], [1, 1, 2, 2], &[f32::NAN, 0.0], [1, 1, 1, 2], o);
        assert_eq!(nan.unwrap(), vec![0.0]);
    }
}
