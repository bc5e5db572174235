//! Valid masks of warped images (fidelity §1.3) and binary erosion.

use rayon::prelude::*;

use crate::warp::perspective::source_position;
use crate::{Error, Homography, Result};

/// A row-major binary mask: `1` where a pixel is valid (has warped content), `0` where not.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Mask {
    width: usize,
    height: usize,
    data: Vec<u8>,
}

impl Mask {
    /// Wraps `width × height` values; any non-zero value counts as valid and is stored as 1.
    pub fn new(width: usize, height: usize, data: Vec<u8>) -> Result<Self> {
        check_size(width, height)?;
        if data.len() != width * height {
            return Err(Error::SizeMismatch {
                what: format!(
                    "{width}x{height} mask needs {} values, got {}",
                    width * height,
                    data.len()
                ),
            });
        }
        let data = data.into_iter().map(|v| u8::from(v != 0)).collect();
        Ok(Mask {
            width,
            height,
            data,
        })
    }

    /// A mask with every pixel set to `valid`.
    pub fn filled(width: usize, height: usize, valid: bool) -> Result<Self> {
        check_size(width, height)?;
        Ok(Mask {
            width,
            height,
            data: vec![u8::from(valid); width * height],
        })
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// The row-major values (0 or 1).
    pub fn data(&self) -> &[u8] {
        &self.data
    }

    /// Consumes the mask, returning its values.
    pub fn into_data(self) -> Vec<u8> {
        self.data
    }

    /// True when pixel `(x, y)` is valid; positions outside the mask are invalid.
    pub fn get(&self, x: usize, y: usize) -> bool {
        x < self.width && y < self.height && self.data[y * self.width + x] != 0
    }

    /// Number of valid pixels.
    pub fn count(&self) -> usize {
        self.data.iter().filter(|&&v| v != 0).count()
    }
}

fn check_size(width: usize, height: usize) -> Result<()> {
    let too_big = width
        .checked_mul(height)
        .is_none_or(|n| n > isize::MAX as usize);
    if width == 0 || height == 0 || too_big {
        return Err(Error::invalid(
            "mask size",
            format!("{width}x{height}"),
            "must be non-empty and fit in memory",
        ));
    }
    Ok(())
}

/// The valid mask of a `width × height` image warped by `h` into the same size (the reference's
/// `compute_valid_mask`, fidelity §1.3).
///
/// A pixel is valid when nearest-neighbour warping of an all-ones image with a constant-0
/// border gives 1 there, i.e. when `floor(H⁻¹·(x, y) + 0.5)` lies inside the source. With
/// `erosion_radius = r > 0` the mask is then eroded by a `(2r+1)²` square; `mask_border` adds a
/// 1-pixel zero frame first (removed after), so that `r` pixels along the image edges are
/// cleared too. Without it, pixels outside the image do not take part in the erosion.
pub fn valid_mask(
    width: usize,
    height: usize,
    h: &Homography,
    erosion_radius: usize,
    mask_border: bool,
) -> Result<Mask> {
    check_size(width, height)?;
    let inv = *h.inverse().matrix();
    let mut data = vec![0u8; width * height];
    data.par_chunks_mut(width).enumerate().for_each(|(y, row)| {
        for (x, v) in row.iter_mut().enumerate() {
            let (sx, sy) = source_position(&inv, x as f64, y as f64);
            let (xi, yi) = ((sx + 0.5).floor(), (sy + 0.5).floor());
            let inside = (0.0..width as f64).contains(&xi) && (0.0..height as f64).contains(&yi);
            *v = u8::from(inside);
        }
    });
    let mask = Mask {
        width,
        height,
        data,
    };
    if erosion_radius == 0 {
        return Ok(mask);
    }
    // A zero frame one pixel wide, with a neutral border beyond it, clears exactly the pixels
    // whose window reaches outside the image; so it is the same as an invalid outside.
    Ok(erode_with(&mask, erosion_radius, !mask_border))
}

/// Erodes `mask` by a `(2·radius + 1)²` square: a pixel stays valid only when every pixel of
/// its window is valid. Pixels outside the mask are neutral (OpenCV `erode`'s default border).
///
/// Separable, with running counts: O(width·height) whatever the radius.
pub fn erode(mask: &Mask, radius: usize) -> Mask {
    erode_with(mask, radius, true)
}

/// Erosion where the outside counts as valid (`outside_valid`) or invalid.
fn erode_with(mask: &Mask, radius: usize, outside_valid: bool) -> Mask {
    if radius == 0 {
        return mask.clone();
    }
    let (w, h) = (mask.width, mask.height);
    let mut rows = vec![0u8; w * h];
    rows.par_chunks_mut(w)
        .zip(mask.data.par_chunks(w))
        .for_each(|(out, src)| erode_line(src, out, radius, outside_valid));
    // Columns: transpose, erode lines, transpose back (keeps every pass contiguous).
    let mut cols = transpose(&rows, w, h);
    let mut eroded = vec![0u8; w * h];
    eroded
        .par_chunks_mut(h)
        .zip(cols.par_chunks_mut(h))
        .for_each(|(out, src)| erode_line(src, out, radius, outside_valid));
    Mask {
        width: w,
        height: h,
        data: transpose(&eroded, h, w),
    }
}

/// 1-D erosion of one line with a window of `2·radius + 1`, via a prefix count of zeros.
fn erode_line(src: &[u8], out: &mut [u8], radius: usize, outside_valid: bool) {
    let n = src.len();
    let mut zeros = Vec::with_capacity(n + 1);
    zeros.push(0usize);
    for &v in src {
        let last = zeros[zeros.len() - 1];
        zeros.push(last + usize::from(v == 0));
    }
    for (i, o) in out.iter_mut().enumerate() {
        // Saturating: a radius from a file may be near usize::MAX (it then erodes all).
        let clipped = i < radius || i.saturating_add(radius) >= n;
        let lo = i.saturating_sub(radius);
        let hi = i.saturating_add(radius).saturating_add(1).min(n);
        let ok = zeros[hi] == zeros[lo] && (outside_valid || !clipped);
        *o = u8::from(ok);
    }
}

fn transpose(data: &[u8], w: usize, h: usize) -> Vec<u8> {
    let mut out = vec![0u8; w * h];
    for y in 0..h {
        for x in 0..w {
            out[x * h + y] = data[y * w + x];
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    fn translation(tx: f64, ty: f64) -> Homography {
        Homography::from_rows([[1.0, 0.0, tx], [0.0, 1.0, ty], [0.0, 0.0, 1.0]]).unwrap()
    }

    fn valid_columns(m: &Mask, y: usize) -> Vec<usize> {
        (0..m.width()).filter(|&x| m.get(x, y)).collect()
    }

    #[test]
    fn identity_masks() {
        let id = Homography::identity();
        assert_eq!(valid_mask(10, 8, &id, 0, true).unwrap().count(), 80);
        assert_eq!(valid_mask(10, 8, &id, 2, false).unwrap().count(), 80);
        let framed = valid_mask(10, 8, &id, 2, true).unwrap();
        assert_eq!(framed.count(), 6 * 4);
        assert!(framed.get(2, 2) && !framed.get(1, 2) && !framed.get(8, 5) && framed.get(7, 5));
    }

    #[test]
    fn translation_masks() {
        // dst(x) = src(x − 3): the first three columns have no source.
        let m = valid_mask(10, 6, &translation(3.0, 0.0), 0, false).unwrap();
        assert_eq!(valid_columns(&m, 0), (3..10).collect::<Vec<_>>());
        let m = valid_mask(10, 6, &translation(3.0, 0.0), 1, false).unwrap();
        assert_eq!(valid_columns(&m, 0), (4..10).collect::<Vec<_>>());
        let m = valid_mask(10, 6, &translation(3.0, 0.0), 1, true).unwrap();
        assert_eq!(valid_columns(&m, 0), Vec::<usize>::new());
        assert_eq!(valid_columns(&m, 3), (4..9).collect::<Vec<_>>());
        // Half-pixel shifts: floor(X + 0.5) rounds ties up.
        let m = valid_mask(10, 6, &translation(0.5, 0.0), 0, false).unwrap();
        assert_eq!(m.count(), 60);
        let m = valid_mask(10, 6, &translation(-0.5, 0.0), 0, false).unwrap();
        assert_eq!(valid_columns(&m, 2), (0..9).collect::<Vec<_>>());
    }

    #[test]
    fn mask_construction_checks_sizes() {
        assert!(Mask::new(2, 2, vec![1; 3]).is_err());
        assert!(Mask::filled(0, 2, true).is_err());
        assert_eq!(Mask::new(2, 1, vec![0, 7]).unwrap().data(), &[0, 1]);
        assert!(valid_mask(0, 3, &Homography::identity(), 0, true).is_err());
        assert!(!Mask::filled(2, 2, true).unwrap().get(2, 0));
    }

    fn brute_erode(m: &Mask, r: usize) -> Mask {
        let (w, h, r) = (m.width() as i64, m.height() as i64, r as i64);
        let data = (0..h)
            .flat_map(|y| (0..w).map(move |x| (x, y)))
            .map(|(x, y)| {
                let ok = (y - r..=y + r).all(|yy| {
                    (x - r..=x + r).all(|xx| {
                        !(0..w).contains(&xx)
                            || !(0..h).contains(&yy)
                            || m.get(xx as usize, yy as usize)
                    })
                });
                u8::from(ok)
            })
            .collect();
        Mask::new(m.width(), m.height(), data).unwrap()
    }

    proptest! {
        #[test]
        fn erosion_matches_brute_force(w in 1usize..14, h in 1usize..14, r in 0usize..5,
                                       bits in proptest::collection::vec(0u8..4, 196)) {
            let data = bits[..w * h].iter().map(|&b| u8::from(b != 0)).collect();
            let m = Mask::new(w, h, data).unwrap();
            prop_assert_eq!(erode(&m, r), brute_erode(&m, r));
        }
    }
}
