//! The per-cell detector losses of the `cell65` head (XPoint, arXiv 2411.07430; fidelity §5.1
//! step 4): weighted cross-entropy, the focal loss (Lin et al., arXiv 1708.02002) and the
//! reference's blend of the two.
//!
//! Shapes: log-probabilities and targets `B×(s²+1)×Hc×Wc` (the last class is the dustbin),
//! cell validity `B×Hc×Wc` → per-cell loss `B×Hc×Wc`; the head masks and normalises it.

use candle_core::{DType, Tensor};
use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Result};

/// The detector loss per cell (the reference's `detector_loss_function`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DetectorLoss {
    /// Cross-entropy with the dustbin class weighted by `dustbin_weight`: `−Σ_c w_c t_c log p_c`
    /// (every shipped training config).
    #[default]
    CrossEntropy,
    /// Focal loss on the unweighted cross-entropy `ce`: `α(1 − e^(−ce))^γ·ce` (the reference
    /// module's own default, `focal_loss`, which no shipped config uses).
    #[serde(alias = "focal_loss")]
    Focal,
    /// `(1 − b)·weighted CE + b·focal`, `b = clamp((0.0015 − r)/0.0015, 0, 1)`, where `r` is
    /// the share of valid cells that the network calls keypoint cells (summed keypoint
    /// probability above the dustbin's): the focal loss takes over as detections die out.
    CrossEntropyFocalBlended,
}

/// The keypoint-cell share below which the blended loss starts to move towards the focal loss.
pub const BLEND_KEYPOINT_RATIO: f64 = 0.0015;

/// Floor of `1 − p_t` before the power: keeps `γ·(1 − p_t)^(γ−1)` finite for `γ < 1` where a
/// cell is predicted exactly (`p_t` rounds to 1); the loss changes by less than `10⁻¹²·ce`.
const FOCAL_FLOOR: f64 = 1e-12;

/// What [`per_cell`] needs of the head's config.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct DetectorLossSettings {
    pub kind: DetectorLoss,
    pub dustbin_weight: f64,
    pub alpha: f64,
    pub gamma: f64,
}

/// Range checks of the focal parameters; errors name the key.
pub(crate) fn validate_focal(alpha: f64, gamma: f64) -> Result<()> {
    if !(alpha.is_finite() && alpha > 0.0 && alpha <= 1.0) {
        return Err(Error::invalid("focal_alpha", alpha, "must be in (0, 1]"));
    }
    if !(gamma.is_finite() && gamma >= 0.0) {
        return Err(Error::invalid(
            "focal_gamma",
            gamma,
            "must be finite and >= 0",
        ));
    }
    Ok(())
}

/// The loss of every cell, `B×Hc×Wc`, before the validity mask.
pub(crate) fn per_cell(
    s: &DetectorLossSettings,
    logp: &Tensor,
    target: &Tensor,
    valid: &Tensor,
) -> Result<Tensor> {
    let k = logp.dim(1)? - 1;
    let weighted = || -> Result<Tensor> {
        let mut w = vec![1f32; k + 1];
        w[k] = s.dustbin_weight as f32;
        let w = Tensor::from_vec(w, (1, k + 1, 1, 1), logp.device())?;
        Ok((target.broadcast_mul(&w)? * logp)?.sum(1)?.neg()?)
    };
    let focal = || -> Result<Tensor> {
        let ce = (target * logp)?.sum(1)?.neg()?;
        let scaled = (&ce * s.alpha)?;
        if s.gamma == 0.0 {
            return Ok(scaled);
        }
        let miss = (1.0 - ce.neg()?.exp()?)?.maximum(FOCAL_FLOOR)?;
        Ok((miss.powf(s.gamma)? * scaled)?)
    };
    match s.kind {
        DetectorLoss::CrossEntropy => weighted(),
        DetectorLoss::Focal => focal(),
        DetectorLoss::CrossEntropyFocalBlended => {
            let b = blend_factor(logp, valid)?;
            Ok(((weighted()? * (1.0 - b))? + (focal()? * b)?)?)
        }
    }
}

/// `clamp((0.0015 − r)/0.0015, 0, 1)` with `r` the share of valid cells whose summed keypoint
/// probability exceeds the dustbin's, over the whole batch (a constant: no gradient, as in the
/// reference, where it comes from a comparison). No valid cell gives `r = 0`.
pub(crate) fn blend_factor(logp: &Tensor, valid: &Tensor) -> Result<f64> {
    let k = logp.dim(1)? - 1;
    let p = logp.detach().exp()?;
    let keypoint = p.narrow(1, 0, k)?.sum(1)?;
    let dustbin = p.narrow(1, k, 1)?.squeeze(1)?;
    let hits = keypoint.gt(&dustbin)?.to_dtype(DType::F32)?;
    let n_valid = f64::from(valid.sum_all()?.to_scalar::<f32>()?);
    let n_hit = f64::from((hits * valid)?.sum_all()?.to_scalar::<f32>()?);
    let r = if n_valid > 0.0 { n_hit / n_valid } else { 0.0 };
    Ok(((BLEND_KEYPOINT_RATIO - r) / BLEND_KEYPOINT_RATIO).clamp(0.0, 1.0))
}
