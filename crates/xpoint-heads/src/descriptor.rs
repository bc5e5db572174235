//! The dense descriptor head `dense` and its hinge loss (XPoint, arXiv 2411.07430; the
//! SuperPoint descriptor decoder), fidelity §4.5 and §5.2.
//!
//! Shapes: features `B×C×Hc×Wc` → descriptors `B×D×Hc×Wc`, L2-normalised over D (eps 1e-12).
//! No upsampling in the network: keypoint descriptors are sampled later (fidelity §7.2).
//!
//! Loss: for cell p of the second image and q of the first, with centres `(s·i + s/2,
//! s·j + s/2)` brought to the common frame by each image's inverse homography,
//! `s_pq = [‖c¹_q − c²_p‖ ≤ threshold]` and
//! `l = λ_d·s·max(0, m_p − ⟨d²_p, d¹_q⟩) + (1−s)·max(0, ⟨d²_p, d¹_q⟩ − m_n)`, weighted by the
//! cell validity of both images and divided by the number of valid pairs per image, then
//! averaged over the batch. Memory: `(Hc·Wc)²` pairs per image.

use std::path::PathBuf;

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use xpoint_core::registry::BuildContext;
use xpoint_core::{Error, Homography, Point, Result};
use xpoint_nn::registry::DescriptorHeadConfig;
use xpoint_nn::traits::{DescriptorHead, DescriptorLoss};
use xpoint_nn::{l2_normalize, relu, space_to_depth, Mode, ParamStore, Scope};

use crate::conv_head::{ConvHead, ConvHeadLayout};
use crate::dense_hinge::DenseHinge;

/// Configuration of the `dense` descriptor head.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DenseDescriptorHeadConfig {
    /// Descriptor length D.
    pub dim: usize,
    /// Channels of the 3×3 convolution.
    pub hidden: usize,
    /// Reflection (true) or zero (false) padding before the 3×3 convolution.
    pub reflection_pad: bool,
    /// Batch norm after the 3×3 convolution (false: SuperPoint's plain ReLU).
    pub batch_norm: bool,
    /// Batch norm before the ReLU instead of after it.
    pub bn_first: bool,
    /// Batch norm before the L2 normalisation.
    pub final_batch_norm: bool,
    /// Weight λ_d of the positive term.
    pub lambda_d: f64,
    /// Positive margin m_p.
    pub positive_margin: f64,
    /// Negative margin m_n.
    pub negative_margin: f64,
    /// Correspondence distance in pixels, measured in the common (unwarped) frame.
    pub threshold: f64,
    /// Weight pairs by the cell validity of both images (else every pair counts).
    pub use_mask: bool,
    /// A safetensors checkpoint with the reference's names (`descriptor_head_convolutions.*`).
    pub weights: Option<PathBuf>,
}

impl Default for DenseDescriptorHeadConfig {
    fn default() -> Self {
        DenseDescriptorHeadConfig {
            dim: 256,
            hidden: 256,
            reflection_pad: true,
            batch_norm: true,
            bn_first: false,
            final_batch_norm: true,
            lambda_d: 250.0,
            positive_margin: 1.0,
            negative_margin: 0.2,
            threshold: 4.0,
            use_mask: true,
            weights: None,
        }
    }
}

xpoint_core::component! {
    name: "dense",
    summary: "SuperPoint dense descriptor head (L2-normalised), hinge loss λ_d 250, margins 1 / 0.2 (fidelity §4.5, §5.2)",
    example: "type: dense\ndim: 256\nthreshold: 4.0\n",
    impl DescriptorHeadConfig for DenseDescriptorHeadConfig {
        fn validate(&self, _ctx: &BuildContext) -> Result<()> {
            if self.dim == 0 {
                return Err(Error::invalid("dim", self.dim, "must be positive"));
            }
            if self.hidden == 0 {
                return Err(Error::invalid("hidden", self.hidden, "must be positive"));
            }
            for (key, v) in [
                ("lambda_d", self.lambda_d),
                ("positive_margin", self.positive_margin),
                ("negative_margin", self.negative_margin),
                ("threshold", self.threshold),
            ] {
                if !v.is_finite() || v < 0.0 {
                    return Err(Error::invalid(key, v, "must be finite and >= 0"));
                }
            }
            Ok(())
        }

        fn build(&self, ctx: &BuildContext) -> Result<Box<dyn DescriptorHead>> {
            self.validate(ctx)?;
            let head = crate::build_head(
                ctx,
                "dense",
                (2, "descriptor_head_convolutions"),
                self.weights.as_deref(),
                |c, s, scope, store| DenseDescriptorHead::new(self, c, s, scope, store),
            )?;
            Ok(Box::new(head))
        }
    }
}

/// The dense descriptor head (see the module docs).
#[derive(Debug)]
pub struct DenseDescriptorHead {
    layers: ConvHead,
    cfg: DenseDescriptorHeadConfig,
    cell: usize,
    store: ParamStore,
}

impl DenseDescriptorHead {
    /// Creates the layers under `scope` for `in_channels` features at stride `cell`.
    pub fn new(
        cfg: &DenseDescriptorHeadConfig,
        in_channels: usize,
        cell: usize,
        scope: &Scope,
        store: ParamStore,
    ) -> Result<Self> {
        cfg.validate(&BuildContext::default())?;
        let layout = ConvHeadLayout {
            in_channels,
            hidden: cfg.hidden,
            out_channels: cfg.dim,
            reflection_pad: cfg.reflection_pad,
            batch_norm: cfg.batch_norm,
            bn_first: cfg.bn_first,
            final_batch_norm: cfg.final_batch_norm,
        };
        Ok(DenseDescriptorHead {
            layers: ConvHead::new(scope, layout)?,
            cfg: cfg.clone(),
            cell,
            store,
        })
    }

    /// The parameter store holding this head's variables.
    pub fn params(&self) -> &ParamStore {
        &self.store
    }

    /// Cell validity `B×(Hc·Wc)` (a cell is valid when all its pixels are).
    fn cell_validity(&self, valid: &Tensor, b: usize, hc: usize, wc: usize) -> Result<Tensor> {
        let (h, w) = (hc * self.cell, wc * self.cell);
        if valid.elem_count() != b * h * w {
            return Err(Error::SizeMismatch {
                what: format!(
                    "dense loss: valid mask {:?} does not match {hc}x{wc} cells ({b}x{h}x{w})",
                    valid.dims()
                ),
            });
        }
        let cells = space_to_depth(
            &valid.to_dtype(DType::F32)?.reshape((b, 1, h, w))?,
            self.cell,
        )?;
        Ok(cells.min(1)?.reshape((b, hc * wc))?)
    }

    /// Cell centres of one image mapped to the common frame by `H⁻¹`, per batch element.
    fn centres(
        &self,
        homographies: &Tensor,
        b: usize,
        hc: usize,
        wc: usize,
    ) -> Result<Vec<Vec<Point>>> {
        if homographies.dims() != [b, 3, 3] {
            return Err(Error::SizeMismatch {
                what: format!(
                    "dense loss: homographies {:?}, need {b}×3×3",
                    homographies.dims()
                ),
            });
        }
        let m = homographies
            .to_dtype(DType::F64)?
            .flatten_all()?
            .to_vec1::<f64>()?;
        let half = (self.cell / 2) as f64;
        (0..b)
            .map(|bi| {
                let r = &m[bi * 9..bi * 9 + 9];
                let h = Homography::from_rows([
                    [r[0], r[1], r[2]],
                    [r[3], r[4], r[5]],
                    [r[6], r[7], r[8]],
                ])?;
                let inv = h.inverse();
                let mut pts = Vec::with_capacity(hc * wc);
                for i in 0..hc {
                    for j in 0..wc {
                        let c = Point::new(
                            (j * self.cell) as f64 + half,
                            (i * self.cell) as f64 + half,
                        );
                        pts.push(inv.apply(c));
                    }
                }
                Ok(pts)
            })
            .collect()
    }
}

impl DenseDescriptorHead {
    /// The loss composed of candle ops on `B×N×N` tensors (devices without the fused op;
    /// the reference for its tests): the positive and negative terms.
    fn composed_loss(
        &self,
        dot: &Tensor,
        c1: &[Vec<Point>],
        c2: &[Vec<Point>],
        v1: &Tensor,
        v2: &Tensor,
        norm: &Tensor,
    ) -> Result<(Tensor, Tensor)> {
        let (b, n, _) = dot.dims3()?;
        let thr2 = self.cfg.threshold * self.cfg.threshold;
        let mut s = vec![0f32; b * n * n];
        for bi in 0..b {
            for (p, a) in c2[bi].iter().enumerate() {
                for (q, c) in c1[bi].iter().enumerate() {
                    let (dx, dy) = (c.x - a.x, c.y - a.y);
                    if dx * dx + dy * dy <= thr2 {
                        s[(bi * n + p) * n + q] = 1.0;
                    }
                }
            }
        }
        let s = Tensor::from_vec(s, (b, n, n), dot.device())?;
        let pos = ((&s * self.cfg.lambda_d)? * relu(&(self.cfg.positive_margin - dot)?)?)?;
        let neg = ((1.0 - &s)? * relu(&(dot - self.cfg.negative_margin)?)?)?;
        let w = v2.unsqueeze(2)?.broadcast_mul(&v1.unsqueeze(1)?)?;
        let reduce =
            |l: Tensor| -> Result<Tensor> { Ok(((l * &w)?.sum((1, 2))? / norm)?.mean_all()?) };
        Ok((reduce(pos)?, reduce(neg)?))
    }
}

impl DescriptorHead for DenseDescriptorHead {
    fn forward_t(&self, features: &Tensor, mode: Mode) -> Result<Tensor> {
        let x = self.layers.forward_t(features, mode.is_train())?;
        l2_normalize(&x, 1, 1e-12)
    }

    fn dim(&self) -> usize {
        self.cfg.dim
    }

    fn loss(
        &self,
        first: &Tensor,
        second: &Tensor,
        first_homography: &Tensor,
        second_homography: &Tensor,
        first_valid: &Tensor,
        second_valid: &Tensor,
    ) -> Result<DescriptorLoss> {
        let (b, d, hc, wc) = first.dims4()?;
        if second.dims() != first.dims() {
            return Err(Error::SizeMismatch {
                what: format!(
                    "dense loss: descriptors {:?} and {:?}",
                    first.dims(),
                    second.dims()
                ),
            });
        }
        let n = hc * wc;
        let c1 = self.centres(first_homography, b, hc, wc)?;
        let c2 = self.centres(second_homography, b, hc, wc)?;
        let d1 = first.to_dtype(DType::F32)?.reshape((b, d, n))?;
        let d2 = second.to_dtype(DType::F32)?.reshape((b, d, n))?;
        // dot[p, q] = ⟨d²_p, d¹_q⟩
        let dot = d2.transpose(1, 2)?.contiguous()?.matmul(&d1)?;
        let (v1, v2) = if self.cfg.use_mask {
            (
                self.cell_validity(first_valid, b, hc, wc)?,
                self.cell_validity(second_valid, b, hc, wc)?,
            )
        } else {
            let ones = Tensor::ones((b, n), DType::F32, first.device())?;
            (ones.clone(), ones)
        };
        // Number of valid pairs per image (all pairs without a mask).
        let norm = (v2.sum(1)? * v1.sum(1)?)?.maximum(1.0)?;
        let (positive, negative) = if dot.device().is_cpu() {
            let op = DenseHinge {
                b,
                n,
                c1,
                c2,
                thr2: self.cfg.threshold * self.cfg.threshold,
                v1: v1.flatten_all()?.to_vec1()?,
                v2: v2.flatten_all()?.to_vec1()?,
                lambda_d: self.cfg.lambda_d as f32,
                positive_margin: self.cfg.positive_margin as f32,
                negative_margin: self.cfg.negative_margin as f32,
            };
            let sums = dot
                .apply_op1(op)?
                .broadcast_div(&norm.unsqueeze(1)?)?
                .mean(0)?;
            (sums.get(0)?, sums.get(1)?)
        } else {
            self.composed_loss(&dot, &c1, &c2, &v1, &v2, &norm)?
        };
        let total = (&positive + &negative)?;
        Ok(DescriptorLoss {
            total,
            positive,
            negative,
        })
    }
}
