//! Reflection padding of the last two dimensions (PyTorch `ReflectionPad2d`: the edge pixel is
//! not repeated, `dcb|abcd|cba`), with its backward (folding the padded border back).

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};

use super::util::{ensure_cpu_f32, f32_slice, planes_hw};
use crate::Result;

/// Index of padded position `i` (in `-pad..n+pad`) in the unpadded axis of length `n`.
fn reflect(i: isize, n: usize) -> usize {
    let n = n as isize;
    let r = if i < 0 {
        -i
    } else if i >= n {
        2 * (n - 1) - i
    } else {
        i
    };
    r as usize
}

/// Padding amounts `[left, right, top, bottom]`.
#[derive(Clone, Copy, Debug)]
struct ReflectPad {
    pad: [usize; 4],
    /// Input height and width (the backward op needs them to fold back).
    hw: (usize, usize),
}

impl ReflectPad {
    fn out_hw(&self) -> (usize, usize) {
        let (h, w) = self.hw;
        (h + self.pad[2] + self.pad[3], w + self.pad[0] + self.pad[1])
    }
}

impl CustomOp1 for ReflectPad {
    fn name(&self) -> &'static str {
        "reflection-pad2d"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let x = f32_slice(s, l, self.name())?;
        let (h, w) = self.hw;
        let (ho, wo) = self.out_hw();
        let planes = x.len() / (h * w).max(1);
        let mut out = vec![0f32; planes * ho * wo];
        let (left, top) = (self.pad[0] as isize, self.pad[2] as isize);
        for (src, dst) in x.chunks_exact(h * w).zip(out.chunks_exact_mut(ho * wo)) {
            for oy in 0..ho {
                let iy = reflect(oy as isize - top, h);
                let row = &src[iy * w..(iy + 1) * w];
                let drow = &mut dst[oy * wo..(oy + 1) * wo];
                for (ox, d) in drow.iter_mut().enumerate() {
                    *d = row[reflect(ox as isize - left, w)];
                }
            }
        }
        let mut dims = l.dims().to_vec();
        let n = dims.len();
        dims[n - 2] = ho;
        dims[n - 1] = wo;
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }

    fn bwd(
        &self,
        _arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let grad = grad.contiguous()?;
        Ok(Some(grad.apply_op1_no_bwd(&ReflectPadBackward(*self))?))
    }
}

/// Gradient of [`ReflectPad`]: every padded position adds into the pixel it copied.
struct ReflectPadBackward(ReflectPad);

impl CustomOp1 for ReflectPadBackward {
    fn name(&self) -> &'static str {
        "reflection-pad2d-backward"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let g = f32_slice(s, l, self.name())?;
        let p = self.0;
        let (h, w) = p.hw;
        let (ho, wo) = p.out_hw();
        let planes = g.len() / (ho * wo).max(1);
        let mut out = vec![0f32; planes * h * w];
        let (left, top) = (p.pad[0] as isize, p.pad[2] as isize);
        for (src, dst) in g.chunks_exact(ho * wo).zip(out.chunks_exact_mut(h * w)) {
            for oy in 0..ho {
                let iy = reflect(oy as isize - top, h);
                for ox in 0..wo {
                    dst[iy * w + reflect(ox as isize - left, w)] += src[oy * wo + ox];
                }
            }
        }
        let mut dims = l.dims().to_vec();
        let n = dims.len();
        dims[n - 2] = h;
        dims[n - 1] = w;
        Ok((CpuStorage::F32(out), Shape::from(dims)))
    }
}

/// Reflection-pads the last two dimensions by `[left, right, top, bottom]`.
///
/// Each amount must be smaller than the padded dimension (as in PyTorch). f32 on the CPU.
pub fn reflection_pad2d(x: &Tensor, pad: [usize; 4]) -> Result<Tensor> {
    ensure_cpu_f32(x, "reflection_pad2d")?;
    let (_, h, w) = planes_hw(x.dims(), "reflection_pad2d")?;
    if pad[0] >= w.max(1) || pad[1] >= w.max(1) || pad[2] >= h.max(1) || pad[3] >= h.max(1) {
        return Err(crate::Error::invalid(
            "padding",
            format!("{pad:?}"),
            format!("reflection padding must be smaller than the input size {h}x{w}"),
        ));
    }
    if pad == [0; 4] {
        return Ok(x.clone());
    }
    Ok(x.contiguous()?.apply_op1(ReflectPad { pad, hw: (h, w) })?)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    #[test]
    fn matches_definition() {
        let x = Tensor::arange(0f32, 12., &Device::Cpu)
            .unwrap()
            .reshape((1, 1, 3, 4))
            .unwrap();
        let y = reflection_pad2d(&x, [2, 1, 1, 2]).unwrap();
        assert_eq!(y.dims(), &[1, 1, 6, 7]);
        let rows: Vec<Vec<f32>> = y.squeeze(0).unwrap().squeeze(0).unwrap().to_vec2().unwrap();
        assert_eq!(rows[0], vec![6., 5., 4., 5., 6., 7., 6.]);
        assert_eq!(rows[1], vec![2., 1., 0., 1., 2., 3., 2.]);
        assert_eq!(rows[5], vec![2., 1., 0., 1., 2., 3., 2.]);
    }

    #[test]
    fn gradient_matches_finite_differences() {
        let x = crate::ops::seeded_normal(1, 0f32, 1., (2, 3, 4, 5)).unwrap();
        check_gradient(|t| reflection_pad2d(t, [1, 2, 2, 1]), &x, 1e-2, 2e-3).unwrap();
    }

    #[test]
    fn rejects_too_much_padding() {
        let x = Tensor::zeros((1, 1, 2, 2), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(reflection_pad2d(&x, [2, 0, 0, 0]).is_err());
    }
}
