//! Homographies of the range that real registration meets: a rotation, a scale, two
//! perspective terms and a shift, all about the image centre (the range of ReDFeat's VIS-IR
//! benchmark). Unlike [`crate::sample_homography`], which zooms out onto a patch as the
//! reference's training and test warps do, these keep the image at its size.

use rand::Rng;
use serde::{Deserialize, Serialize};

use crate::{Error, Homography, Result};

/// The range of [`sample_centred_homography`]; every draw is uniform in it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct WarpRange {
    /// Largest rotation either way, in degrees (15).
    pub max_rotation_deg: f64,
    /// Smallest and largest scale (0.85, 1.15).
    pub scale: [f64; 2],
    /// Largest perspective term either way, per pixel from the centre (5·10⁻⁴).
    pub max_perspective: f64,
    /// Largest shift either way along each axis, in pixels (30).
    pub max_shift_px: f64,
}

impl Default for WarpRange {
    fn default() -> Self {
        WarpRange {
            max_rotation_deg: 15.0,
            scale: [0.85, 1.15],
            max_perspective: 5e-4,
            max_shift_px: 30.0,
        }
    }
}

impl WarpRange {
    /// Checks that every bound is finite, non-negative and the scale range is positive and
    /// ordered; errors name the key.
    pub fn validate(&self) -> Result<()> {
        let non_neg = [
            ("max_rotation_deg", self.max_rotation_deg),
            ("max_perspective", self.max_perspective),
            ("max_shift_px", self.max_shift_px),
        ];
        for (key, v) in non_neg {
            if !(v.is_finite() && v >= 0.0) {
                return Err(Error::invalid(key, v, "must be finite and non-negative"));
            }
        }
        let [lo, hi] = self.scale;
        if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
            return Err(Error::invalid(
                "scale",
                format!("[{lo}, {hi}]"),
                "must be two positive numbers, smallest first",
            ));
        }
        if self.max_rotation_deg > 180.0 {
            return Err(Error::invalid(
                "max_rotation_deg",
                self.max_rotation_deg,
                "must be at most 180",
            ));
        }
        Ok(())
    }
}

/// Draws `T(c + t) · M · T(−c)` for a `width × height` image with centre `c` (pixel centres at
/// integers, so `c = ((W − 1)/2, (H − 1)/2)`), where
/// `M = [[s·cos θ, −s·sin θ, 0], [s·sin θ, s·cos θ, 0], [p₁, p₂, 1]]`. The draws come in the
/// order θ, s, p₁, p₂, tₓ, t_y. Errors on an invalid range, an empty image, or (only possible
/// with large perspective terms) a draw that folds the image.
pub fn sample_centred_homography<R: Rng + ?Sized>(
    width: usize,
    height: usize,
    range: &WarpRange,
    rng: &mut R,
) -> Result<Homography> {
    range.validate()?;
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            "image size",
            format!("{width}x{height}"),
            "must be non-empty",
        ));
    }
    let sym = |rng: &mut R, a: f64| {
        if a > 0.0 {
            rng.random_range(-a..=a)
        } else {
            0.0
        }
    };
    let theta = sym(rng, range.max_rotation_deg).to_radians();
    let [lo, hi] = range.scale;
    let s = if hi > lo {
        rng.random_range(lo..=hi)
    } else {
        lo
    };
    let p1 = sym(rng, range.max_perspective);
    let p2 = sym(rng, range.max_perspective);
    let tx = sym(rng, range.max_shift_px);
    let ty = sym(rng, range.max_shift_px);
    let (cx, cy) = ((width as f64 - 1.0) / 2.0, (height as f64 - 1.0) / 2.0);
    let m = nalgebra::Matrix3::new(
        s * theta.cos(),
        -s * theta.sin(),
        0.0,
        s * theta.sin(),
        s * theta.cos(),
        0.0,
        p1,
        p2,
        1.0,
    );
    let to_centre = nalgebra::Matrix3::new(1.0, 0.0, -cx, 0.0, 1.0, -cy, 0.0, 0.0, 1.0);
    let back = nalgebra::Matrix3::new(1.0, 0.0, cx + tx, 0.0, 1.0, cy + ty, 0.0, 0.0, 1.0);
    let h = Homography::new(back * m * to_centre)?;
    // The image must stay on one side of the line at infinity, or the warp folds it.
    let corners = crate::image_corners(width, height);
    let w_of = |x: f64, y: f64| p1 * (x - cx) + p2 * (y - cy) + 1.0;
    if corners.iter().any(|c| w_of(c.x, c.y) <= 1e-3) {
        return Err(Error::Degenerate(format!(
            "perspective terms ({p1}, {p2}) fold a {width}x{height} image"
        )));
    }
    Ok(h)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Point;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn the_centre_moves_by_the_shift_alone() {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let range = WarpRange {
            max_perspective: 0.0,
            ..WarpRange::default()
        };
        for _ in 0..20 {
            let h = sample_centred_homography(641, 481, &range, &mut rng).unwrap();
            let c = h.apply(Point::new(320.0, 240.0));
            assert!((c.x - 320.0).abs() <= 30.0 + 1e-9, "{c:?}");
            assert!((c.y - 240.0).abs() <= 30.0 + 1e-9, "{c:?}");
        }
    }

    #[test]
    fn draws_stay_in_range() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let range = WarpRange::default();
        for _ in 0..200 {
            let h = sample_centred_homography(640, 512, &range, &mut rng).unwrap();
            let m = h.matrix() / h.matrix()[(2, 2)];
            // Without perspective the linear part is s·R: its determinant is s² up to the
            // perspective's small contribution at the centre.
            let (cx, cy) = (319.5, 255.5);
            let w = m[(2, 0)] * cx + m[(2, 1)] * cy + 1.0;
            assert!((m[(2, 0)] / w).abs() <= 5e-4 * 1.2 && (m[(2, 1)] / w).abs() <= 5e-4 * 1.2);
            let p = h.apply(Point::new(cx + 100.0, cy));
            let q = h.apply(Point::new(cx, cy));
            let len = p.distance(&q);
            assert!(
                (100.0 * 0.85 * 0.9..=100.0 * 1.15 * 1.1).contains(&len),
                "{len}"
            );
        }
    }

    #[test]
    fn zero_range_is_the_identity_and_bad_ranges_are_errors() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let zero = WarpRange {
            max_rotation_deg: 0.0,
            scale: [1.0, 1.0],
            max_perspective: 0.0,
            max_shift_px: 0.0,
        };
        let h = sample_centred_homography(10, 10, &zero, &mut rng).unwrap();
        assert!((h.matrix() - nalgebra::Matrix3::identity()).norm() < 1e-12);
        let bad = WarpRange {
            scale: [1.2, 0.9],
            ..WarpRange::default()
        };
        let e = sample_centred_homography(10, 10, &bad, &mut rng).unwrap_err();
        assert!(e.to_string().contains("scale"), "{e}");
        let nan = WarpRange {
            max_shift_px: f64::NAN,
            ..WarpRange::default()
        };
        assert!(sample_centred_homography(10, 10, &nan, &mut rng).is_err());
        let folding = WarpRange {
            max_perspective: 0.5,
            ..WarpRange::default()
        };
        let folded =
            (0..50).any(|_| sample_centred_homography(100, 100, &folding, &mut rng).is_err());
        assert!(folded);
    }
}
