//! `Image`: single- or three-channel f32 pixels in `[0, 1]`, row-major, loaded from PNG, JPEG,
//! BMP or TIFF (8- or 16-bit, 16-bit kept at full precision) and saved as PNG.

use std::path::Path;

use image::ImageEncoder;

use crate::{io::write_atomic_with, Error, Result};

mod area;
mod load;

pub use area::fit_within;
use load::{decode, from_dynamic, open};
pub use load::{Scaled, MAX_DECODE_PIXELS};

/// Gray weights of OpenCV's `BGR2GRAY` (ITU-R BT.601), which the reference uses.
const GRAY_WEIGHTS: [f32; 3] = [0.299, 0.587, 0.114];

/// A row-major image with interleaved channels (1 = gray, 3 = RGB), values in `[0, 1]`.
#[derive(Clone, Debug, PartialEq)]
pub struct Image {
    width: usize,
    height: usize,
    channels: usize,
    data: Vec<f32>,
}

impl Image {
    /// Wraps a buffer of `width × height × channels` values.
    pub fn new(width: usize, height: usize, channels: usize, data: Vec<f32>) -> Result<Self> {
        if channels != 1 && channels != 3 {
            return Err(Error::invalid(
                "channels",
                channels,
                "must be 1 (gray) or 3 (RGB)",
            ));
        }
        if width == 0 || height == 0 {
            return Err(Error::invalid(
                "image size",
                format!("{width}x{height}"),
                "must be non-empty",
            ));
        }
        if data.len() != width * height * channels {
            return Err(Error::SizeMismatch {
                what: format!(
                    "{width}x{height}x{channels} image needs {} values, got {}",
                    width * height * channels,
                    data.len()
                ),
            });
        }
        Ok(Image {
            width,
            height,
            channels,
            data,
        })
    }

    /// A gray image from a row-major buffer.
    pub fn from_gray(width: usize, height: usize, data: Vec<f32>) -> Result<Self> {
        Self::new(width, height, 1, data)
    }

    /// A gray image filled with `value`.
    pub fn filled(width: usize, height: usize, value: f32) -> Result<Self> {
        Self::new(width, height, 1, vec![value; width * height])
    }

    /// Loads a file keeping its colour: gray stays gray, colour becomes RGB (alpha dropped).
    pub fn load(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        from_dynamic(path, &decode(path)?)
    }

    /// The `(width, height)` of an image file, from its header alone.
    pub fn dimensions(path: impl AsRef<Path>) -> Result<(usize, usize)> {
        let path = path.as_ref();
        let (w, h) = open(path)?
            .into_dimensions()
            .map_err(|e| Error::image(path, format!("cannot read the header: {e}")))?;
        Ok((w as usize, h as usize))
    }

    /// Loads a file as gray (colour converted with OpenCV's BGR2GRAY weights).
    pub fn load_gray(path: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::load(path)?.to_gray())
    }

    /// Loads a file as RGB (gray replicated).
    pub fn load_rgb(path: impl AsRef<Path>) -> Result<Self> {
        Ok(Self::load(path)?.to_rgb())
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.width
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.height
    }

    /// Number of channels (1 or 3).
    pub fn channels(&self) -> usize {
        self.channels
    }

    /// The interleaved row-major buffer.
    pub fn data(&self) -> &[f32] {
        &self.data
    }

    /// Mutable access to the buffer.
    pub fn data_mut(&mut self) -> &mut [f32] {
        &mut self.data
    }

    /// Consumes the image, returning its buffer.
    pub fn into_data(self) -> Vec<f32> {
        self.data
    }

    /// Value at column `x`, row `y`, channel `c` (panics when out of range: an internal index).
    pub fn get(&self, x: usize, y: usize, c: usize) -> f32 {
        self.data[(y * self.width + x) * self.channels + c]
    }

    /// The gray version (a copy when already gray).
    pub fn to_gray(&self) -> Image {
        if self.channels == 1 {
            return self.clone();
        }
        let data = self
            .data
            .chunks_exact(3)
            .map(|p| GRAY_WEIGHTS[0] * p[0] + GRAY_WEIGHTS[1] * p[1] + GRAY_WEIGHTS[2] * p[2])
            .collect();
        Image {
            width: self.width,
            height: self.height,
            channels: 1,
            data,
        }
    }

    /// The RGB version (gray replicated to three channels).
    pub fn to_rgb(&self) -> Image {
        if self.channels == 3 {
            return self.clone();
        }
        let data = self.data.iter().flat_map(|&v| [v, v, v]).collect();
        Image {
            width: self.width,
            height: self.height,
            channels: 3,
            data,
        }
    }

    /// Gray values quantised as OpenCV's `(img * 255).astype(uint8)` does (truncation).
    pub fn to_u8_truncated(&self) -> Vec<u8> {
        self.to_gray()
            .data
            .iter()
            .map(|&v| (v.clamp(0.0, 1.0) * 255.0) as u8)
            .collect()
    }

    /// True when every pixel is finite.
    pub fn is_finite(&self) -> bool {
        self.data.iter().all(|v| v.is_finite())
    }

    /// Saves as an 8-bit PNG (gray or RGB), written atomically. Values are clamped to [0, 1]
    /// and rounded to the nearest level.
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let bytes: Vec<u8> = self.data.iter().map(|&v| quantize(v)).collect();
        save_png_u8(path, &bytes, self.width, self.height, self.channels)
    }
}

/// The 8-bit level of a value in [0, 1] (clamped), rounded to the nearest level.
#[inline]
pub fn quantize(v: f32) -> u8 {
    // `+ 0.5` then truncation rounds non-negative values (halves up) and, unlike a libm
    // `round` per value, vectorises.
    (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8
}

/// Saves 8-bit gray (`channels` 1) or RGB (3) pixels, row-major, as a PNG, atomically.
pub fn save_png_u8(
    path: impl AsRef<Path>,
    bytes: &[u8],
    width: usize,
    height: usize,
    channels: usize,
) -> Result<()> {
    let path = path.as_ref();
    let color = match channels {
        1 => image::ExtendedColorType::L8,
        3 => image::ExtendedColorType::Rgb8,
        _ => return Err(Error::invalid("channels", channels, "must be 1 or 3")),
    };
    if bytes.len() != width * height * channels {
        return Err(Error::image(
            path,
            format!(
                "{} bytes for a {width}x{height}x{channels} picture",
                bytes.len()
            ),
        ));
    }
    // Fast deflate with one filter per image: these are pictures to look at, written at the
    // end of every run, where the default's adaptive search cost more than the rest of the
    // output step. Encoded straight into the file, without an in-memory copy.
    write_atomic_with(path, |f| {
        let mut out = std::io::BufWriter::with_capacity(1 << 16, f);
        image::codecs::png::PngEncoder::new_with_quality(
            &mut out,
            image::codecs::png::CompressionType::Fast,
            image::codecs::png::FilterType::Sub,
        )
        .write_image(bytes, width as u32, height as u32, color)
        .map_err(|e| std::io::Error::other(format!("cannot encode PNG: {e}")))?;
        std::io::Write::flush(&mut out)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use image::{ImageBuffer, Luma, Rgb};

    #[test]
    fn png_round_trip_gray_and_rgb() {
        let dir = tempfile::tempdir().unwrap();
        let g = Image::from_gray(3, 2, vec![0.0, 0.5, 1.0, 0.25, 0.75, 1.0]).unwrap();
        let p = dir.path().join("g.png");
        g.save_png(&p).unwrap();
        let back = Image::load(&p).unwrap();
        assert_eq!(back.channels(), 1);
        for (a, b) in g.data().iter().zip(back.data()) {
            assert!((a - b).abs() <= 0.5 / 255.0 + 1e-6);
        }
        let rgb = g.to_rgb();
        let p = dir.path().join("c.png");
        rgb.save_png(&p).unwrap();
        assert_eq!(Image::load(&p).unwrap().channels(), 3);
        assert_eq!(Image::load_gray(&p).unwrap().channels(), 1);
    }

    #[test]
    fn sixteen_bit_keeps_precision() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("d.png");
        let raw: Vec<u16> = vec![0, 1, 32768, 65535];
        ImageBuffer::<Luma<u16>, _>::from_raw(2, 2, raw)
            .unwrap()
            .save(&p)
            .unwrap();
        let img = Image::load(&p).unwrap();
        assert!((img.data()[1] - 1.0 / 65535.0).abs() < 1e-9);
        assert!((img.data()[3] - 1.0).abs() < 1e-7);
    }

    #[test]
    fn bmp_jpeg_and_tiff_load() {
        let dir = tempfile::tempdir().unwrap();
        let rgb: Vec<u8> = (0..16 * 8 * 3).map(|i| (i * 7 % 256) as u8).collect();
        let img = ImageBuffer::<Rgb<u8>, _>::from_raw(16, 8, rgb.clone()).unwrap();
        for ext in ["bmp", "jpg", "tif"] {
            let p = dir.path().join(format!("c.{ext}"));
            img.save(&p).unwrap();
            let back = Image::load(&p).unwrap();
            assert_eq!(
                (back.width(), back.height(), back.channels()),
                (16, 8, 3),
                "{ext}"
            );
            if ext != "jpg" {
                assert!(
                    (back.data()[5] - rgb[5] as f32 / 255.0).abs() < 1e-6,
                    "{ext}"
                );
            }
        }
        let p = dir.path().join("d16.tif");
        let raw: Vec<u16> = vec![0, 1, 40000, 65535];
        ImageBuffer::<Luma<u16>, _>::from_raw(2, 2, raw)
            .unwrap()
            .save(&p)
            .unwrap();
        let back = Image::load(&p).unwrap();
        assert_eq!(back.channels(), 1);
        assert!((back.data()[2] - 40000.0 / 65535.0).abs() < 1e-7);
    }

    #[test]
    fn bad_files_name_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let missing = dir.path().join("nope.png");
        assert!(Image::load(&missing)
            .unwrap_err()
            .to_string()
            .contains("nope.png"));
        let corrupt = dir.path().join("bad.png");
        std::fs::write(&corrupt, b"\x89PNG\r\n\x1a\nnot really").unwrap();
        assert!(Image::load(&corrupt)
            .unwrap_err()
            .to_string()
            .contains("bad.png"));
        let text = dir.path().join("t.txt");
        std::fs::write(&text, b"hello").unwrap();
        let e = Image::load(&text).unwrap_err().to_string();
        assert!(e.contains("t.txt") && e.contains("unsupported"), "{e}");
        for bad in [&missing, &corrupt, &text] {
            let e = Image::dimensions(bad).unwrap_err().to_string();
            assert!(
                e.contains(&*bad.file_name().unwrap().to_string_lossy()),
                "{e}"
            );
        }
    }

    #[test]
    fn dimensions_come_from_the_header() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("r.png");
        Image::filled(7, 3, 0.5).unwrap().save_png(&p).unwrap();
        assert_eq!(Image::dimensions(&p).unwrap(), (7, 3));
    }

    #[test]
    fn eight_bit_pictures_round_trip_and_check_their_size() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("rgb.png");
        let bytes: Vec<u8> = (0..2 * 3 * 3).map(|i| (i * 14) as u8).collect();
        save_png_u8(&p, &bytes, 2, 3, 3).unwrap();
        let back = Image::load(&p).unwrap();
        assert_eq!((back.width(), back.height(), back.channels()), (2, 3, 3));
        assert!(back
            .data()
            .iter()
            .zip(&bytes)
            .all(|(&v, &b)| quantize(v) == b));
        let e = save_png_u8(dir.path().join("short.png"), &bytes[1..], 2, 3, 3).unwrap_err();
        assert!(e.to_string().contains("short.png"), "{e}");
        assert!(save_png_u8(&p, &bytes, 3, 3, 2).is_err());
        assert_eq!(
            (quantize(-1.0), quantize(0.5), quantize(2.0)),
            (0, 128, 255)
        );
    }

    #[test]
    fn truncated_png_is_an_error() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("full.png");
        Image::filled(64, 64, 0.3).unwrap().save_png(&p).unwrap();
        let bytes = std::fs::read(&p).unwrap();
        let cut = dir.path().join("cut.png");
        std::fs::write(&cut, &bytes[..bytes.len() / 2]).unwrap();
        assert!(Image::load(&cut)
            .unwrap_err()
            .to_string()
            .contains("cut.png"));
    }

    #[test]
    fn truncation_recovers_every_8_bit_level() {
        let data: Vec<f32> = (0..=255u16).map(|k| k as f32 / 255.0).collect();
        let img = Image::from_gray(256, 1, data).unwrap();
        let back = img.to_u8_truncated();
        assert!(back.iter().enumerate().all(|(k, &v)| v as usize == k));
        assert_eq!(
            Image::from_gray(1, 1, vec![0.5]).unwrap().to_u8_truncated(),
            vec![127]
        );
    }

    #[test]
    fn gray_uses_bt601_weights() {
        let img = Image::new(1, 1, 3, vec![1.0, 0.0, 0.0]).unwrap();
        assert!((img.to_gray().data()[0] - 0.299).abs() < 1e-6);
    }
}
