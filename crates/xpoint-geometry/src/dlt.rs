//! Homographies from point correspondences by the direct linear transform (DLT), with
//! Hartley normalisation (Hartley & Zisserman, *Multiple View Geometry*, alg. 4.2).
//!
//! The algebraic system is solved through its 9×9 normal matrix: the normalisation keeps it
//! well conditioned, and accumulating 9×9 sums is what makes the weighted variant cheap enough
//! for MAGSAC++'s iteratively reweighted refits.

use nalgebra::{Matrix3, SMatrix};

use crate::{Error, Homography, Point, Result};

/// A similarity `p ↦ s·(p − c)` that moves the (weighted) centroid to the origin and makes the
/// mean distance to it `√2`, as Hartley's normalisation prescribes.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Normaliser {
    /// Centroid x.
    pub cx: f64,
    /// Centroid y.
    pub cy: f64,
    /// Isotropic scale.
    pub scale: f64,
}

impl Normaliser {
    /// The normaliser of `pts`, each counted with its weight (all 1 when `weights` is `None`).
    ///
    /// Errors with [`Error::Degenerate`] when all weighted points coincide.
    pub fn new(pts: &[Point], weights: Option<&[f64]>) -> Result<Self> {
        let w = |i: usize| weights.map_or(1.0, |w| w[i]);
        let (mut sw, mut sx, mut sy) = (0.0, 0.0, 0.0);
        for (i, p) in pts.iter().enumerate() {
            sw += w(i);
            sx += w(i) * p.x;
            sy += w(i) * p.y;
        }
        if sw <= 0.0 {
            return Err(Error::Degenerate(
                "all correspondence weights are zero".into(),
            ));
        }
        let (cx, cy) = (sx / sw, sy / sw);
        let mean: f64 = pts
            .iter()
            .enumerate()
            .map(|(i, p)| w(i) * (p.x - cx).hypot(p.y - cy))
            .sum::<f64>()
            / sw;
        // Relative to the coordinate magnitude, so that far-away but distinct points still pass.
        if mean.is_nan() || mean <= 1e-12 * (cx.abs() + cy.abs()).max(1.0) {
            return Err(Error::Degenerate("all points coincide".into()));
        }
        Ok(Normaliser {
            cx,
            cy,
            scale: std::f64::consts::SQRT_2 / mean,
        })
    }

    /// The normalised coordinates of `p`.
    #[inline]
    pub fn apply(&self, p: Point) -> (f64, f64) {
        (self.scale * (p.x - self.cx), self.scale * (p.y - self.cy))
    }

    /// The normalisation as a 3×3 matrix.
    pub fn matrix(&self) -> Matrix3<f64> {
        let s = self.scale;
        Matrix3::new(s, 0.0, -s * self.cx, 0.0, s, -s * self.cy, 0.0, 0.0, 1.0)
    }

    /// The inverse of [`Normaliser::matrix`].
    pub fn inverse_matrix(&self) -> Matrix3<f64> {
        let r = 1.0 / self.scale;
        Matrix3::new(r, 0.0, self.cx, 0.0, r, self.cy, 0.0, 0.0, 1.0)
    }
}

/// Checks the inputs shared by every estimator from correspondences: equal lengths, at least
/// `needed` pairs, finite coordinates.
pub fn check_correspondences(src: &[Point], dst: &[Point], needed: usize) -> Result<()> {
    if src.len() != dst.len() {
        return Err(Error::SizeMismatch {
            what: format!("{} src points but {} dst points", src.len(), dst.len()),
        });
    }
    if let Some(i) = src.iter().position(|p| !p.is_finite()) {
        return Err(Error::NonFinite(format!("src point {i}: {:?}", src[i])));
    }
    if let Some(i) = dst.iter().position(|p| !p.is_finite()) {
        return Err(Error::NonFinite(format!("dst point {i}: {:?}", dst[i])));
    }
    if src.len() < needed {
        return Err(Error::TooFew {
            what: "correspondences".into(),
            needed,
            got: src.len(),
        });
    }
    Ok(())
}

/// The normalised DLT homography `src → dst` from at least 4 correspondences; with more than
/// 4 it is the algebraic least-squares solution (no geometric refinement, see
/// [`crate::find_homography`] for that).
///
/// Errors on fewer than 4 pairs, different lengths, non-finite points, and degenerate
/// configurations (coincident or collinear points, singular result).
pub fn dlt(src: &[Point], dst: &[Point]) -> Result<Homography> {
    check_correspondences(src, dst, 4)?;
    solve(src, dst, None)
}

/// The DLT with a non-negative weight per correspondence: minimises `Σ wᵢ·‖Aᵢ h‖²`, with the
/// normalisation also weighted, so zero-weight pairs have no influence at all.
///
/// Errors as [`dlt`], and also when `weights` has the wrong length, holds a negative or
/// non-finite value, or fewer than 4 weights are positive.
pub fn dlt_weighted(src: &[Point], dst: &[Point], weights: &[f64]) -> Result<Homography> {
    check_correspondences(src, dst, 4)?;
    if weights.len() != src.len() {
        return Err(Error::SizeMismatch {
            what: format!(
                "{} correspondences but {} weights",
                src.len(),
                weights.len()
            ),
        });
    }
    if let Some(i) = weights.iter().position(|w| !w.is_finite() || *w < 0.0) {
        return Err(Error::invalid(
            format!("weights[{i}]"),
            weights[i],
            "must be finite and non-negative",
        ));
    }
    let positive = weights.iter().filter(|&&w| w > 0.0).count();
    if positive < 4 {
        return Err(Error::TooFew {
            what: "correspondences with positive weight".into(),
            needed: 4,
            got: positive,
        });
    }
    solve(src, dst, Some(weights))
}

fn solve(src: &[Point], dst: &[Point], weights: Option<&[f64]>) -> Result<Homography> {
    let ns = Normaliser::new(src, weights)?;
    let nd = Normaliser::new(dst, weights)?;
    // Each pair adds r₁r₁ᵀ + r₂r₂ᵀ with r₁ = (−p, 0, u·p), r₂ = (0, −p, v·p), p = (x, y, 1):
    // every 3×3 block is a weighted moment Σ c·p·pᵀ, with c ∈ {w, w·u, w·v, w·(u² + v²)}.
    // Accumulating the 4 × 6 distinct moments is far cheaper than 9×9 outer products.
    let mut mom = [[0.0f64; 6]; 4];
    for i in 0..src.len() {
        let w = weights.map_or(1.0, |w| w[i]);
        if w == 0.0 {
            continue;
        }
        let (x, y) = ns.apply(src[i]);
        let (u, v) = nd.apply(dst[i]);
        let pp = [x * x, x * y, x, y * y, y, 1.0];
        let c = [w, w * u, w * v, w * (u * u + v * v)];
        for (row, ck) in mom.iter_mut().zip(c) {
            for (acc, p) in row.iter_mut().zip(pp) {
                *acc += ck * p;
            }
        }
    }
    let block = |k: usize, sign: f64| {
        let m = &mom[k];
        Matrix3::new(m[0], m[1], m[2], m[1], m[3], m[4], m[2], m[4], m[5]) * sign
    };
    let (a, bu, bv, d) = (block(0, 1.0), block(1, -1.0), block(2, -1.0), block(3, 1.0));
    let mut m = SMatrix::<f64, 9, 9>::zeros();
    m.fixed_view_mut::<3, 3>(0, 0).copy_from(&a);
    m.fixed_view_mut::<3, 3>(3, 3).copy_from(&a);
    m.fixed_view_mut::<3, 3>(0, 6).copy_from(&bu);
    m.fixed_view_mut::<3, 3>(6, 0).copy_from(&bu);
    m.fixed_view_mut::<3, 3>(3, 6).copy_from(&bv);
    m.fixed_view_mut::<3, 3>(6, 3).copy_from(&bv);
    m.fixed_view_mut::<3, 3>(6, 6).copy_from(&d);
    let eig = m.symmetric_eigen();
    let mut order: Vec<usize> = (0..9).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[a].total_cmp(&eig.eigenvalues[b]));
    let (l0, l1, lmax) = (
        eig.eigenvalues[order[0]],
        eig.eigenvalues[order[1]],
        eig.eigenvalues[order[8]],
    );
    if lmax.is_nan() || lmax <= 0.0 || !l0.is_finite() {
        return Err(Error::Degenerate("DLT system is zero or non-finite".into()));
    }
    // A second (near) null vector means the correspondences do not pin down one homography.
    if l1 <= 1e-12 * lmax {
        return Err(Error::Degenerate(
            "correspondences do not determine a unique homography (collinear or repeated points)"
                .into(),
        ));
    }
    let h = eig.eigenvectors.column(order[0]);
    let hn = Matrix3::new(h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], h[8]);
    Homography::new(nd.inverse_matrix() * hn * ns.matrix())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::perspective_transform;
    use proptest::prelude::*;
    use xpoint_core::testutil::project_fixtures;

    /// Reads a `.npy` fixture as (shape, f64 values).
    pub(crate) fn read_f64(path: &std::path::Path) -> (Vec<usize>, Vec<f64>) {
        let a = xpoint_core::testutil::read_npy(path);
        (a.shape, a.data)
    }

    const CORNERS: [Point; 4] = [
        Point::new(0.0, 0.0),
        Point::new(639.0, 0.0),
        Point::new(639.0, 479.0),
        Point::new(0.0, 479.0),
    ];

    pub(crate) fn points(path: std::path::PathBuf) -> Vec<Point> {
        let (shape, data) = read_f64(&path);
        assert_eq!(shape[1], 2);
        data.chunks(2).map(|c| Point::new(c[0], c[1])).collect()
    }

    pub(crate) fn hom(path: std::path::PathBuf) -> Homography {
        let (_, data) = read_f64(&path);
        Homography::new(Matrix3::from_row_slice(&data)).unwrap()
    }

    #[test]
    fn dlt_matches_numpy_on_fixtures() {
        let dir = project_fixtures().join("dlt");
        for set in ["exact4", "noisy20", "noisy200"] {
            let src = points(dir.join(format!("{set}_src.npy")));
            let dst = points(dir.join(format!("{set}_dst.npy")));
            let h = dlt(&src, &dst).unwrap();
            let err = h.corner_error(&hom(dir.join(format!("{set}_H_dlt_numpy.npy"))), &CORNERS);
            println!("{set}: DLT vs numpy corner error {err:e} px");
            assert!(err <= 1e-6, "{set}: corner error vs numpy DLT {err:e}");
            // Uniform weights are the unweighted DLT.
            let hw = dlt_weighted(&src, &dst, &vec![2.5; src.len()]).unwrap();
            assert!(hw.corner_error(&h, &CORNERS) < 1e-8, "{set}");
        }
        let src = points(dir.join("exact4_src.npy"));
        let dst = points(dir.join("exact4_dst.npy"));
        let h = dlt(&src, &dst).unwrap();
        for reference in ["findHomography0", "getPerspectiveTransform"] {
            let r = hom(dir.join(format!("exact4_H_{reference}.npy")));
            let err = h.corner_error(&r, &CORNERS);
            println!("exact4: DLT vs {reference} corner error {err:e} px");
            assert!(err <= 1e-4, "exact4 vs {reference}: {err:e}");
        }
    }

    #[test]
    fn rejects_bad_input() {
        let p = |x, y| Point::new(x, y);
        let sq = [p(0., 0.), p(1., 0.), p(1., 1.), p(0., 1.)];
        assert!(matches!(dlt(&sq[..3], &sq[..3]), Err(Error::TooFew { .. })));
        assert!(matches!(
            dlt(&sq, &sq[..3]),
            Err(Error::SizeMismatch { .. })
        ));
        let mut bad = sq;
        bad[2].x = f64::NAN;
        assert!(matches!(dlt(&bad, &sq), Err(Error::NonFinite(_))));
        let line = [p(0., 0.), p(1., 1.), p(2., 2.), p(3., 3.), p(5., 5.)];
        assert!(matches!(dlt(&line, &line), Err(Error::Degenerate(_))));
        let same = [p(4., 4.); 5];
        assert!(matches!(dlt(&same, &same), Err(Error::Degenerate(_))));
        assert!(dlt_weighted(&sq, &sq, &[1.0, 1.0, 1.0]).is_err());
        assert!(dlt_weighted(&sq, &sq, &[1.0, 1.0, -1.0, 1.0]).is_err());
        assert!(matches!(
            dlt_weighted(&sq, &sq, &[1.0, 1.0, 0.0, 1.0]),
            Err(Error::TooFew { .. })
        ));
    }

    #[test]
    fn zero_weights_ignore_outliers() {
        let h = Homography::from_rows([[1.1, 0.05, 12.0], [-0.03, 0.95, -7.0], [1e-4, -2e-4, 1.0]])
            .unwrap();
        let src: Vec<Point> = (0..12)
            .map(|i| Point::new((i * 53 % 640) as f64, (i * 97 % 480) as f64))
            .collect();
        let mut dst = h.apply_all(&src);
        let mut w = vec![1.0; src.len()];
        dst[3] = Point::new(5.0, 400.0);
        w[3] = 0.0;
        let e = dlt_weighted(&src, &dst, &w).unwrap();
        assert!(e.corner_error(&h, &CORNERS) < 1e-7);
    }

    fn random_h(offsets: &[f64]) -> Option<Homography> {
        let c = CORNERS;
        let d = [
            Point::new(c[0].x + offsets[0], c[0].y + offsets[1]),
            Point::new(c[1].x + offsets[2], c[1].y + offsets[3]),
            Point::new(c[2].x + offsets[4], c[2].y + offsets[5]),
            Point::new(c[3].x + offsets[6], c[3].y + offsets[7]),
        ];
        perspective_transform(&c, &d).ok()
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(64))]

        #[test]
        fn recovers_random_homography(
            offsets in proptest::collection::vec(-150.0f64..150.0, 8),
            pts in proptest::collection::vec((0.0f64..640.0, 0.0f64..480.0), 4..60),
        ) {
            let h = random_h(&offsets).unwrap();
            let src: Vec<Point> = pts.iter().map(|&(x, y)| Point::new(x, y)).collect();
            let dst = h.apply_all(&src);
            match dlt(&src, &dst) {
                Ok(e) => prop_assert!(e.corner_error(&h, &CORNERS) < 1e-5,
                    "error {}", e.corner_error(&h, &CORNERS)),
                // Random 4-point sets may be nearly collinear; refusing them is correct.
                Err(Error::Degenerate(_)) => prop_assume!(false),
                Err(e) => prop_assert!(false, "unexpected error {e}"),
            }
        }

        #[test]
        fn stays_close_under_small_noise(
            offsets in proptest::collection::vec(-100.0f64..100.0, 8),
            noise in proptest::collection::vec(-0.1f64..0.1, 200),
        ) {
            let h = random_h(&offsets).unwrap();
            let src: Vec<Point> = (0..100)
                .map(|i| Point::new((i * 37 % 640) as f64 + 0.3, (i * 61 % 480) as f64 + 0.7))
                .collect();
            let dst: Vec<Point> = h
                .apply_all(&src)
                .iter()
                .enumerate()
                .map(|(i, p)| Point::new(p.x + noise[2 * i], p.y + noise[2 * i + 1]))
                .collect();
            let e = dlt(&src, &dst).unwrap();
            prop_assert!(e.corner_error(&h, &CORNERS) < 0.5, "error {}", e.corner_error(&h, &CORNERS));
        }
    }
}
