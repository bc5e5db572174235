//! The `Homography` type: a validated 3×3 projective map from `src` to `dst` pixels.

use nalgebra::{Matrix3, Vector3};
use serde::{Deserialize, Serialize};

use crate::{Error, Point, Result};

/// A projective transform mapping `src` pixels to `dst` pixels: `dst ~ H · (x, y, 1)`.
///
/// Always finite and non-singular; stored normalised so that `H[2][2] = 1` where possible
/// (otherwise to unit Frobenius norm).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Homography {
    m: Matrix3<f64>,
}

/// Below this `|det|` (after normalisation to unit Frobenius norm) a matrix is treated as singular.
const SINGULAR_EPS: f64 = 1e-12;

impl Homography {
    /// The identity map.
    pub fn identity() -> Self {
        Homography {
            m: Matrix3::identity(),
        }
    }

    /// Validates and normalises a matrix.
    pub fn new(m: Matrix3<f64>) -> Result<Self> {
        Self::checked(m).ok_or_else(|| {
            if m.iter().any(|v| !v.is_finite()) {
                Error::NonFinite(format!("homography {:?}", m.as_slice()))
            } else if m.norm() == 0.0 {
                Error::Degenerate("homography is the zero matrix".into())
            } else {
                Error::Degenerate(format!("homography is singular: {:?}", rows_of(&m)))
            }
        })
    }

    /// [`Self::new`] without the reason: for loops that discard degenerate candidates by the
    /// thousand (minimal solvers), where formatting the message would cost more than the
    /// solve.
    pub fn checked(m: Matrix3<f64>) -> Option<Self> {
        if m.iter().any(|v| !v.is_finite()) {
            return None;
        }
        let norm = m.norm();
        if norm == 0.0 {
            return None;
        }
        let unit = m / norm;
        if unit.determinant().abs() < SINGULAR_EPS {
            return None;
        }
        Some(Homography { m: normalise(unit) })
    }

    /// From a row-major `[[a, b, c], [d, e, f], [g, h, i]]`.
    pub fn from_rows(rows: [[f64; 3]; 3]) -> Result<Self> {
        Self::new(Matrix3::from_fn(|r, c| rows[r][c]))
    }

    /// Row-major entries.
    pub fn to_rows(&self) -> [[f64; 3]; 3] {
        rows_of(&self.m)
    }

    /// The underlying matrix.
    pub fn matrix(&self) -> &Matrix3<f64> {
        &self.m
    }

    /// Maps `p`; `None` when `p` goes to infinity (on the horizon line).
    pub fn try_apply(&self, p: Point) -> Option<Point> {
        let v = self.m * Vector3::new(p.x, p.y, 1.0);
        if v.z.abs() < f64::EPSILON * (v.x.abs() + v.y.abs()).max(1.0) {
            return None;
        }
        Some(Point::new(v.x / v.z, v.y / v.z))
    }

    /// Maps `p`; points on the horizon line map to non-finite coordinates.
    pub fn apply(&self, p: Point) -> Point {
        let v = self.m * Vector3::new(p.x, p.y, 1.0);
        Point::new(v.x / v.z, v.y / v.z)
    }

    /// Maps every point.
    pub fn apply_all(&self, pts: &[Point]) -> Vec<Point> {
        pts.iter().map(|p| self.apply(*p)).collect()
    }

    /// The inverse map (`dst → src`).
    pub fn inverse(&self) -> Homography {
        // Non-singularity is an invariant, so the inverse exists; fall back to the adjugate
        // (the inverse up to scale) if nalgebra's pivoting still refuses.
        let inv = self.m.try_inverse().unwrap_or_else(|| adjugate(&self.m));
        Homography {
            m: normalise(inv / inv.norm()),
        }
    }

    /// `self ∘ first`: applies `first`, then `self`.
    pub fn after(&self, first: &Homography) -> Result<Homography> {
        Homography::new(self.m * first.m)
    }

    /// `then ∘ self`: applies `self`, then `then`.
    pub fn then(&self, then: &Homography) -> Result<Homography> {
        then.after(self)
    }

    /// Mean distance between the images of `corners` under `self` and `other`.
    pub fn corner_error(&self, other: &Homography, corners: &[Point]) -> f64 {
        if corners.is_empty() {
            return 0.0;
        }
        let sum: f64 = corners
            .iter()
            .map(|c| self.apply(*c).distance(&other.apply(*c)))
            .sum();
        sum / corners.len() as f64
    }

    /// Mean corner error over the image corners `(0,0), (w−1,0), (w−1,h−1), (0,h−1)`.
    pub fn image_corner_error(&self, other: &Homography, width: usize, height: usize) -> f64 {
        self.corner_error(other, &image_corners(width, height))
    }
}

/// The four pixel-centre corners of a `width × height` image: TL, TR, BR, BL.
pub fn image_corners(width: usize, height: usize) -> [Point; 4] {
    let (w, h) = (
        width.saturating_sub(1) as f64,
        height.saturating_sub(1) as f64,
    );
    [
        Point::new(0.0, 0.0),
        Point::new(w, 0.0),
        Point::new(w, h),
        Point::new(0.0, h),
    ]
}

fn normalise(m: Matrix3<f64>) -> Matrix3<f64> {
    let s = m[(2, 2)];
    // Divide by H[2][2] unless it is tiny compared with the rest (then keep unit norm).
    if s.abs() > 1e-9 * m.norm() {
        m / s
    } else {
        m
    }
}

fn adjugate(m: &Matrix3<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| {
        let rows: Vec<usize> = (0..3).filter(|&i| i != c).collect();
        let cols: Vec<usize> = (0..3).filter(|&j| j != r).collect();
        let minor = m[(rows[0], cols[0])] * m[(rows[1], cols[1])]
            - m[(rows[0], cols[1])] * m[(rows[1], cols[0])];
        if (r + c) % 2 == 0 {
            minor
        } else {
            -minor
        }
    })
}

fn rows_of(m: &Matrix3<f64>) -> [[f64; 3]; 3] {
    [
        [m[(0, 0)], m[(0, 1)], m[(0, 2)]],
        [m[(1, 0)], m[(1, 1)], m[(1, 2)]],
        [m[(2, 0)], m[(2, 1)], m[(2, 2)]],
    ]
}

impl Serialize for Homography {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        self.to_rows().serialize(s)
    }
}

impl<'de> Deserialize<'de> for Homography {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let rows = <[[f64; 3]; 3]>::deserialize(d)?;
        Homography::from_rows(rows).map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_matrices_are_refused_with_their_reason() {
        let cases = [
            (Matrix3::identity() * f64::NAN, "homography ["),
            (Matrix3::zeros(), "zero matrix"),
            (
                Matrix3::new(1.0, 2.0, 3.0, 2.0, 4.0, 6.0, 0.0, 0.0, 1.0),
                "singular",
            ),
        ];
        for (m, reason) in cases {
            assert!(Homography::checked(m).is_none());
            let e = Homography::new(m).unwrap_err().to_string();
            assert!(e.contains(reason), "{e}");
        }
        let m = Matrix3::new(2.0, 0.1, 3.0, 0.0, 2.0, -1.0, 0.0, 0.0, 2.0);
        let h = Homography::new(m).unwrap();
        assert_eq!(Homography::checked(m).unwrap(), h);
        assert_eq!(h.matrix()[(2, 2)], 1.0);
    }
}
