//! Pictures a person would rather look at: matches side by side, the warped image and a
//! checkerboard overlay.

use std::borrow::Cow;

use xpoint_core::image::quantize;
use xpoint_core::{Features, Homography, Image, Matches, Result};
use xpoint_geometry::warp::{warp_perspective, Border, Interpolation};

use crate::Canvas;

const INLIER: [f32; 3] = [0.1, 0.9, 0.2];
const OUTLIER: [f32; 3] = [0.95, 0.15, 0.1];

/// RGB canvas with both images side by side (first left) and one line per match: inliers green
/// over outliers red.
pub fn draw_matches(
    first: &Image,
    second: &Image,
    fa: &Features,
    fb: &Features,
    matches: &Matches,
    inliers: &[bool],
) -> Result<Canvas> {
    let width = first.width() + second.width();
    let height = first.height().max(second.height());
    let mut data = vec![0u8; width * height * 3];
    for (img, x0) in [(first, 0usize), (second, first.width())] {
        let (w, ch) = (img.width(), img.channels());
        for (y, src) in img.data().chunks_exact(w * ch).enumerate() {
            let start = (y * width + x0) * 3;
            let dst = &mut data[start..start + w * 3];
            if ch == 3 {
                for (d, &v) in dst.iter_mut().zip(src) {
                    *d = quantize(v);
                }
            } else {
                for (px, &v) in dst.chunks_exact_mut(3).zip(src) {
                    px.fill(quantize(v));
                }
            }
        }
    }
    let picture = image::RgbImage::from_raw(width as u32, height as u32, data)
        .ok_or_else(|| xpoint_core::Error::msg("draw_matches: picture size overflows"))?;
    let mut canvas = Canvas::from_image(picture);
    let offset = first.width() as f64;
    // Outliers first so that inliers stay visible on top.
    for pass_inliers in [false, true] {
        for (i, m) in matches.matches.iter().enumerate() {
            let is_inlier = inliers.get(i).copied().unwrap_or(false);
            if is_inlier != pass_inliers {
                continue;
            }
            let (Some(ka), Some(kb)) = (fa.keypoints.get(m.query), fb.keypoints.get(m.train))
            else {
                continue;
            };
            let colour = if is_inlier { INLIER } else { OUTLIER };
            let alpha = if is_inlier { 0.9 } else { 0.35 };
            let (x0, y0, x1, y1) = (ka.x as f64, ka.y as f64, kb.x as f64 + offset, kb.y as f64);
            canvas.line_blend((x0, y0), (x1, y1), colour, alpha);
            canvas.dot((x0, y0), colour);
            canvas.dot((x1, y1), colour);
        }
    }
    Ok(canvas)
}

/// `first` warped into the frame of `second` (`width × height`) by `h`.
pub fn warp_into(first: &Image, h: &Homography, width: usize, height: usize) -> Result<Image> {
    warp_perspective(
        first,
        h,
        width,
        height,
        Interpolation::Bilinear,
        Border::Constant(0.0),
    )
}

/// Tiles of `base` and `overlay` alternating like a chessboard (both the same size), gray when
/// both are gray.
pub fn checkerboard(base: &Image, overlay: &Image, tile: usize) -> Result<Image> {
    let ch = base.channels().max(overlay.channels());
    let (a, b) = (in_colour(base, ch), in_colour(overlay, ch));
    let tile = tile.max(1);
    let (w, h) = (a.width(), a.height());
    let mut data = a.data().to_vec();
    let cols = w.min(b.width());
    for y in 0..h.min(b.height()) {
        let row = &mut data[y * w * ch..][..cols * ch];
        let src = &b.data()[y * b.width() * ch..][..cols * ch];
        // Overlay tiles are those with an odd `x / tile + y / tile`.
        let mut x = if (y / tile) % 2 == 1 { 0 } else { tile };
        while x < cols {
            let span = x * ch..(x + tile).min(cols) * ch;
            row[span.clone()].copy_from_slice(&src[span]);
            x += 2 * tile;
        }
    }
    Image::new(w, h, ch, data)
}

/// `img` with `ch` channels (only gray → RGB is ever needed).
fn in_colour(img: &Image, ch: usize) -> Cow<'_, Image> {
    if img.channels() == ch {
        Cow::Borrowed(img)
    } else {
        Cow::Owned(img.to_rgb())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use xpoint_core::{Keypoint, Match};

    #[test]
    fn matches_canvas_has_both_images_and_coloured_lines() {
        let a = Image::filled(10, 8, 0.0).unwrap();
        let b = Image::filled(6, 12, 0.0).unwrap();
        let fa = Features::new(vec![Keypoint::new(2.0, 2.0, 1.0)], None).unwrap();
        let fb = Features::new(vec![Keypoint::new(3.0, 9.0, 1.0)], None).unwrap();
        let m = Matches {
            matches: vec![Match {
                query: 0,
                train: 0,
                distance: 0.0,
            }],
        };
        let c = draw_matches(&a, &b, &fa, &fb, &m, &[true]).unwrap();
        assert_eq!((c.width(), c.height()), (16, 12));
        // The inlier endpoint in the second image is green.
        let [r, g, _] = c.pixel(13, 9).unwrap();
        assert!(g > 204 && r < 51, "{r} {g}");
        assert_eq!(c.pixel(16, 0), None);
    }

    #[test]
    fn checkerboard_alternates_tiles() {
        let a = Image::filled(5, 4, 0.0).unwrap();
        let b = Image::filled(5, 4, 1.0).unwrap();
        let c = checkerboard(&a, &b, 2).unwrap();
        assert_eq!(c.channels(), 1);
        for y in 0..4 {
            for x in 0..5 {
                let want = ((x / 2 + y / 2) % 2) as f32;
                assert_eq!(c.data()[y * 5 + x], want, "({x}, {y})");
            }
        }
        // A colour input makes the board colour, with the gray one replicated.
        let rgb = Image::new(5, 4, 3, vec![0.5; 60]).unwrap();
        let c = checkerboard(&b, &rgb, 2).unwrap();
        assert_eq!(c.channels(), 3);
        assert_eq!(&c.data()[..3], &[1.0; 3]);
        assert_eq!(&c.data()[2 * 3..3 * 3], &[0.5; 3]);
    }

    #[test]
    fn matches_canvas_copies_gray_and_colour_images() {
        let a = Image::from_gray(2, 1, vec![0.25, 0.75]).unwrap();
        let b = Image::new(1, 2, 3, vec![0.1, 0.2, 0.3, 0.4, 0.5, 0.6]).unwrap();
        let none = Features::new(Vec::new(), None).unwrap();
        let m = Matches {
            matches: Vec::new(),
        };
        let c = draw_matches(&a, &b, &none, &none, &m, &[]).unwrap();
        assert_eq!((c.width(), c.height()), (3, 2));
        let level = |v: f32| (v * 255.0 + 0.5) as u8;
        let want = [
            [0.25; 3],
            [0.75; 3],
            [0.1, 0.2, 0.3], //
            [0.0; 3],
            [0.0; 3],
            [0.4, 0.5, 0.6],
        ];
        for (k, px) in want.iter().enumerate() {
            assert_eq!(c.pixel(k % 3, k / 3), Some(px.map(level)), "pixel {k}");
        }
    }
}
