//! xpoint-viz: the pictures of xpoint, all drawn on one [`Canvas`]: matches side by side,
//! warped images and checkerboard overlays, and line charts rendered to PNG without a plotting
//! dependency (axes with ticks and numeric labels, named series with a legend, a title, in a
//! built-in 5×7 font).
//!
//! ```
//! use xpoint_viz::LineChart;
//!
//! let chart = LineChart::new("Homography accuracy", "threshold (px)", "accuracy")
//!     .y_range(0.0, 1.0)
//!     .series("SURF", &[(1.0, 0.1), (3.0, 0.4), (5.0, 0.6)])
//!     .series("RIFT2", &[(1.0, 0.0), (3.0, 0.2), (5.0, 0.5)]);
//! let png = chart.render()?;
//! assert_eq!((png.width(), png.height()), (800, 500));
//! # Ok::<(), xpoint_core::Error>(())
//! ```

mod canvas;
mod font;
mod pictures;
mod ticks;

use std::path::Path;

use image::RgbImage;

pub use canvas::{Canvas, Rect, Rgb};
use font::{text_width, GLYPH_H};
pub use pictures::{checkerboard, draw_matches, warp_into};
use xpoint_core::io::write_atomic;
use xpoint_core::{Error, Result};

/// Series colours, cycled (a colour-blind-friendly categorical palette).
pub const PALETTE: [Rgb; 8] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [23, 190, 207],
];

const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];
/// Pixels per font cell.
const SCALE: usize = 2;
const TEXT_H: i64 = (GLYPH_H * SCALE) as i64;
/// Roughly this many ticks per axis.
const TICKS: usize = 6;

/// A line chart under construction; errors in the data surface at [`LineChart::render`].
#[derive(Clone, Debug, PartialEq)]
pub struct LineChart {
    title: String,
    x_label: String,
    y_label: String,
    series: Vec<(String, Vec<(f64, f64)>)>,
    x_range: Option<(f64, f64)>,
    y_range: Option<(f64, f64)>,
    size: (u32, u32),
}

/// Where the plot area sits and how data maps into it.
struct Layout {
    area: Rect,
    x: (f64, f64),
    y: (f64, f64),
}

impl Layout {
    /// Pixel position of data point `(x, y)`: the range ends map to the area's edge pixels.
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let a = &self.area;
        let fx = (x - self.x.0) / (self.x.1 - self.x.0);
        let fy = (y - self.y.0) / (self.y.1 - self.y.0);
        (
            a.x0 as f64 + fx * (a.x1 - a.x0 - 1) as f64,
            (a.y1 - 1) as f64 - fy * (a.y1 - a.y0 - 1) as f64,
        )
    }
}

impl LineChart {
    /// An empty 800 × 500 chart.
    pub fn new(
        title: impl Into<String>,
        x_label: impl Into<String>,
        y_label: impl Into<String>,
    ) -> Self {
        LineChart {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            x_range: None,
            y_range: None,
            size: (800, 500),
        }
    }

    /// Adds a series of `(x, y)` points, drawn in the given order and listed in the legend.
    pub fn series(mut self, name: impl Into<String>, points: &[(f64, f64)]) -> Self {
        self.series.push((name.into(), points.to_vec()));
        self
    }

    /// Fixes the x range (default: the data's, widened to whole ticks).
    pub fn x_range(mut self, lo: f64, hi: f64) -> Self {
        self.x_range = Some((lo, hi));
        self
    }

    /// Fixes the y range (default: the data's, widened to whole ticks).
    pub fn y_range(mut self, lo: f64, hi: f64) -> Self {
        self.y_range = Some((lo, hi));
        self
    }

    /// Sets the image size in pixels (at least 200 × 150).
    pub fn size(mut self, width: u32, height: u32) -> Self {
        self.size = (width, height);
        self
    }

    /// Renders the chart. Errors when there is no series, a series has no points, a value is
    /// not finite, a fixed range is empty or the image is too small.
    pub fn render(&self) -> Result<RgbImage> {
        let layout = self.layout()?;
        let (w, h) = self.size;
        let mut c = Canvas::new(w, h, WHITE);
        self.draw_axes(&mut c, &layout);
        c.set_clip(Some(layout.area));
        for (i, (_, pts)) in self.series.iter().enumerate() {
            let colour = PALETTE[i % PALETTE.len()];
            let px: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| layout.map(x, y)).collect();
            for seg in px.windows(2) {
                c.line(seg[0], seg[1], 2, colour);
            }
            for &(x, y) in &px {
                c.fill_rect(x.round() as i64 - 2, y.round() as i64 - 2, 5, 5, colour);
            }
        }
        c.set_clip(None);
        self.draw_legend(&mut c, &layout);
        Ok(c.into_image())
    }

    /// Renders and writes a PNG atomically (parent folders are created).
    pub fn save_png(&self, path: impl AsRef<Path>) -> Result<()> {
        let path = path.as_ref();
        let img = self.render()?;
        let mut bytes = Vec::new();
        img.write_to(
            &mut std::io::Cursor::new(&mut bytes),
            image::ImageFormat::Png,
        )
        .map_err(|e| Error::image(path, format!("cannot encode PNG: {e}")))?;
        write_atomic(path, &bytes)
    }

    fn layout(&self) -> Result<Layout> {
        if self.series.is_empty() {
            return Err(Error::invalid(
                "series",
                0,
                "a chart needs at least one series",
            ));
        }
        for (name, pts) in &self.series {
            if pts.is_empty() {
                return Err(Error::invalid(
                    format!("series `{name}`"),
                    "[]",
                    "has no points",
                ));
            }
            if let Some(i) = pts
                .iter()
                .position(|(x, y)| !x.is_finite() || !y.is_finite())
            {
                return Err(Error::NonFinite(format!("point {i} of series `{name}`")));
            }
        }
        let (w, h) = self.size;
        if w < 200 || h < 150 {
            return Err(Error::invalid(
                "chart size",
                format!("{w}x{h}"),
                "must be at least 200x150",
            ));
        }
        let all = || self.series.iter().flat_map(|(_, p)| p.iter());
        let x = axis_range("x range", self.x_range, all().map(|p| p.0))?;
        let y = axis_range("y range", self.y_range, all().map(|p| p.1))?;
        let legend_w = self
            .series
            .iter()
            .map(|(n, _)| text_width(n, SCALE))
            .max()
            .unwrap_or(0) as i64
            + 40;
        let label_w = [y.0, y.1]
            .iter()
            .map(|&v| text_width(&ticks::label(v, ticks::nice_step(y.1 - y.0, TICKS)), SCALE))
            .max()
            .unwrap_or(0) as i64;
        let area = Rect {
            x0: label_w + TEXT_H + 24,
            y0: TEXT_H + 20,
            x1: (w as i64 - legend_w - 20).max(label_w + TEXT_H + 80),
            y1: h as i64 - 2 * TEXT_H - 24,
        };
        Ok(Layout { area, x, y })
    }

    fn draw_axes(&self, c: &mut Canvas, l: &Layout) {
        let a = l.area;
        let (xs, ys) = (
            ticks::nice_step(l.x.1 - l.x.0, TICKS),
            ticks::nice_step(l.y.1 - l.y.0, TICKS),
        );
        for t in ticks::ticks(l.x.0, l.x.1, xs) {
            let (px, _) = l.map(t, l.y.0);
            let px = px.round() as i64;
            c.fill_rect(px, a.y0, 1, a.y1 - a.y0, GRID);
            c.fill_rect(px, a.y1, 1, 5, BLACK);
            let s = ticks::label(t, xs);
            c.text(
                px - text_width(&s, SCALE) as i64 / 2,
                a.y1 + 8,
                &s,
                SCALE,
                BLACK,
            );
        }
        for t in ticks::ticks(l.y.0, l.y.1, ys) {
            let (_, py) = l.map(l.x.0, t);
            let py = py.round() as i64;
            c.fill_rect(a.x0, py, a.x1 - a.x0, 1, GRID);
            c.fill_rect(a.x0 - 5, py, 5, 1, BLACK);
            let s = ticks::label(t, ys);
            c.text(
                a.x0 - 8 - text_width(&s, SCALE) as i64,
                py - TEXT_H / 2,
                &s,
                SCALE,
                BLACK,
            );
        }
        // The frame, one pixel outside the plot area so that data on the edges stays visible.
        c.fill_rect(a.x0 - 1, a.y0 - 1, a.x1 - a.x0 + 2, 1, BLACK);
        c.fill_rect(a.x0 - 1, a.y1, a.x1 - a.x0 + 2, 1, BLACK);
        c.fill_rect(a.x0 - 1, a.y0 - 1, 1, a.y1 - a.y0 + 2, BLACK);
        c.fill_rect(a.x1, a.y0 - 1, 1, a.y1 - a.y0 + 2, BLACK);
        let centre_x = (a.x0 + a.x1) / 2;
        let tw = |s: &str| text_width(s, SCALE) as i64;
        c.text(centre_x - tw(&self.title) / 2, 8, &self.title, SCALE, BLACK);
        c.text(
            centre_x - tw(&self.x_label) / 2,
            a.y1 + TEXT_H + 16,
            &self.x_label,
            SCALE,
            BLACK,
        );
        let centre_y = (a.y0 + a.y1) / 2;
        c.text_up(
            6,
            centre_y + tw(&self.y_label) / 2,
            &self.y_label,
            SCALE,
            BLACK,
        );
    }

    fn draw_legend(&self, c: &mut Canvas, l: &Layout) {
        let x = l.area.x1 + 14;
        for (i, (name, _)) in self.series.iter().enumerate() {
            let y = l.area.y0 + 4 + i as i64 * (TEXT_H + 8);
            let colour = PALETTE[i % PALETTE.len()];
            c.fill_rect(x, y + TEXT_H / 2 - 1, 18, 3, colour);
            c.text(x + 24, y, name, SCALE, BLACK);
        }
    }
}

/// The fixed range (checked) or the data's range made nice.
fn axis_range(
    key: &str,
    fixed: Option<(f64, f64)>,
    values: impl Iterator<Item = f64>,
) -> Result<(f64, f64)> {
    if let Some((lo, hi)) = fixed {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(Error::invalid(
                key,
                format!("[{lo}, {hi}]"),
                "must be finite with lo < hi",
            ));
        }
        return Ok((lo, hi));
    }
    let (lo, hi) = values.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    Ok(ticks::nice_range(lo, hi, TICKS))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn chart() -> LineChart {
        LineChart::new("Accuracy", "threshold (px)", "fraction")
            .x_range(0.0, 10.0)
            .y_range(0.0, 1.0)
            .series("a", &[(0.0, 0.0), (10.0, 1.0)])
            .series("b", &[(0.0, 1.0), (10.0, 1.0)])
    }

    fn pixel(img: &RgbImage, (x, y): (f64, f64)) -> Rgb {
        img.get_pixel(x.round() as u32, y.round() as u32).0
    }

    #[test]
    fn series_pixels_land_where_the_data_is() {
        let c = chart();
        let img = c.render().unwrap();
        let l = c.layout().unwrap();
        // The diagonal of series "a" passes through (5, 0.5); series "b" runs along y = 1.
        assert_eq!(pixel(&img, l.map(5.0, 0.5)), PALETTE[0]);
        assert_eq!(pixel(&img, l.map(2.5, 0.25)), PALETTE[0]);
        assert_eq!(pixel(&img, l.map(7.0, 1.0)), PALETTE[1]);
        // Away from both lines the plot area is background or grid.
        let bg = pixel(&img, l.map(8.3, 0.13));
        assert!(bg == WHITE || bg == GRID, "{bg:?}");
        // The legend swatches carry both colours right of the plot area.
        let legend: Vec<Rgb> = (l.area.x1..img.width() as i64)
            .flat_map(|x| (0..img.height() as i64).map(move |y| (x, y)))
            .map(|(x, y)| img.get_pixel(x as u32, y as u32).0)
            .collect();
        assert!(legend.contains(&PALETTE[0]) && legend.contains(&PALETTE[1]));
        // Text (ticks, labels, title) is drawn in black outside the plot area.
        assert!(img.pixels().filter(|p| p.0 == BLACK).count() > 500);
    }

    #[test]
    fn automatic_ranges_include_the_data() {
        let c = LineChart::new("t", "x", "y").series("s", &[(1.0, 3.0), (4.0, 7.5)]);
        let l = c.layout().unwrap();
        assert!(l.x.0 <= 1.0 && l.x.1 >= 4.0 && l.y.0 <= 3.0 && l.y.1 >= 7.5);
        // A single point still gives a usable chart.
        assert!(LineChart::new("t", "x", "y")
            .series("s", &[(2.0, 2.0)])
            .render()
            .is_ok());
    }

    #[test]
    fn bad_input_is_an_error() {
        let none = LineChart::new("t", "x", "y");
        assert!(none
            .render()
            .unwrap_err()
            .to_string()
            .contains("at least one series"));
        let empty = LineChart::new("t", "x", "y").series("empty", &[]);
        assert!(empty.render().unwrap_err().to_string().contains("empty"));
        let nan = LineChart::new("t", "x", "y").series("bad", &[(0.0, 1.0), (1.0, f64::NAN)]);
        let e = nan.render().unwrap_err().to_string();
        assert!(e.contains("point 1") && e.contains("bad"), "{e}");
        assert!(chart().y_range(1.0, 1.0).render().is_err());
        assert!(chart().size(50, 50).render().is_err());
    }

    #[test]
    fn saves_a_readable_png() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("sub/chart.png");
        chart().size(640, 400).save_png(&p).unwrap();
        let back = image::open(&p).unwrap();
        assert_eq!((back.width(), back.height()), (640, 400));
    }
}
