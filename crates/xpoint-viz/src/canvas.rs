//! The one canvas of xpoint's pictures: an 8-bit RGB buffer with the primitives the charts
//! and the match pictures need (pixels, blending, rectangles, lines, dots, text).

use image::RgbImage;
use xpoint_core::image::{quantize, save_png_u8};
use xpoint_core::Result;

use super::font::{is_set, ADVANCE, GLYPH_H, GLYPH_W};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A clipping rectangle `[x0, x1) × [y0, y1)` in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    /// Left edge (inclusive).
    pub x0: i64,
    /// Top edge (inclusive).
    pub y0: i64,
    /// Right edge (exclusive).
    pub x1: i64,
    /// Bottom edge (exclusive).
    pub y1: i64,
}

impl Rect {
    fn contains(&self, x: i64, y: i64) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }
}

/// A canvas that ignores drawing outside its bounds (and outside the clip, when set).
#[derive(Clone, Debug)]
pub struct Canvas {
    img: RgbImage,
    clip: Option<Rect>,
}

impl Canvas {
    /// A `width × height` canvas filled with `background`.
    pub fn new(width: u32, height: u32, background: Rgb) -> Self {
        Canvas {
            img: RgbImage::from_pixel(width, height, image::Rgb(background)),
            clip: None,
        }
    }

    /// A canvas over an existing picture.
    pub fn from_image(img: RgbImage) -> Self {
        Canvas { img, clip: None }
    }

    /// The picture.
    pub fn into_image(self) -> RgbImage {
        self.img
    }

    /// Width in pixels.
    pub fn width(&self) -> usize {
        self.img.width() as usize
    }

    /// Height in pixels.
    pub fn height(&self) -> usize {
        self.img.height() as usize
    }

    /// The colour at `(x, y)`, if inside.
    pub fn pixel(&self, x: usize, y: usize) -> Option<Rgb> {
        (x < self.width() && y < self.height()).then(|| self.img.get_pixel(x as u32, y as u32).0)
    }

    /// Saves as a PNG, atomically.
    pub fn save_png(&self, path: impl AsRef<std::path::Path>) -> Result<()> {
        save_png_u8(path, self.img.as_raw(), self.width(), self.height(), 3)
    }

    /// Limits drawing to `clip` (or lifts the limit).
    pub fn set_clip(&mut self, clip: Option<Rect>) {
        self.clip = clip;
    }

    fn inside(&self, x: i64, y: i64) -> bool {
        self.clip.is_none_or(|r| r.contains(x, y))
            && x >= 0
            && y >= 0
            && (x as u32) < self.img.width()
            && (y as u32) < self.img.height()
    }

    /// Sets one pixel.
    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if self.inside(x, y) {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }

    /// Mixes `c` (RGB in `[0, 1]`) into the pixel at `(x, y)` with weight `alpha`.
    pub fn blend(&mut self, x: i64, y: i64, c: [f32; 3], alpha: f32) {
        if self.inside(x, y) {
            let px = self.img.get_pixel_mut(x as u32, y as u32);
            for (p, v) in px.0.iter_mut().zip(c) {
                *p = quantize((f32::from(*p) / 255.0) * (1.0 - alpha) + v * alpha);
            }
        }
    }

    /// Fills a `w × h` rectangle from `(x0, y0)`.
    pub fn fill_rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Rgb) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// A filled disc of radius about 2 pixels (the 21 pixels within √5 of the centre) in `c`
    /// (RGB in `[0, 1]`).
    pub fn dot(&mut self, (x, y): (f64, f64), c: [f32; 3]) {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        for dy in -2..=2i64 {
            for dx in -2..=2i64 {
                if dx * dx + dy * dy <= 5 {
                    self.blend(cx + dx, cy + dy, c, 1.0);
                }
            }
        }
    }

    /// A straight line `width` pixels thick in `c`.
    pub fn line(&mut self, from: (f64, f64), to: (f64, f64), width: i64, c: Rgb) {
        stroke(from, to, width, |x, y| self.put(x, y, c));
    }

    /// A one-pixel line of `c` (RGB in `[0, 1]`) mixed in with weight `alpha`.
    pub fn line_blend(&mut self, from: (f64, f64), to: (f64, f64), c: [f32; 3], alpha: f32) {
        stroke(from, to, 1, |x, y| self.blend(x, y, c, alpha));
    }
}

/// The one line drawer: a square pen `width` pixels wide stepped along the segment, one step
/// per pixel of its longer side, plotting through `plot`.
fn stroke((x0, y0): (f64, f64), (x1, y1): (f64, f64), width: i64, mut plot: impl FnMut(i64, i64)) {
    let steps = (x1 - x0).abs().max((y1 - y0).abs()).ceil();
    // Off-chart segments are clipped anyway; this only bounds the work.
    let steps = steps.clamp(1.0, 1e5) as usize;
    let lo = -(width - 1) / 2;
    for s in 0..=steps {
        let t = s as f64 / steps as f64;
        let (x, y) = (
            (x0 + t * (x1 - x0)).round() as i64,
            (y0 + t * (y1 - y0)).round() as i64,
        );
        for py in y + lo..y + lo + width {
            for px in x + lo..x + lo + width {
                plot(px, py);
            }
        }
    }
}

impl Canvas {
    /// Draws `text` with its top-left corner at `(x, y)`, each font cell `scale` pixels.
    pub fn text(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Rgb) {
        self.glyphs(text, scale, c, |cx, cy| (x + cx, y + cy));
    }

    /// Draws `text` rotated a quarter turn anticlockwise (reading upwards), with its
    /// bottom-left corner at `(x, y)`.
    pub fn text_up(&mut self, x: i64, y: i64, text: &str, scale: usize, c: Rgb) {
        self.glyphs(text, scale, c, |cx, cy| (x + cy, y - cx));
    }

    /// Plots every set font cell, mapping horizontal-layout offsets through `at`.
    fn glyphs(&mut self, text: &str, scale: usize, c: Rgb, at: impl Fn(i64, i64) -> (i64, i64)) {
        let s = scale.max(1) as i64;
        for (k, ch) in text.chars().enumerate() {
            for gy in 0..GLYPH_H {
                for gx in 0..GLYPH_W {
                    if !is_set(ch, gx, gy) {
                        continue;
                    }
                    let (ox, oy) = ((k * ADVANCE + gx) as i64 * s, gy as i64 * s);
                    for dy in 0..s {
                        for dx in 0..s {
                            let (px, py) = at(ox + dx, oy + dy);
                            self.put(px, py, c);
                        }
                    }
                }
            }
        }
    }
}
