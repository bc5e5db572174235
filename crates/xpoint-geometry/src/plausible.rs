//! Whether a homography is a plausible registration of one camera's view onto another's over
//! a region (the image, or the extent of its keypoints): the region stays in front of the
//! camera (no horizon line crosses it), keeps its orientation (no fold, no mirror) and changes
//! its area by a bounded factor. Robust estimators on cross-modal matches otherwise return
//! models with many chance "inliers" that collapse the image onto a line or a point, or tear
//! it across the horizon.

use serde::{Deserialize, Serialize};

use crate::{Error, Homography, Point, Result};

/// The plausibility test of a rejector (`plausible:` in `type: magsac` and `type: ransac`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Plausibility {
    /// Largest factor by which the model may grow or shrink the region's area (default 16,
    /// a scale change of 4 along each side).
    pub max_area_change: f64,
    /// Whether a mirrored view is allowed (default false: two cameras never see a mirror image).
    pub allow_mirror: bool,
}

impl Default for Plausibility {
    fn default() -> Self {
        Plausibility {
            max_area_change: 16.0,
            allow_mirror: false,
        }
    }
}

/// Why a model is not plausible.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Implausible {
    /// Part of the region maps to or beyond the horizon.
    Horizon,
    /// The mapped region is not a convex quadrilateral of one orientation (in front of the
    /// camera a box always maps to a convex one, so this catches rounding at the limit).
    Folds,
    /// The mapped region is a mirror image.
    Mirrors,
    /// The area changes by this factor (≥ 1 shrinks or grows beyond the bound).
    Area(f64),
}

impl std::fmt::Display for Implausible {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Implausible::Horizon => {
                write!(f, "the model maps part of the image beyond its horizon")
            }
            Implausible::Folds => write!(f, "the model folds the image"),
            Implausible::Mirrors => write!(f, "the model mirrors the image"),
            Implausible::Area(r) => write!(
                f,
                "the model changes the image's area by a factor of {r:.3}"
            ),
        }
    }
}

impl Plausibility {
    /// Checks the settings; errors name the key.
    pub fn check(&self) -> Result<()> {
        if !(self.max_area_change.is_finite() && self.max_area_change >= 1.0) {
            return Err(Error::invalid(
                "plausible.max_area_change",
                self.max_area_change,
                "must be a finite factor of at least 1",
            ));
        }
        Ok(())
    }

    /// Tests `h` over the axis-aligned box `[x0, x1] × [y0, y1]`.
    pub fn test(
        &self,
        h: &Homography,
        (x0, y0, x1, y1): (f64, f64, f64, f64),
    ) -> std::result::Result<(), Implausible> {
        let corners = [
            Point::new(x0, y0),
            Point::new(x1, y0),
            Point::new(x1, y1),
            Point::new(x0, y1),
        ];
        let m = h.matrix();
        // The denominator is affine in (x, y): one sign at the four corners means one sign over
        // the whole box.
        let w: Vec<f64> = corners
            .iter()
            .map(|p| m[(2, 0)] * p.x + m[(2, 1)] * p.y + m[(2, 2)])
            .collect();
        let scale = w.iter().fold(0.0f64, |a, v| a.max(v.abs()));
        let tiny = 1e-12 * scale * scale;
        if w.iter().any(|&v| v.is_nan() || v * w[0] <= tiny) {
            return Err(Implausible::Horizon);
        }
        let q: Vec<Point> = corners.iter().map(|p| h.apply(*p)).collect();
        if q.iter().any(|p| !(p.x.is_finite() && p.y.is_finite())) {
            return Err(Implausible::Horizon);
        }
        // Turn direction at each vertex: all one sign for a convex quadrilateral.
        let turn = |i: usize| {
            let (a, b, c) = (q[i], q[(i + 1) % 4], q[(i + 2) % 4]);
            (b.x - a.x) * (c.y - b.y) - (b.y - a.y) * (c.x - b.x)
        };
        let turns = [turn(0), turn(1), turn(2), turn(3)];
        let positive = turns.iter().all(|&t| t > 0.0);
        if !positive && !turns.iter().all(|&t| t < 0.0) {
            return Err(Implausible::Folds);
        }
        // The box's own corners turn positively (x right, y down, as listed).
        if !positive && !self.allow_mirror {
            return Err(Implausible::Mirrors);
        }
        let area = 0.5
            * (0..4)
                .map(|i| q[i].x * q[(i + 1) % 4].y - q[(i + 1) % 4].x * q[i].y)
                .sum::<f64>()
                .abs();
        let before = (x1 - x0) * (y1 - y0);
        if before > 0.0 {
            let ratio = area / before;
            if !(ratio * self.max_area_change >= 1.0 && ratio <= self.max_area_change) {
                return Err(Implausible::Area(ratio));
            }
        }
        Ok(())
    }
}

/// The bounding box `(x0, y0, x1, y1)` of points (zero-sized for one point; `None` for none).
pub fn bounding_box(points: &[Point]) -> Option<(f64, f64, f64, f64)> {
    let first = points.first()?;
    Some(points.iter().fold(
        (first.x, first.y, first.x, first.y),
        |(x0, y0, x1, y1), p| (x0.min(p.x), y0.min(p.y), x1.max(p.x), y1.max(p.y)),
    ))
}

#[cfg(test)]
mod tests {
    use super::*;

    const BOX: (f64, f64, f64, f64) = (0.0, 0.0, 639.0, 511.0);

    fn h(rows: [[f64; 3]; 3]) -> Homography {
        Homography::from_rows(rows).unwrap()
    }

    #[test]
    fn registrations_of_the_benchmark_range_pass() {
        let p = Plausibility::default();
        assert_eq!(p.test(&Homography::identity(), BOX), Ok(()));
        // 15° rotation, scale 1.15, a shift and the benchmark's perspective terms.
        let (c, s) = (
            15f64.to_radians().cos() * 1.15,
            15f64.to_radians().sin() * 1.15,
        );
        assert_eq!(
            p.test(&h([[c, -s, 30.0], [s, c, -30.0], [5e-4, -5e-4, 1.0]]), BOX),
            Ok(())
        );
        // 180° rotation (the shipped infrared/optical pair) is not a mirror.
        assert_eq!(
            p.test(
                &h([[-1.0, 0.0, 639.0], [0.0, -1.0, 511.0], [0.0, 0.0, 1.0]]),
                BOX
            ),
            Ok(())
        );
        // A negative overall scale is the same model.
        assert_eq!(
            p.test(
                &h([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]]),
                BOX
            ),
            Ok(())
        );
    }

    #[test]
    fn degenerate_models_are_named() {
        let p = Plausibility::default();
        // A horizon through the image: w = 1 − x/300 changes sign at x = 300.
        let horizon = h([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 300.0, 0.0, 1.0]]);
        assert_eq!(p.test(&horizon, BOX), Err(Implausible::Horizon));
        let mirror = h([[-1.0, 0.0, 639.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]);
        assert_eq!(p.test(&mirror, BOX), Err(Implausible::Mirrors));
        let allowed = Plausibility {
            allow_mirror: true,
            ..Plausibility::default()
        };
        assert_eq!(allowed.test(&mirror, BOX), Ok(()));
        let collapse = h([[0.1, 0.0, 0.0], [0.0, 0.1, 0.0], [0.0, 0.0, 1.0]]);
        assert!(
            matches!(p.test(&collapse, BOX), Err(Implausible::Area(r)) if (r - 0.01).abs() < 1e-9)
        );
        let grow = h([[5.0, 0.0, 0.0], [0.0, 5.0, 0.0], [0.0, 0.0, 1.0]]);
        assert!(matches!(p.test(&grow, BOX), Err(Implausible::Area(_))));
        // A model from a real failure: it sends the box's corners behind the camera.
        let torn = h([
            [192.93546574731974, -84.21158179053656, -873.292674113299],
            [157.5705870868399, -79.21130068229053, 426.71509863501575],
            [0.3132378753725351, -0.14602113560563107, 1.0],
        ]);
        assert!(p.test(&torn, BOX).is_err());
    }

    #[test]
    fn a_horizon_just_outside_the_box_is_allowed() {
        // A strong perspective whose horizon (x = 700) lies just outside the box keeps it
        // convex and in front.
        let p = Plausibility {
            max_area_change: 1e9,
            ..Plausibility::default()
        };
        let near = h([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [-1.0 / 700.0, 0.0, 1.0]]);
        assert_eq!(p.test(&near, BOX), Ok(()));
    }

    #[test]
    fn settings_and_boxes() {
        assert!(Plausibility {
            max_area_change: 0.5,
            ..Plausibility::default()
        }
        .check()
        .is_err());
        assert!(Plausibility {
            max_area_change: f64::NAN,
            ..Plausibility::default()
        }
        .check()
        .is_err());
        assert!(bounding_box(&[]).is_none());
        let b = bounding_box(&[Point::new(3.0, 4.0), Point::new(-1.0, 9.0)]).unwrap();
        assert_eq!(b, (-1.0, 4.0, 3.0, 9.0));
    }
}
