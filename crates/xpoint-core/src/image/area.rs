//! Downscaling by pixel area (OpenCV's `INTER_AREA` for shrinking): each output pixel is the
//! mean of the source area it covers, with fractional weights at its edges. It reads the
//! decoded 8- or 16-bit buffer directly, one source row at a time, so a large image is never
//! held as full-size floats.

use rayon::prelude::*;

/// Per output index along one axis: the source indices it covers and their weights (which
/// sum to 1).
fn axis_weights(src: usize, dst: usize) -> Vec<Vec<(usize, f32)>> {
    let ratio = src as f64 / dst as f64;
    (0..dst)
        .map(|o| {
            let (lo, hi) = (o as f64 * ratio, ((o + 1) as f64 * ratio).min(src as f64));
            let first = lo.floor() as usize;
            let last = (hi.ceil() as usize).min(src);
            let mut taps: Vec<(usize, f32)> = (first..last)
                .map(|i| {
                    let overlap = (hi.min((i + 1) as f64) - lo.max(i as f64)).max(0.0);
                    (i, (overlap / ratio) as f32)
                })
                .filter(|&(_, w)| w > 0.0)
                .collect();
            let total: f32 = taps.iter().map(|t| t.1).sum();
            for t in &mut taps {
                t.1 /= total;
            }
            taps
        })
        .collect()
}

/// A source buffer: `width × height` pixels of `stride` interleaved values, of which the first
/// `channels` are kept (alpha dropped), each read as a float by `value`.
pub(super) struct Source<'a, T> {
    pub data: &'a [T],
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub channels: usize,
}

/// Shrinks `src` to `width × height` (each at most the source's), values scaled by `scale`
/// (1/255 for 8-bit, 1/65535 for 16-bit), returning interleaved f32 of `src.channels`.
pub(super) fn shrink<T: Copy + Sync>(
    src: &Source<'_, T>,
    width: usize,
    height: usize,
    value: impl Fn(T) -> f32 + Sync,
    scale: f32,
) -> Vec<f32> {
    let (cx, cy) = (
        axis_weights(src.width, width),
        axis_weights(src.height, height),
    );
    let ch = src.channels;
    let mut out = vec![0.0f32; width * height * ch];
    out.par_chunks_mut(width * ch)
        .zip(cy.par_iter())
        .for_each_with(vec![0.0f32; width * ch], |row, (dst, taps_y)| {
            for &(sy, wy) in taps_y {
                let line =
                    &src.data[sy * src.width * src.stride..(sy + 1) * src.width * src.stride];
                horizontal(line, src.stride, ch, &cx, &value, row);
                for (d, r) in dst.iter_mut().zip(row.iter()) {
                    *d += wy * r;
                }
            }
            for d in dst.iter_mut() {
                *d *= scale;
            }
        });
    out
}

/// One source row shrunk horizontally into `row` (`width × ch` values).
fn horizontal<T: Copy>(
    line: &[T],
    stride: usize,
    ch: usize,
    cx: &[Vec<(usize, f32)>],
    value: &impl Fn(T) -> f32,
    row: &mut [f32],
) {
    for (px, taps) in row.chunks_exact_mut(ch).zip(cx) {
        px.fill(0.0);
        for &(sx, wx) in taps {
            let p = &line[sx * stride..sx * stride + ch];
            for (o, &v) in px.iter_mut().zip(p) {
                *o += wx * value(v);
            }
        }
    }
}

/// The size of an image of `width × height` shrunk to at most `max_pixels`, keeping its
/// aspect ratio (each side at least 1).
pub fn fit_within(width: usize, height: usize, max_pixels: usize) -> (usize, usize) {
    let n = width as f64 * height as f64;
    if n <= max_pixels as f64 {
        return (width, height);
    }
    let s = (max_pixels as f64 / n).sqrt();
    let (mut w, mut h) = (
        ((width as f64 * s).floor() as usize).max(1),
        ((height as f64 * s).floor() as usize).max(1),
    );
    // Flooring keeps w·h ≤ max_pixels except where a side was raised to 1.
    while w * h > max_pixels && (w > 1 || h > 1) {
        if w >= h {
            w -= 1;
        } else {
            h -= 1;
        }
    }
    (w, h)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gray(data: &[u8], width: usize, height: usize) -> Source<'_, u8> {
        Source {
            data,
            width,
            height,
            stride: 1,
            channels: 1,
        }
    }

    #[test]
    fn integer_factor_is_the_block_mean() {
        let data: Vec<u8> = (0..16).map(|v| v * 10).collect();
        let out = shrink(&gray(&data, 4, 4), 2, 2, f32::from, 1.0);
        // Blocks {0,10,40,50}, {20,30,60,70}, {80,90,120,130}, {100,110,140,150}.
        assert_eq!(out, vec![25.0, 45.0, 105.0, 125.0]);
    }

    #[test]
    fn fractional_factor_weights_edges_and_keeps_constants() {
        let data = vec![200u8; 7 * 5];
        let out = shrink(&gray(&data, 7, 5), 3, 2, f32::from, 1.0 / 255.0);
        for v in out {
            assert!((v - 200.0 / 255.0).abs() < 1e-6, "{v}");
        }
        // 3 → 2: the middle source pixel is split half and half.
        let row = [0u8, 90, 180];
        let out = shrink(&gray(&row, 3, 1), 2, 1, f32::from, 1.0);
        assert!((out[0] - 30.0).abs() < 1e-4 && (out[1] - 150.0).abs() < 1e-4);
    }

    #[test]
    fn alpha_is_dropped_and_channels_kept() {
        // Two RGBA pixels → one RGB pixel.
        let data = [10u16, 20, 30, 65535, 30, 40, 50, 0];
        let src = Source {
            data: &data,
            width: 2,
            height: 1,
            stride: 4,
            channels: 3,
        };
        assert_eq!(shrink(&src, 1, 1, f32::from, 1.0), vec![20.0, 30.0, 40.0]);
    }

    #[test]
    fn fit_within_keeps_aspect_and_bound() {
        assert_eq!(fit_within(640, 512, 1 << 20), (640, 512));
        let (w, h) = fit_within(20_000, 20_000, 8_000_000);
        assert!(w * h <= 8_000_000 && w == h && w > 2800, "{w}x{h}");
        let (w, h) = fit_within(100_000, 3, 1000);
        assert!(w * h <= 1000 && h >= 1, "{w}x{h}");
        assert_eq!(fit_within(5, 1, 2), (2, 1));
    }
}
