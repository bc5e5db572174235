//! Max pooling with any kernel, stride and (−∞) padding, with a backward that routes each
//! output's gradient to the first maximum of its window (PyTorch's choice); candle's own pooling
//! has a backward only when kernel == stride. Also the padded max-pool NMS built on it.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

use rayon::prelude::*;

use super::util::{ensure_cpu_f32, f32_slice, planes_hw, with_f32};
use crate::{Error, Result};

#[derive(Clone, Copy, Debug)]
struct MaxPool {
    kernel: usize,
    stride: usize,
    padding: usize,
    /// Input height and width, output height and width.
    hw: (usize, usize, usize, usize),
}

impl MaxPool {
    /// Index (in the plane) of the first maximum of output `(oy, ox)`'s window.
    fn argmax(&self, plane: &[f32], oy: usize, ox: usize) -> Option<usize> {
        let (h, w, _, _) = self.hw;
        let y0 = (oy * self.stride) as isize - self.padding as isize;
        let x0 = (ox * self.stride) as isize - self.padding as isize;
        let mut best: Option<(usize, f32)> = None;
        for dy in 0..self.kernel as isize {
            let y = y0 + dy;
            if y < 0 || y >= h as isize {
                continue;
            }
            for dx in 0..self.kernel as isize {
                let x = x0 + dx;
                if x < 0 || x >= w as isize {
                    continue;
                }
                let i = y as usize * w + x as usize;
                let v = plane[i];
                // NaN wins, as in PyTorch, so that it propagates.
                match best {
                    Some((_, b)) if !(v > b || v.is_nan() && !b.is_nan()) => {}
                    _ => best = Some((i, v)),
                }
            }
        }
        best.map(|(i, _)| i)
    }

    /// Whether the windows tile the plane (kernel = stride, no padding), as in the encoders'
    /// 2×2 pooling: then [`tiled_max`](Self::tiled_max) gives the forward values.
    fn tiles(&self) -> bool {
        self.kernel == self.stride && self.padding == 0
    }

    /// The window maxima of a tiled pooling, each input row read once left to right (which
    /// vectorises), with the values [`argmax`](Self::argmax) picks: the maximum, NaN winning.
    fn tiled_max(&self, plane: &[f32], dst: &mut [f32]) {
        let (_, w, ho, wo) = self.hw;
        let k = self.kernel;
        for (oy, out) in dst.chunks_exact_mut(wo.max(1)).take(ho).enumerate() {
            for dy in 0..k {
                let row = &plane[(oy * k + dy) * w..][..wo * k];
                for (o, win) in out.iter_mut().zip(row.chunks_exact(k)) {
                    for &v in win {
                        if v > *o || v.is_nan() && !o.is_nan() {
                            *o = v;
                        }
                    }
                }
            }
        }
    }
}

impl CustomOp1 for MaxPool {
    fn name(&self) -> &'static str {
        "max-pool2d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        let (h, w, ho, wo) = self.hw;
        let mut out = vec![f32::NEG_INFINITY; x.len() / (h * w).max(1) * ho * wo];
        out.par_chunks_mut((ho * wo).max(1))
            .zip(x.par_chunks((h * w).max(1)))
            .for_each(|(dst, plane)| {
                if self.tiles() {
                    return self.tiled_max(plane, dst);
                }
                for oy in 0..ho {
                    for ox in 0..wo {
                        if let Some(i) = self.argmax(plane, oy, ox) {
                            dst[oy * wo + ox] = plane[i];
                        }
                    }
                }
            });
        let mut dims = l.dims().to_vec();
        let n = dims.len();
        dims[n - 2] = ho;
        dims[n - 1] = wo;
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let (h, w, ho, wo) = self.hw;
        let grad = grad.contiguous()?;
        // Planes are independent: each routes its own outputs' gradients.
        let gin = with_f32(&arg.contiguous()?, self.name(), |x| {
            with_f32(&grad, self.name(), |g| {
                let mut gin = vec![0f32; x.len()];
                gin.par_chunks_mut((h * w).max(1))
                    .zip(x.par_chunks((h * w).max(1)))
                    .zip(g.par_chunks((ho * wo).max(1)))
                    .for_each(|((gp, plane), gout)| {
                        for oy in 0..ho {
                            for ox in 0..wo {
                                if let Some(i) = self.argmax(plane, oy, ox) {
                                    gp[i] += gout[oy * wo + ox];
                                }
                            }
                        }
                    });
                gin
            })
        })??;
        Ok(Some(Tensor::from_vec(gin, arg.shape(), arg.device())?))
    }
}

/// Max pooling over the last two dimensions with a square `kernel`, `stride` and `padding`
/// (padded positions never win), as PyTorch's `max_pool2d` (floor mode). f32 on the CPU.
pub fn max_pool2d(x: &Tensor, kernel: usize, stride: usize, padding: usize) -> Result<Tensor> {
    ensure_cpu_f32(x, "max_pool2d")?;
    let (_, h, w) = planes_hw(x.dims(), "max_pool2d")?;
    if kernel == 0 || stride == 0 {
        return Err(Error::invalid(
            "kernel/stride",
            format!("{kernel}/{stride}"),
            "must be positive",
        ));
    }
    if padding * 2 > kernel {
        return Err(Error::invalid(
            "padding",
            padding,
            format!("at most half the kernel {kernel}"),
        ));
    }
    if h + 2 * padding < kernel || w + 2 * padding < kernel {
        return Err(Error::SizeMismatch {
            what: format!(
                "max_pool2d: input {h}x{w} (+{padding} padding) smaller than kernel {kernel}"
            ),
        });
    }
    let ho = (h + 2 * padding - kernel) / stride + 1;
    let wo = (w + 2 * padding - kernel) / stride + 1;
    let op = MaxPool {
        kernel,
        stride,
        padding,
        hw: (h, w, ho, wo),
    };
    Ok(x.contiguous()?.apply_op1(op)?)
}

/// Non-maximum suppression by padded max pooling: keeps the values of `scores` (any shape
/// ending in `H×W`) that equal the maximum of their `(2·radius+1)²` window, zero elsewhere.
/// Equal neighbours both survive (use a box NMS where exact tie-breaking matters).
pub fn max_pool_nms(scores: &Tensor, radius: usize) -> Result<Tensor> {
    let pooled = max_pool2d(scores, 2 * radius + 1, 1, radius)?;
    let keep = scores.eq(&pooled)?.to_dtype(scores.dtype())?;
    Ok((scores * keep)?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn padded_pool_values() {
        let x = Tensor::new(&[[1f32, 5., 2.], [0., 3., 4.], [7., 0., 1.]], &Device::Cpu).unwrap();
        let y = max_pool2d(&x, 3, 1, 1).unwrap();
        let v: Vec<Vec<f32>> = y.to_vec2().unwrap();
        assert_eq!(
            v,
            vec![vec![5., 5., 5.], vec![7., 7., 5.], vec![7., 7., 4.]]
        );
        let y = max_pool2d(&x, 2, 2, 0).unwrap();
        assert_eq!(y.to_vec2::<f32>().unwrap(), vec![vec![5.]]);
    }

    #[test]
    fn tiled_windows_give_the_generic_maxima() {
        // Odd sizes (the last row and column are dropped), ties, infinities and NaNs.
        let (h, w) = (7, 9);
        let vals: Vec<f32> = (0..3 * h * w)
            .map(|i| match i % 23 {
                5 => f32::NAN,
                11 => f32::NEG_INFINITY,
                17 => f32::INFINITY,
                r => ((i * 13) % 7) as f32 - r as f32 * 0.25,
            })
            .collect();
        for k in [2, 3] {
            let op = MaxPool {
                kernel: k,
                stride: k,
                padding: 0,
                hw: (h, w, h / k, w / k),
            };
            for plane in vals.chunks(h * w) {
                let mut fast = vec![f32::NEG_INFINITY; (h / k) * (w / k)];
                op.tiled_max(plane, &mut fast);
                for oy in 0..h / k {
                    for ox in 0..w / k {
                        let want = plane[op.argmax(plane, oy, ox).unwrap()];
                        let got = fast[oy * (w / k) + ox];
                        assert!(got == want || got.is_nan() && want.is_nan(), "{got} {want}");
                    }
                }
            }
        }
    }

    #[test]
    fn gradient_matches_finite_differences() {
        // Distinct values, far apart, so that no window's maximum changes within the step.
        let n = 2 * 3 * 5 * 6;
        let vals: Vec<f32> = (0..n).map(|i| ((i * 37) % n) as f32 * 0.1).collect();
        let x = Tensor::from_vec(vals, (2, 3, 5, 6), &Device::Cpu).unwrap();
        check_gradient(|t| max_pool2d(t, 3, 2, 1), &x, 1e-2, 1e-3).unwrap();
        check_gradient(|t| max_pool2d(t, 2, 2, 0), &x, 1e-2, 1e-3).unwrap();
    }

    #[test]
    fn nms_keeps_local_maxima() {
        let x = Tensor::new(
            &[[0.1f32, 0.9, 0.2, 0.0], [0.3, 0.4, 0.0, 0.8]],
            &Device::Cpu,
        )
        .unwrap();
        let y: Vec<Vec<f32>> = max_pool_nms(&x, 1).unwrap().to_vec2().unwrap();
        assert_eq!(y, vec![vec![0., 0.9, 0., 0.], vec![0., 0., 0., 0.8]]);
    }
}
