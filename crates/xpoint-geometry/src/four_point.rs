//! Exact homographies from four correspondences, and the 4-point (corner offset)
//! parameterisation used by the homography regression head.

use nalgebra::{Matrix3, SMatrix, SVector};

use crate::{Error, Homography, Point, Result};

/// The exact homography mapping `src[i] → dst[i]` for four correspondences, as OpenCV's
/// `getPerspectiveTransform` computes it (an 8×8 linear system with `H[2][2] = 1`).
///
/// Errors when the system is singular (three collinear points, repeated points).
pub fn perspective_transform(src: &[Point; 4], dst: &[Point; 4]) -> Result<Homography> {
    let mut a = SMatrix::<f64, 8, 8>::zeros();
    let mut b = SVector::<f64, 8>::zeros();
    for i in 0..4 {
        let (x, y, u, v) = (src[i].x, src[i].y, dst[i].x, dst[i].y);
        let r = 2 * i;
        a[(r, 0)] = x;
        a[(r, 1)] = y;
        a[(r, 2)] = 1.0;
        a[(r, 6)] = -x * u;
        a[(r, 7)] = -y * u;
        b[r] = u;
        a[(r + 1, 3)] = x;
        a[(r + 1, 4)] = y;
        a[(r + 1, 5)] = 1.0;
        a[(r + 1, 6)] = -x * v;
        a[(r + 1, 7)] = -y * v;
        b[r + 1] = v;
    }
    if a.iter().chain(b.iter()).any(|v| !v.is_finite()) {
        return Err(Error::NonFinite("four-point correspondences".into()));
    }
    let h = a.lu().solve(&b).ok_or_else(|| {
        Error::Degenerate(format!(
            "four-point system is singular for {src:?} -> {dst:?}"
        ))
    })?;
    Homography::new(Matrix3::new(
        h[0], h[1], h[2], h[3], h[4], h[5], h[6], h[7], 1.0,
    ))
}

/// The image corners used by the 4-point parameterisation, TL, TR, BR, BL:
/// `(0, 0), (w, 0), (w, h), (0, h)`.
///
/// These are the outer image bounds (as the reference's corner metrics and sampler use), not
/// the pixel centres `w − 1`, `h − 1` of [`crate::image_corners`].
pub fn offset_corners(width: usize, height: usize) -> [Point; 4] {
    let (w, h) = (width as f64, height as f64);
    [
        Point::new(0.0, 0.0),
        Point::new(w, 0.0),
        Point::new(w, h),
        Point::new(0.0, h),
    ]
}

/// The 4-point parameterisation of `h`: the displacement `H(c) − c` of each corner `c` of
/// [`offset_corners`], laid out `[dx_tl, dy_tl, dx_tr, dy_tr, dx_br, dy_br, dx_bl, dy_bl]` in
/// pixels.
///
/// A corner that `h` sends to infinity gives non-finite entries, which
/// [`from_corner_offsets`] rejects.
pub fn corner_offsets(h: &Homography, width: usize, height: usize) -> [f64; 8] {
    let mut out = [0.0; 8];
    for (i, c) in offset_corners(width, height).iter().enumerate() {
        let q = h.apply(*c);
        out[2 * i] = q.x - c.x;
        out[2 * i + 1] = q.y - c.y;
    }
    out
}

/// The homography whose [`corner_offsets`] are `offsets` (the inverse of that function).
///
/// Errors on an empty image, non-finite offsets, or offsets that fold the corners onto a line.
pub fn from_corner_offsets(offsets: &[f64; 8], width: usize, height: usize) -> Result<Homography> {
    if width == 0 || height == 0 {
        return Err(Error::invalid(
            "image size",
            format!("{width}x{height}"),
            "must be non-empty",
        ));
    }
    if offsets.iter().any(|v| !v.is_finite()) {
        return Err(Error::NonFinite(format!("corner offsets {offsets:?}")));
    }
    let src = offset_corners(width, height);
    let mut dst = src;
    for (i, d) in dst.iter_mut().enumerate() {
        d.x += offsets[2 * i];
        d.y += offsets[2 * i + 1];
    }
    perspective_transform(&src, &dst)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn close(a: &Homography, b: &Homography, tol: f64) -> bool {
        a.matrix()
            .iter()
            .zip(b.matrix().iter())
            .all(|(x, y)| (x - y).abs() <= tol * (1.0 + x.abs()))
    }

    #[test]
    fn four_points_are_mapped_exactly() {
        let src = offset_corners(10, 8);
        let dst = [
            Point::new(1.0, 2.0),
            Point::new(11.0, 0.5),
            Point::new(9.0, 9.0),
            Point::new(-1.0, 7.0),
        ];
        let h = perspective_transform(&src, &dst).unwrap();
        for (s, d) in src.iter().zip(&dst) {
            assert!(h.apply(*s).distance(d) < 1e-9);
        }
        let collinear = [src[0], src[0], src[2], src[3]];
        assert!(perspective_transform(&src, &collinear).is_err());
    }

    #[test]
    fn identity_has_zero_offsets() {
        assert_eq!(corner_offsets(&Homography::identity(), 64, 48), [0.0; 8]);
        let h = from_corner_offsets(&[0.0; 8], 64, 48).unwrap();
        assert!(close(&h, &Homography::identity(), 1e-12));
    }

    #[test]
    fn bad_offsets_are_errors() {
        assert!(from_corner_offsets(&[f64::NAN; 8], 4, 4).is_err());
        assert!(from_corner_offsets(&[0.0; 8], 0, 4).is_err());
        // Every corner onto the same point.
        let fold = [0.0, 0.0, -4.0, 0.0, -4.0, -4.0, 0.0, -4.0];
        assert!(from_corner_offsets(&fold, 4, 4).is_err());
    }

    proptest! {
        #[test]
        fn offsets_round_trip(d in proptest::array::uniform8(-20.0..20.0f64),
                              w in 32usize..512, h in 32usize..512) {
            let hom = from_corner_offsets(&d, w, h).unwrap();
            let back = corner_offsets(&hom, w, h);
            for (a, b) in d.iter().zip(&back) {
                prop_assert!((a - b).abs() < 1e-7, "{:?} vs {:?}", d, back);
            }
            let again = from_corner_offsets(&back, w, h).unwrap();
            prop_assert!(close(&hom, &again, 1e-9));
        }

        #[test]
        fn inverse_composes_to_identity(d in proptest::array::uniform8(-30.0..30.0f64)) {
            let h = from_corner_offsets(&d, 128, 96).unwrap();
            let i = h.after(&h.inverse()).unwrap();
            prop_assert!(close(&i, &Homography::identity(), 1e-9), "{:?}", i);
            let i = h.then(&h.inverse()).unwrap();
            prop_assert!(close(&i, &Homography::identity(), 1e-9), "{:?}", i);
        }

        #[test]
        fn composition_is_sequential_application(
            a in proptest::array::uniform8(-30.0..30.0f64),
            b in proptest::array::uniform8(-30.0..30.0f64),
            x in 0.0..128.0f64, y in 0.0..96.0f64,
        ) {
            let (ha, hb) = (from_corner_offsets(&a, 128, 96).unwrap(),
                            from_corner_offsets(&b, 128, 96).unwrap());
            let p = Point::new(x, y);
            let seq = hb.apply(ha.apply(p));
            prop_assume!(seq.is_finite() && seq.x.abs() < 1e6 && seq.y.abs() < 1e6);
            let tol = 1e-7 * (1.0 + seq.x.abs() + seq.y.abs());
            prop_assert!(ha.then(&hb).unwrap().apply(p).distance(&seq) < tol);
            prop_assert!(hb.after(&ha).unwrap().apply(p).distance(&seq) < tol);
        }
    }
}
