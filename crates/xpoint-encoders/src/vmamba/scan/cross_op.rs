//! CPU kernels of the channel-first cross scan and cross merge (VMamba, arXiv 2401.10166), as
//! candle custom ops. The two maps are each other's adjoints: the scan copies every position
//! into four orders, the merge maps the four orders back and sums them. So each op's backward
//! is the other op, and neither needs an index tensor or a scatter.
//!
//! Shapes (`L = H·W`): scan `B×C×H×W → B×4×C×L`, merge `B×4×C×L → B×C×L`. Work is split over
//! the output's `L`-long rows (one plane of one direction, or one merged plane).

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;

use xpoint_nn::util::f32_slice;

/// Grid size shared by both ops: batch, channels, height, width.
#[derive(Clone, Copy, Debug)]
pub(super) struct Grid {
    pub b: usize,
    pub c: usize,
    pub h: usize,
    pub w: usize,
}

impl Grid {
    fn l(&self) -> usize {
        self.h * self.w
    }
}

/// `dst[j·h + i] = src[i·w + j]`: the column-major order of a row-major `h×w` plane.
fn transpose_into(src: &[f32], dst: &mut [f32], h: usize, w: usize) {
    for (j, col) in dst.chunks_exact_mut(h).enumerate() {
        for (i, v) in col.iter_mut().enumerate() {
            *v = src[i * w + j];
        }
    }
}

pub(super) struct CrossScanOp(pub Grid);

pub(super) struct CrossMergeOp(pub Grid);

impl CustomOp1 for CrossScanOp {
    fn name(&self) -> &'static str {
        "cross-scan"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let Grid { b, c, h, w } = self.0;
        let len = self.0.l();
        let x = f32_slice(s, l, self.name())?;
        let mut out = vec![0f32; 4 * x.len()];
        if len > 0 {
            out.par_chunks_mut(len).enumerate().for_each(|(row, dst)| {
                // Row `(bi·4 + k)·C + ci` of the output reads plane `bi·C + ci`.
                let (bi, k, ci) = (row / (4 * c), (row / c) % 4, row % c);
                let src = &x[(bi * c + ci) * len..][..len];
                match k {
                    0 => dst.copy_from_slice(src),
                    1 => transpose_into(src, dst, h, w),
                    2 => dst
                        .iter_mut()
                        .zip(src.iter().rev())
                        .for_each(|(d, s)| *d = *s),
                    _ => {
                        transpose_into(src, dst, h, w);
                        dst.reverse();
                    }
                }
            });
        }
        Ok((CpuStorage::F32(out), Shape::from((b, 4, c, len))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let g = grad.contiguous()?.apply_op1(CrossMergeOp(self.0))?;
        Ok(Some(g.reshape(arg.shape())?))
    }
}

impl CustomOp1 for CrossMergeOp {
    fn name(&self) -> &'static str {
        "cross-merge"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let Grid { b, c, h, w } = self.0;
        let len = self.0.l();
        let y = f32_slice(s, l, self.name())?;
        let mut out = vec![0f32; y.len() / 4];
        if len > 0 {
            out.par_chunks_mut(len)
                .enumerate()
                .for_each(|(plane, dst)| {
                    let (bi, ci) = (plane / c, plane % c);
                    let dir = |k: usize| &y[((bi * 4 + k) * c + ci) * len..][..len];
                    // The column-major directions, summed in their own order, then transposed
                    // back: `t[p] = y₁[p] + y₃[L−1−p]`.
                    let t: Vec<f32> = dir(1)
                        .iter()
                        .zip(dir(3).iter().rev())
                        .map(|(a, r)| a + r)
                        .collect();
                    for (i, row) in dst.chunks_exact_mut(w).enumerate() {
                        for (j, v) in row.iter_mut().enumerate() {
                            *v = t[j * h + i];
                        }
                    }
                    for ((v, a), r) in dst.iter_mut().zip(dir(0)).zip(dir(2).iter().rev()) {
                        *v += a + r;
                    }
                });
        }
        Ok((CpuStorage::F32(out), Shape::from((b, c, len))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let Grid { b, c, h, w } = self.0;
        let g = grad
            .contiguous()?
            .reshape((b, c, h, w))?
            .apply_op1(CrossScanOp(self.0))?;
        Ok(Some(g.reshape(arg.shape())?))
    }
}
