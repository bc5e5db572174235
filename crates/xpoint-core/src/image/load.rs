//! Reading image files within bounds: the decoder refuses files whose header claims more than
//! [`MAX_DECODE_PIXELS`], and [`Image::load_within`] shrinks images above a working size from
//! their decoded 8- or 16-bit buffer, so a large aerial tile costs its file's bytes, not
//! four times as many in floats.

use std::path::Path;

use image::{DynamicImage, ImageReader, Limits};

use super::area::{fit_within, shrink, Source};
use super::Image;
use crate::{Error, Result};

/// The most pixels a file may claim in its header (2³⁰, about 1074 Mpx): larger ones are
/// refused before anything is allocated.
pub const MAX_DECODE_PIXELS: u64 = 1 << 30;

/// The most bytes a decoder may allocate (a 2³⁰-pixel RGB image at 16 bits, with margin).
const MAX_DECODE_BYTES: u64 = 8 << 30;

/// An image loaded at most a working size, with the size of the file it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Scaled {
    /// The pixels, possibly shrunk.
    pub image: Image,
    /// Width of the file's image.
    pub full_width: usize,
    /// Height of the file's image.
    pub full_height: usize,
}

impl Scaled {
    /// An image at its own size.
    pub fn unchanged(image: Image) -> Self {
        Scaled {
            full_width: image.width(),
            full_height: image.height(),
            image,
        }
    }

    /// `(sx, sy)`: the shrunk size over the full size along x and y (1 when unchanged).
    pub fn factors(&self) -> (f64, f64) {
        (
            self.image.width() as f64 / self.full_width as f64,
            self.image.height() as f64 / self.full_height as f64,
        )
    }

    /// `image` within `max_pixels`: itself, shrunk by pixel area when `downscale` is set, or
    /// refused with an error that names it as `what` (a copy is made either way).
    pub fn fit(image: &Image, what: &str, max_pixels: usize, downscale: bool) -> Result<Scaled> {
        let n = image.width().saturating_mul(image.height());
        if n <= max_pixels {
            return Ok(Scaled::unchanged(image.clone()));
        }
        if !downscale {
            return Err(Error::invalid(
                "image size",
                format!("{}x{} ({what})", image.width(), image.height()),
                format!(
                    "above the working limit of {max_pixels} pixels (infer.max_pixels) with \
                     downscaling off"
                ),
            ));
        }
        Ok(Scaled {
            image: image.shrunk_within(max_pixels),
            full_width: image.width(),
            full_height: image.height(),
        })
    }

    /// Whether the image was shrunk.
    pub fn is_reduced(&self) -> bool {
        self.image.width() != self.full_width || self.image.height() != self.full_height
    }
}

impl Image {
    /// Loads a file as [`Image::load`] does when it has at most `max_pixels` pixels. A larger
    /// one is shrunk by pixel area to fit (aspect kept) when `downscale` is set, and refused
    /// with an error naming its size and the limit otherwise.
    pub fn load_within(
        path: impl AsRef<Path>,
        max_pixels: usize,
        downscale: bool,
    ) -> Result<Scaled> {
        let path = path.as_ref();
        // A refusal needs only the header.
        let (w, h) = Image::dimensions(path)?;
        if !downscale && w.saturating_mul(h) > max_pixels {
            return Err(Error::image(
                path,
                format!(
                    "is {w}x{h} ({:.1} Mpx), above the working limit of {:.1} Mpx \
                     (infer.max_pixels, --max-pixels); allow downscaling or raise the limit",
                    mpx(w as u64 * h as u64),
                    mpx(max_pixels as u64)
                ),
            ));
        }
        let img = decode(path)?;
        let (w, h) = (img.width() as usize, img.height() as usize);
        if w.saturating_mul(h) <= max_pixels {
            return Ok(Scaled::unchanged(from_dynamic(path, &img)?));
        }
        let (nw, nh) = fit_within(w, h, max_pixels);
        let image = shrink_dynamic(&img, nw, nh).map_err(|e| Error::image(path, e.to_string()))?;
        Ok(Scaled {
            image,
            full_width: w,
            full_height: h,
        })
    }

    /// This image shrunk by pixel area to at most `max_pixels` (aspect kept); a copy when it
    /// already fits.
    pub fn shrunk_within(&self, max_pixels: usize) -> Image {
        let (w, h) = fit_within(self.width(), self.height(), max_pixels);
        if (w, h) == (self.width(), self.height()) {
            return self.clone();
        }
        let src = Source {
            data: self.data(),
            width: self.width(),
            height: self.height(),
            stride: self.channels(),
            channels: self.channels(),
        };
        Image {
            width: w,
            height: h,
            channels: self.channels(),
            data: shrink(&src, w, h, |v| v, 1.0),
        }
    }
}

fn mpx(pixels: u64) -> f64 {
    pixels as f64 / 1e6
}

/// The decoded file as an [`Image`]: gray stays gray, colour becomes RGB (alpha dropped).
pub(super) fn from_dynamic(path: &Path, img: &DynamicImage) -> Result<Image> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let out = if is_gray(img) {
        Image::new(w, h, 1, img.to_luma32f().into_raw())
    } else {
        Image::new(w, h, 3, img.to_rgb32f().into_raw())
    };
    out.map_err(|e| Error::image(path, e.to_string()))
}

fn is_gray(img: &DynamicImage) -> bool {
    matches!(
        img,
        DynamicImage::ImageLuma8(_)
            | DynamicImage::ImageLumaA8(_)
            | DynamicImage::ImageLuma16(_)
            | DynamicImage::ImageLumaA16(_)
    )
}

/// Shrinks straight from the decoded buffer, whatever its sample type.
fn shrink_dynamic(img: &DynamicImage, nw: usize, nh: usize) -> Result<Image> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    fn src<T>(
        data: &[T],
        width: usize,
        height: usize,
        stride: usize,
        channels: usize,
    ) -> Source<'_, T> {
        Source {
            data,
            width,
            height,
            stride,
            channels,
        }
    }
    let (u8s, u16s) = (1.0 / 255.0, 1.0 / 65535.0);
    let (channels, data) = match img {
        DynamicImage::ImageLuma8(b) => (
            1,
            shrink(&src(b.as_raw(), w, h, 1, 1), nw, nh, f32::from, u8s),
        ),
        DynamicImage::ImageLumaA8(b) => (
            1,
            shrink(&src(b.as_raw(), w, h, 2, 1), nw, nh, f32::from, u8s),
        ),
        DynamicImage::ImageRgb8(b) => (
            3,
            shrink(&src(b.as_raw(), w, h, 3, 3), nw, nh, f32::from, u8s),
        ),
        DynamicImage::ImageRgba8(b) => (
            3,
            shrink(&src(b.as_raw(), w, h, 4, 3), nw, nh, f32::from, u8s),
        ),
        DynamicImage::ImageLuma16(b) => (
            1,
            shrink(&src(b.as_raw(), w, h, 1, 1), nw, nh, f32::from, u16s),
        ),
        DynamicImage::ImageLumaA16(b) => (
            1,
            shrink(&src(b.as_raw(), w, h, 2, 1), nw, nh, f32::from, u16s),
        ),
        DynamicImage::ImageRgb16(b) => (
            3,
            shrink(&src(b.as_raw(), w, h, 3, 3), nw, nh, f32::from, u16s),
        ),
        DynamicImage::ImageRgba16(b) => (
            3,
            shrink(&src(b.as_raw(), w, h, 4, 3), nw, nh, f32::from, u16s),
        ),
        // Float and future formats: through an RGB float copy (rare, and not the large case).
        other => {
            let rgb = other.to_rgb32f();
            (
                3,
                shrink(&src(rgb.as_raw(), w, h, 3, 3), nw, nh, |v| v, 1.0),
            )
        }
    };
    Image::new(nw, nh, channels, data)
}

/// A reader of a file in a recognised format, positioned at its start.
pub(super) fn open(path: &Path) -> Result<ImageReader<std::io::BufReader<std::fs::File>>> {
    if !path.exists() {
        return Err(Error::image(path, "file not found"));
    }
    let reader = ImageReader::open(path)
        .map_err(|e| Error::io(path, e))?
        .with_guessed_format()
        .map_err(|e| Error::io(path, e))?;
    if reader.format().is_none() {
        return Err(Error::image(
            path,
            "unsupported or unrecognised image format (expected PNG, JPEG, BMP or TIFF)",
        ));
    }
    Ok(reader)
}

/// Decodes a file after checking the size its header claims against [`MAX_DECODE_PIXELS`].
pub(super) fn decode(path: &Path) -> Result<DynamicImage> {
    let (w, h) = Image::dimensions(path)?;
    let pixels = w as u64 * h as u64;
    if pixels > MAX_DECODE_PIXELS {
        return Err(Error::image(
            path,
            format!(
                "claims {w}x{h} pixels ({:.0} Mpx), more than the decoder's limit of {:.0} Mpx",
                mpx(pixels),
                mpx(MAX_DECODE_PIXELS)
            ),
        ));
    }
    let mut reader = open(path)?;
    let mut limits = Limits::default();
    limits.max_alloc = Some(MAX_DECODE_BYTES);
    reader.limits(limits);
    // Decoders may panic on adversarial input in rare cases; never let that reach the user.
    let decoded = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| reader.decode()));
    match decoded {
        Ok(Ok(img)) => Ok(img),
        Ok(Err(e)) => Err(Error::image(path, format!("cannot decode: {e}"))),
        Err(_) => Err(Error::image(path, "decoder failed on a corrupt file")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgba};

    #[test]
    fn load_within_shrinks_from_the_decoded_buffer() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("g16.png");
        ImageBuffer::<Luma<u16>, _>::from_fn(300, 200, |x, _| {
            Luma([if x < 150 { 0 } else { 65535 }])
        })
        .save(&p)
        .unwrap();
        let s = Image::load_within(&p, 2400, true).unwrap();
        assert_eq!((s.image.width(), s.image.height()), (60, 40));
        assert_eq!((s.full_width, s.full_height), (300, 200));
        assert!(s.is_reduced());
        assert_eq!(s.factors(), (0.2, 0.2));
        let row = &s.image.data()[..60];
        assert!(row[..30].iter().all(|&v| v == 0.0) && row[30..].iter().all(|&v| v == 1.0));

        let e = Image::load_within(&p, 2400, false).unwrap_err().to_string();
        assert!(e.contains("g16.png") && e.contains("300x200"), "{e}");

        // At or under the limit: exactly what `load` gives.
        let same = Image::load_within(&p, 60_000, false).unwrap();
        assert!(!same.is_reduced());
        assert_eq!(same.image, Image::load(&p).unwrap());
    }

    #[test]
    fn colour_with_alpha_shrinks_to_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgba.png");
        ImageBuffer::<Rgba<u8>, _>::from_pixel(40, 40, Rgba([255, 51, 0, 7]))
            .save(&p)
            .unwrap();
        let s = Image::load_within(&p, 100, true).unwrap();
        assert_eq!(
            (s.image.width(), s.image.height(), s.image.channels()),
            (10, 10, 3)
        );
        for px in s.image.data().chunks_exact(3) {
            assert!((px[0] - 1.0).abs() < 1e-6 && (px[1] - 0.2).abs() < 1e-6 && px[2] == 0.0);
        }
    }

    #[test]
    fn shrunk_within_averages_floats() {
        let img = Image::from_gray(4, 2, vec![0.0, 1.0, 0.5, 0.5, 1.0, 0.0, 0.5, 0.5]).unwrap();
        let small = img.shrunk_within(2);
        assert_eq!((small.width(), small.height()), (2, 1));
        assert_eq!(small.data(), &[0.5, 0.5]);
        assert_eq!(img.shrunk_within(8), img);
    }
}
