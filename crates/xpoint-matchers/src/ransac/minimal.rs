//! The 4-point minimal solver with its degeneracy checks.
//!
//! The homography through four correspondences is built from projective bases: `B` maps the
//! canonical basis `e₁, e₂, e₃, (1, 1, 1)` to the four points, so `H = B_dst · B_src⁻¹`. That is
//! two 3×3 solves instead of an 8×8 one, and exact up to rounding.

use nalgebra::{Matrix3, Vector3};
use xpoint_core::{Homography, Point};

/// Triplets whose orientation is compared between the two images.
const TRIPLETS: [[usize; 3]; 4] = [[0, 1, 2], [0, 1, 3], [0, 2, 3], [1, 2, 3]];

/// Below this sine of the angle at the first vertex, three points count as collinear.
const COLLINEAR_SINE: f64 = 1e-3;

/// Twice the signed area of triangle `abc`, and whether it is too flat to trust.
fn orientation(a: Point, b: Point, c: Point) -> (f64, bool) {
    let (ux, uy, vx, vy) = (b.x - a.x, b.y - a.y, c.x - a.x, c.y - a.y);
    let cross = ux * vy - uy * vx;
    let scale = (ux * ux + uy * uy).sqrt() * (vx * vx + vy * vy).sqrt();
    (cross, cross.abs() <= COLLINEAR_SINE * scale)
}

/// True when the sample can give a trustworthy model: no three points collinear in either
/// image, and every triplet keeps (or every triplet flips) its orientation. A homography maps
/// all four points consistently only when they lie on one side of its horizon line, so mixed
/// orientations cannot come from a correct model.
pub fn sample_is_good(src: &[Point; 4], dst: &[Point; 4]) -> bool {
    let mut sign = 0.0;
    for t in TRIPLETS {
        let (cs, flat_s) = orientation(src[t[0]], src[t[1]], src[t[2]]);
        let (cd, flat_d) = orientation(dst[t[0]], dst[t[1]], dst[t[2]]);
        if flat_s || flat_d {
            return false;
        }
        let s = (cs * cd).signum();
        if sign == 0.0 {
            sign = s;
        } else if s != sign {
            return false;
        }
    }
    true
}

/// The matrix taking `e₁, e₂, e₃, (1,1,1)` to the four points; `None` when three are collinear.
fn basis(p: &[Point; 4]) -> Option<Matrix3<f64>> {
    let m = Matrix3::new(
        p[0].x, p[1].x, p[2].x, p[0].y, p[1].y, p[2].y, 1.0, 1.0, 1.0,
    );
    let l = m.lu().solve(&Vector3::new(p[3].x, p[3].y, 1.0))?;
    Some(Matrix3::from_columns(&[
        m.column(0) * l[0],
        m.column(1) * l[1],
        m.column(2) * l[2],
    ]))
}

/// The homography through four correspondences, or `None` for a degenerate sample (see
/// [`sample_is_good`]) or a singular result.
pub fn solve_four(src: &[Point; 4], dst: &[Point; 4]) -> Option<Homography> {
    if !sample_is_good(src, dst) {
        return None;
    }
    let bs = basis(src)?;
    let bd = basis(dst)?;
    let inv = bs.try_inverse()?;
    Homography::checked(bd * inv)
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_geometry::perspective_transform;

    const SRC: [Point; 4] = [
        Point::new(10.0, 20.0),
        Point::new(600.0, 35.0),
        Point::new(580.0, 470.0),
        Point::new(40.0, 420.0),
    ];

    #[test]
    fn agrees_with_perspective_transform() {
        let dst = [
            Point::new(30.0, 5.0),
            Point::new(610.0, 60.0),
            Point::new(500.0, 440.0),
            Point::new(-20.0, 400.0),
        ];
        let h = solve_four(&SRC, &dst).unwrap();
        let r = perspective_transform(&SRC, &dst).unwrap();
        assert!(h.corner_error(&r, &SRC) < 1e-9);
        for (s, d) in SRC.iter().zip(&dst) {
            assert!(h.apply(*s).distance(d) < 1e-9);
        }
    }

    #[test]
    fn rejects_degenerate_samples() {
        let mut line = SRC;
        line[2] = Point::new(305.0, 27.5); // on the segment 0–1
        assert!(solve_four(&line, &SRC).is_none());
        assert!(solve_four(&SRC, &line).is_none());
        let mut twice = SRC;
        twice[3] = twice[0];
        assert!(solve_four(&twice, &SRC).is_none());
        // Swapping two destination points twists the quadrilateral: mixed orientations.
        let twisted = [SRC[0], SRC[2], SRC[1], SRC[3]];
        assert!(solve_four(&SRC, &twisted).is_none());
        // A mirror flips every triplet consistently and is a valid homography.
        let mirror = SRC.map(|p| Point::new(-p.x, p.y));
        assert!(solve_four(&SRC, &mirror).is_some());
    }
}
