//! An RGB pixel buffer with the few drawing primitives a chart needs.

use image::RgbImage;

use super::font::{is_set, ADVANCE, GLYPH_H, GLYPH_W};

/// An RGB colour.
pub type Rgb = [u8; 3];

/// A clipping rectangle `[x0, x1) × [y0, y1)` in pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rect {
    pub x0: i64,
    pub y0: i64,
    pub x1: i64,
    pub y1: i64,
}

impl Rect {
    fn contains(&self, x: i64, y: i64) -> bool {
        (self.x0..self.x1).contains(&x) && (self.y0..self.y1).contains(&y)
    }
}

/// A canvas that ignores drawing outside its bounds (and outside the clip, when set).
pub struct Canvas {
    img: RgbImage,
    clip: Option<Rect>,
}

impl Canvas {
    pub fn new(width: u32, height: u32, background: Rgb) -> Self {
        Canvas {
            img: RgbImage::from_pixel(width, height, image::Rgb(background)),
            clip: None,
        }
    }

    pub fn into_image(self) -> RgbImage {
        self.img
    }

    pub fn set_clip(&mut self, clip: Option<Rect>) {
        self.clip = clip;
    }

    pub fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if self.clip.is_some_and(|r| !r.contains(x, y)) {
            return;
        }
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, image::Rgb(c));
        }
    }

    pub fn fill_rect(&mut self, x0: i64, y0: i64, w: i64, h: i64, c: Rgb) {
        for y in y0..y0 + h {
            for x in x0..x0 + w {
                self.put(x, y, c);
            }
        }
    }

    /// A straight line `width` pixels thick (a square pen stepped along it).
    pub fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), width: i64, c: Rgb) {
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
            self.fill_rect(x + lo, y + lo, width, width, c);
        }
    }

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
