//! Geometric refinement of a homography: Levenberg–Marquardt on the forward reprojection error
//! `Σ ‖H(srcᵢ) − dstᵢ‖²`, as OpenCV's `findHomography(…, 0)` does after its DLT.
//!
//! The optimisation runs in Hartley-normalised coordinates: both normalisations are
//! similarities with isotropic scale, so the cost there is the pixel cost times a constant and
//! the minimiser is the same, while the eight parameters get comparable magnitudes.

use nalgebra::{Matrix3, SMatrix, SVector};

use super::dlt::{check_correspondences, dlt, Normaliser};
use crate::{Homography, Point, Result};

type Mat8 = SMatrix<f64, 8, 8>;
type Vec8 = SVector<f64, 8>;

/// Iterations [`find_homography`] allows its refinement; it converges long before on sane data.
const FIND_ITERATIONS: usize = 100;

/// Refines `h` by Levenberg–Marquardt on the forward reprojection error over all pairs, with
/// eight parameters (the ninth entry fixed at 1 in normalised coordinates). Stops after
/// `max_iterations` accepted or rejected steps, or when the cost stops decreasing.
///
/// Never returns a model with a larger cost than `h`. Errors on fewer than 4 pairs, different
/// lengths and non-finite points.
pub fn refine_lm(
    h: &Homography,
    src: &[Point],
    dst: &[Point],
    max_iterations: usize,
) -> Result<Homography> {
    check_correspondences(src, dst, 4)?;
    let ns = Normaliser::new(src, None)?;
    let nd = Normaliser::new(dst, None)?;
    let s: Vec<(f64, f64)> = src.iter().map(|p| ns.apply(*p)).collect();
    let d: Vec<(f64, f64)> = dst.iter().map(|p| nd.apply(*p)).collect();
    let hn = nd.matrix() * h.matrix() * ns.inverse_matrix();
    // Fixing the last entry needs it away from zero; in centred coordinates it is zero only
    // when the centroid of src maps to infinity, which no usable model does.
    if hn[(2, 2)].abs() <= 1e-9 * hn.norm() {
        return Ok(*h);
    }
    let hn = hn / hn[(2, 2)];
    let mut p = Vec8::from([
        hn[(0, 0)],
        hn[(0, 1)],
        hn[(0, 2)],
        hn[(1, 0)],
        hn[(1, 1)],
        hn[(1, 2)],
        hn[(2, 0)],
        hn[(2, 1)],
    ]);

    let Some((mut jtj, mut jte, mut cost)) = normal_equations(&p, &s, &d) else {
        return Ok(*h);
    };
    let mut lambda = 1e-3;
    for _ in 0..max_iterations {
        let mut a = jtj;
        for i in 0..8 {
            a[(i, i)] += lambda * jtj[(i, i)].max(1e-12);
        }
        let Some(step) = a.cholesky().map(|c| c.solve(&(-jte))) else {
            lambda *= 10.0;
            continue;
        };
        let candidate = p + step;
        match residual_cost(&candidate, &s, &d) {
            Some(c) if c < cost => {
                let decrease = cost - c;
                p = candidate;
                let Some(next) = normal_equations(&p, &s, &d) else {
                    break;
                };
                (jtj, jte, cost) = next;
                lambda = (lambda * 0.1).max(1e-12);
                if decrease <= 1e-14 * cost.max(1e-300) || step.norm() <= 1e-14 * p.norm() {
                    break;
                }
            }
            _ => {
                lambda *= 10.0;
                if lambda > 1e12 {
                    break;
                }
            }
        }
    }
    let hn = Matrix3::new(p[0], p[1], p[2], p[3], p[4], p[5], p[6], p[7], 1.0);
    Homography::new(nd.inverse_matrix() * hn * ns.matrix())
}

/// Least-squares homography `src → dst` as OpenCV's `findHomography(src, dst, 0)` computes it:
/// the normalised [`dlt`] followed by [`refine_lm`] to convergence.
///
/// Errors as [`dlt`] does.
pub fn find_homography(src: &[Point], dst: &[Point]) -> Result<Homography> {
    let h = dlt(src, dst)?;
    refine_lm(&h, src, dst, FIND_ITERATIONS)
}

/// Maps a point with the parameter vector; `None` when it lands on the horizon line.
#[inline]
fn project(p: &Vec8, x: f64, y: f64) -> Option<(f64, f64, f64)> {
    let w = p[6] * x + p[7] * y + 1.0;
    if w.abs() < 1e-300 {
        return None;
    }
    let iw = 1.0 / w;
    Some((
        (p[0] * x + p[1] * y + p[2]) * iw,
        (p[3] * x + p[4] * y + p[5]) * iw,
        iw,
    ))
}

fn residual_cost(p: &Vec8, s: &[(f64, f64)], d: &[(f64, f64)]) -> Option<f64> {
    let mut cost = 0.0;
    for (&(x, y), &(u, v)) in s.iter().zip(d) {
        let (px, py, _) = project(p, x, y)?;
        cost += (px - u).powi(2) + (py - v).powi(2);
    }
    cost.is_finite().then_some(cost)
}

/// `JᵀJ`, `Jᵀe` and the cost `eᵀe` at `p`, with the analytic Jacobian of the projection.
fn normal_equations(p: &Vec8, s: &[(f64, f64)], d: &[(f64, f64)]) -> Option<(Mat8, Vec8, f64)> {
    let mut jtj = Mat8::zeros();
    let mut jte = Vec8::zeros();
    let mut cost = 0.0;
    for (&(x, y), &(u, v)) in s.iter().zip(d) {
        let (px, py, iw) = project(p, x, y)?;
        let (ex, ey) = (px - u, py - v);
        cost += ex * ex + ey * ey;
        let jx = Vec8::from([
            x * iw,
            y * iw,
            iw,
            0.0,
            0.0,
            0.0,
            -x * px * iw,
            -y * px * iw,
        ]);
        let jy = Vec8::from([
            0.0,
            0.0,
            0.0,
            x * iw,
            y * iw,
            iw,
            -x * py * iw,
            -y * py * iw,
        ]);
        jtj.syger(1.0, &jx, &jx, 1.0);
        jtj.syger(1.0, &jy, &jy, 1.0);
        jte += jx * ex + jy * ey;
    }
    // Cholesky reads the lower triangle only, but the damping reads the diagonal: both are set.
    jtj.fill_upper_triangle_with_lower_triangle();
    cost.is_finite().then_some((jtj, jte, cost))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dlt::tests::{hom, points};
    use xpoint_core::testutil::project_fixtures;

    const CORNERS: [Point; 4] = [
        Point::new(0.0, 0.0),
        Point::new(639.0, 0.0),
        Point::new(639.0, 479.0),
        Point::new(0.0, 479.0),
    ];

    fn cost(h: &Homography, src: &[Point], dst: &[Point]) -> f64 {
        src.iter()
            .zip(dst)
            .map(|(s, d)| h.apply(*s).distance(d).powi(2))
            .sum()
    }

    #[test]
    fn matches_opencv_find_homography() {
        let dir = project_fixtures().join("dlt");
        for set in ["exact4", "noisy20", "noisy200"] {
            let src = points(dir.join(format!("{set}_src.npy")));
            let dst = points(dir.join(format!("{set}_dst.npy")));
            let reference = hom(dir.join(format!("{set}_H_findHomography0.npy")));
            let h = find_homography(&src, &dst).unwrap();
            let err = h.corner_error(&reference, &CORNERS);
            println!("{set}: DLT+LM vs findHomography0 corner error {err:e} px");
            assert!(err <= 1e-3, "{set}: corner error vs findHomography {err:e}");
            let plain = dlt(&src, &dst).unwrap();
            assert!(cost(&h, &src, &dst) <= cost(&plain, &src, &dst) * (1.0 + 1e-12));
        }
    }

    #[test]
    fn refinement_never_increases_cost() {
        let h = Homography::from_rows([[0.9, 0.1, 30.0], [-0.1, 1.05, 4.0], [2e-4, 1e-4, 1.0]])
            .unwrap();
        let src: Vec<Point> = (0..30)
            .map(|i| Point::new((i * 71 % 640) as f64, (i * 43 % 480) as f64))
            .collect();
        let dst: Vec<Point> = h
            .apply_all(&src)
            .into_iter()
            .enumerate()
            .map(|(i, p)| Point::new(p.x + ((i % 5) as f64 - 2.0) * 0.3, p.y))
            .collect();
        let start = Homography::from_rows([[0.95, 0.1, 25.0], [-0.1, 1.0, 8.0], [1e-4, 1e-4, 1.0]])
            .unwrap();
        let r = refine_lm(&start, &src, &dst, 50).unwrap();
        assert!(cost(&r, &src, &dst) < cost(&start, &src, &dst));
        assert!(r.corner_error(&h, &CORNERS) < 1.0);
        assert!(refine_lm(&start, &src[..3], &dst[..3], 5).is_err());
    }
}
