//! The dense descriptor hinge loss over all cell pairs as one custom op on the similarity
//! matrix `dot` (`B×N×N`, `dot[p, q] = ⟨d²_p, d¹_q⟩`): the correspondence mask is evaluated on
//! the fly from the cell centres and the pair weights from the per-cell validities, so that
//! none of the half-dozen `B×N×N` temporaries of the composed form (mask, margins, ReLUs,
//! products, and as many again in its backward) is ever stored.
//!
//! Output `B×2`: per image `Σ_pq w_pq·λ_d·s_pq·max(0, m_p − dot)` and
//! `Σ_pq w_pq·(1 − s_pq)·max(0, dot − m_n)`, with `w_pq = v²_p·v¹_q`.

use candle_core::{CpuStorage, CustomOp1, Layout, Shape, Tensor};
use rayon::prelude::*;
use xpoint_core::Point;

pub(crate) struct DenseHinge {
    pub b: usize,
    pub n: usize,
    /// Cell centres of the first and second image in the common frame, per batch element.
    pub c1: Vec<Vec<Point>>,
    pub c2: Vec<Vec<Point>>,
    /// Squared correspondence distance.
    pub thr2: f64,
    /// Cell validities `B×N` of the first and second image (ones without a mask).
    pub v1: Vec<f32>,
    pub v2: Vec<f32>,
    pub lambda_d: f32,
    pub positive_margin: f32,
    pub negative_margin: f32,
}

impl DenseHinge {
    /// Calls `f(q, s_pq, w_pq)` for every cell `q` of the first image against cell `p` of
    /// the second, in image `bi`.
    #[inline(always)]
    fn row(&self, bi: usize, p: usize, mut f: impl FnMut(usize, bool, f32)) {
        let a = self.c2[bi][p];
        let wp = self.v2[bi * self.n + p];
        let v1 = &self.v1[bi * self.n..(bi + 1) * self.n];
        for (q, (c, &wq)) in self.c1[bi].iter().zip(v1).enumerate() {
            let (dx, dy) = (c.x - a.x, c.y - a.y);
            f(q, dx * dx + dy * dy <= self.thr2, wp * wq);
        }
    }
}

fn msg(m: &str) -> candle_core::Error {
    candle_core::Error::Msg(format!("dense hinge loss: {m}"))
}

impl CustomOp1 for DenseHinge {
    fn name(&self) -> &'static str {
        "dense-hinge-loss"
    }

    fn cpu_fwd(&self, s: &CpuStorage, l: &Layout) -> candle_core::Result<(CpuStorage, Shape)> {
        let (start, end) = l
            .contiguous_offsets()
            .ok_or_else(|| msg("non-contiguous"))?;
        let dot = &s.as_slice::<f32>()?[start..end];
        let n = self.n;
        if dot.len() != self.b * n * n {
            return Err(msg("similarity matrix size"));
        }
        let rows: Vec<(f64, f64)> = (0..self.b * n)
            .into_par_iter()
            .map(|r| {
                let (bi, p) = (r / n, r % n);
                let d = &dot[r * n..(r + 1) * n];
                let (mut pos, mut neg) = (0f64, 0f64);
                self.row(bi, p, |q, s, w| {
                    if s {
                        pos += f64::from(w * (self.positive_margin - d[q]).max(0.0));
                    } else {
                        neg += f64::from(w * (d[q] - self.negative_margin).max(0.0));
                    }
                });
                (pos * f64::from(self.lambda_d), neg)
            })
            .collect();
        let mut out = vec![0f32; self.b * 2];
        for bi in 0..self.b {
            let (p, q) = rows[bi * n..(bi + 1) * n]
                .iter()
                .fold((0f64, 0f64), |a, r| (a.0 + r.0, a.1 + r.1));
            out[2 * bi] = p as f32;
            out[2 * bi + 1] = q as f32;
        }
        Ok((CpuStorage::F32(out), Shape::from((self.b, 2))))
    }

    fn bwd(
        &self,
        arg: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> candle_core::Result<Option<Tensor>> {
        let g = grad.flatten_all()?.to_vec1::<f32>()?;
        let dot = arg.contiguous()?.flatten_all()?.to_vec1::<f32>()?;
        let n = self.n;
        let mut dd = vec![0f32; dot.len()];
        dd.par_chunks_mut(n.max(1))
            .zip(dot.par_chunks(n.max(1)))
            .enumerate()
            .for_each(|(r, (out, d))| {
                let (bi, p) = (r / n, r % n);
                let (gp, gn) = (g[2 * bi] * self.lambda_d, g[2 * bi + 1]);
                self.row(bi, p, |q, s, w| {
                    // The hinge passes no gradient where it is flat (PyTorch's ReLU at 0).
                    out[q] = if s {
                        if self.positive_margin - d[q] > 0.0 {
                            -w * gp
                        } else {
                            0.0
                        }
                    } else if d[q] - self.negative_margin > 0.0 {
                        w * gn
                    } else {
                        0.0
                    };
                });
            });
        Ok(Some(Tensor::from_vec(dd, arg.shape(), arg.device())?))
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use candle_core::{DType, Device};
    use xpoint_nn::gradcheck::check_gradient;
    use xpoint_nn::relu;

    fn op(b: usize, n: usize) -> DenseHinge {
        let pts = |s: f64| -> Vec<Vec<Point>> {
            (0..b)
                .map(|bi| {
                    (0..n)
                        .map(|i| Point::new(i as f64 * s, bi as f64))
                        .collect()
                })
                .collect()
        };
        DenseHinge {
            b,
            n,
            c1: pts(1.0),
            c2: pts(1.1),
            thr2: 2.5,
            v1: (0..b * n).map(|i| (i % 5 != 0) as u8 as f32).collect(),
            v2: (0..b * n).map(|i| (i % 7 != 3) as u8 as f32).collect(),
            lambda_d: 3.0,
            positive_margin: 1.0,
            negative_margin: 0.2,
        }
    }

    /// The same sums from candle ops on the materialised mask and weights.
    fn composed(o: &DenseHinge, dot: &Tensor) -> Tensor {
        let (b, n) = (o.b, o.n);
        let (mut s, mut w) = (vec![0f32; b * n * n], vec![0f32; b * n * n]);
        for bi in 0..b {
            for p in 0..n {
                o.row(bi, p, |q, m, wt| {
                    s[(bi * n + p) * n + q] = f32::from(u8::from(m));
                    w[(bi * n + p) * n + q] = wt;
                });
            }
        }
        let dev = dot.device();
        let s = Tensor::from_vec(s, (b, n, n), dev).unwrap();
        let w = Tensor::from_vec(w, (b, n, n), dev).unwrap();
        let pos = ((&s * 3.0).unwrap() * relu(&(1.0 - dot).unwrap()).unwrap()).unwrap();
        let neg = ((1.0 - &s).unwrap() * relu(&(dot - 0.2).unwrap()).unwrap()).unwrap();
        let red = |l: Tensor| (l * &w).unwrap().sum((1, 2)).unwrap().unsqueeze(1).unwrap();
        Tensor::cat(&[red(pos), red(neg)], 1).unwrap()
    }

    #[test]
    fn matches_composed_and_finite_differences() {
        let (b, n) = (2, 9);
        // Values away from the hinges' kinks (1.0 and 0.2), so that differences are smooth.
        let vals: Vec<f32> = (0..b * n * n)
            .map(|i| ((i * 37) % 97) as f32 / 40.0 - 1.0 + 0.013)
            .collect();
        let dot = Tensor::from_vec(vals, (b, n, n), &Device::Cpu).unwrap();
        let var = candle_core::Var::from_tensor(&dot).unwrap();
        let fused = var.as_tensor().apply_op1(op(b, n)).unwrap();
        let reference = composed(&op(b, n), var.as_tensor());
        let d: f32 = (&fused - &reference)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(d < 1e-4, "{d}");
        let r = Tensor::new(&[[0.7f32, -1.3], [1.1, 0.4]], &Device::Cpu).unwrap();
        let gf = (&fused * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let gc = (&reference * &r)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let (a, c) = (
            gf.get(var.as_tensor()).unwrap(),
            gc.get(var.as_tensor()).unwrap(),
        );
        let dg: f32 = (a - c)
            .unwrap()
            .abs()
            .unwrap()
            .max_all()
            .unwrap()
            .to_scalar()
            .unwrap();
        assert!(dg < 1e-5, "{dg}");
        assert_eq!(fused.dtype(), DType::F32);
        check_gradient(|t| Ok(t.apply_op1(op(b, n))?), &dot, 1e-3, 2e-3).unwrap();
    }
}
