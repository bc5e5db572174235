//! Parameters of the random homography sampler (fidelity §1.1, §1.2): plain data with defaults.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Parameters of [`crate::sample_homography`]. Defaults are the reference function's
/// own defaults (fidelity §1.1); the shipped export and training configs override some of them.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HomographyParams {
    /// Enable the keystone (perspective) displacement.
    pub perspective: bool,
    /// Enable scaling about the patch centroid.
    pub scaling: bool,
    /// Enable rotation about the patch centroid.
    pub rotation: bool,
    /// Enable translation.
    pub translation: bool,
    /// Number of candidate scales drawn.
    pub n_scales: usize,
    /// Number of candidate angles drawn.
    pub n_angles: usize,
    /// Scale factors are drawn from `U(1 − a, 1 + a)`.
    pub scaling_amplitude: f64,
    /// Horizontal keystone range (normalised units).
    pub perspective_amplitude_x: f64,
    /// Vertical keystone range (normalised units).
    pub perspective_amplitude_y: f64,
    /// Side of the initial centred patch (normalised).
    pub patch_ratio: f64,
    /// Angles are drawn from `U(−max_angle, max_angle)` (radians).
    pub max_angle: f64,
    /// If false, every transform must keep the patch inside the image.
    pub allow_artifacts: bool,
    /// Extra translation beyond the in-bounds range (only with artifacts allowed).
    pub translation_overflow: f64,
    /// Use the corner-perturbation (DeTone) variant of fidelity §1.2 instead.
    pub corner_homography: Option<CornerHomographyParams>,
}

impl Default for HomographyParams {
    fn default() -> Self {
        HomographyParams {
            perspective: true,
            scaling: true,
            rotation: true,
            translation: true,
            n_scales: 10,
            n_angles: 25,
            scaling_amplitude: 0.2,
            perspective_amplitude_x: 0.1,
            perspective_amplitude_y: 0.1,
            patch_ratio: 0.8,
            max_angle: std::f64::consts::FRAC_PI_2,
            allow_artifacts: true,
            translation_overflow: 0.1,
            corner_homography: None,
        }
    }
}

/// The corner-perturbation variant (fidelity §1.2).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CornerHomographyParams {
    /// Side of the square patch in pixels.
    pub patch_size: usize,
    /// Maximum integer displacement of each corner coordinate in pixels.
    pub rho: usize,
}

impl Default for CornerHomographyParams {
    fn default() -> Self {
        CornerHomographyParams {
            patch_size: 128,
            rho: 32,
        }
    }
}

impl HomographyParams {
    /// Checks every range; errors name the parameter.
    pub fn validate(&self) -> Result<()> {
        let unit = |k: &str, v: f64, lo: f64, hi: f64| {
            if v.is_finite() && v >= lo && v <= hi {
                Ok(())
            } else {
                Err(Error::invalid(k, v, format!("must be in [{lo}, {hi}]")))
            }
        };
        unit("scaling_amplitude", self.scaling_amplitude, 0.0, 0.99)?;
        unit(
            "perspective_amplitude_x",
            self.perspective_amplitude_x,
            0.0,
            1.0,
        )?;
        unit(
            "perspective_amplitude_y",
            self.perspective_amplitude_y,
            0.0,
            1.0,
        )?;
        unit("patch_ratio", self.patch_ratio, 0.01, 1.0)?;
        unit("max_angle", self.max_angle, 0.0, std::f64::consts::PI)?;
        unit("translation_overflow", self.translation_overflow, 0.0, 1.0)?;
        if self.scaling && self.n_scales == 0 {
            return Err(Error::invalid(
                "n_scales",
                0,
                "must be at least 1 when scaling is enabled",
            ));
        }
        if self.rotation && self.n_angles == 0 {
            return Err(Error::invalid(
                "n_angles",
                0,
                "must be at least 1 when rotation is enabled",
            ));
        }
        if let Some(c) = &self.corner_homography {
            if c.patch_size == 0 {
                return Err(Error::invalid(
                    "corner_homography.patch_size",
                    0,
                    "must be positive",
                ));
            }
        }
        Ok(())
    }
}
