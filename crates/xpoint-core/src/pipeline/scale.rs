//! Registration of images above the working size: both are shrunk to fit, registered, and the
//! result is mapped back to their own pixels, so reports never show reduced coordinates.

use nalgebra::Matrix3;

use super::{Pipeline, Registration};
use crate::image::Scaled;
use crate::{Error, Features, Homography, Image, Result};

impl Pipeline {
    /// Shrinks whichever image exceeds the working size (or refuses it), registers, and maps
    /// the result back.
    pub(super) fn register_shrunk(&self, first: &Image, second: &Image) -> Result<Registration> {
        let (max, down) = (self.max_pixels, self.downscale);
        let a = Scaled::fit(first, "first image", max, down)?;
        let b = Scaled::fit(second, "second image", max, down)?;
        let mut reg = self.register_fitting(&a.image, &b.image)?;
        reg.to_full_resolution(a.factors(), b.factors())?;
        Ok(reg)
    }
}

/// The map from pixels of an image shrunk by `(sx, sy)` to pixels of the full image, with
/// pixel centres at integers: `x_full = (x + 0.5) / sx − 0.5`.
pub fn full_from_reduced((sx, sy): (f64, f64)) -> Matrix3<f64> {
    Matrix3::new(
        1.0 / sx,
        0.0,
        0.5 / sx - 0.5,
        0.0,
        1.0 / sy,
        0.5 / sy - 0.5,
        0.0,
        0.0,
        1.0,
    )
}

impl Registration {
    /// Maps keypoints and the homography found on shrunk images (factors `(sx, sy)` of the
    /// first and second image, as [`Scaled::factors`]) to the images' own pixels.
    pub fn to_full_resolution(&mut self, first: (f64, f64), second: (f64, f64)) -> Result<()> {
        if first == (1.0, 1.0) && second == (1.0, 1.0) {
            return Ok(());
        }
        self.first.to_full_resolution(first);
        self.second.to_full_resolution(second);
        if let Some(h) = &self.estimate.homography {
            let to_reduced = full_from_reduced(first)
                .try_inverse()
                .ok_or_else(|| Error::msg("a scale factor of zero"))?;
            let m = full_from_reduced(second) * h.matrix() * to_reduced;
            self.estimate.homography = Some(Homography::new(m)?);
        }
        Ok(())
    }
}

impl Features {
    /// Maps keypoints found on an image shrunk by `(sx, sy)` to the image's own pixels (the
    /// characteristic scale by the mean factor).
    pub fn to_full_resolution(&mut self, (sx, sy): (f64, f64)) {
        if (sx, sy) == (1.0, 1.0) {
            return;
        }
        let mean = (sx * sy).sqrt();
        for k in &mut self.keypoints {
            k.x = ((f64::from(k.x) + 0.5) / sx - 0.5) as f32;
            k.y = ((f64::from(k.y) + 0.5) / sy - 0.5) as f32;
            k.scale = k.scale.map(|s| (f64::from(s) / mean) as f32);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::types::Point;

    #[test]
    fn full_from_reduced_keeps_pixel_centres_and_edges() {
        // Halving: reduced pixel 0 covers full pixels 0 and 1 (centre 0.5); the outer edge
        // −0.5 stays −0.5.
        let m = full_from_reduced((0.5, 0.25));
        let h = Homography::new(m).unwrap();
        let p = h.apply(Point::new(0.0, 0.0));
        assert!(
            (p.x - 0.5).abs() < 1e-12 && (p.y - 1.5).abs() < 1e-12,
            "{p:?}"
        );
        let e = h.apply(Point::new(-0.5, -0.5));
        assert!(
            (e.x + 0.5).abs() < 1e-12 && (e.y + 0.5).abs() < 1e-12,
            "{e:?}"
        );
    }
}
