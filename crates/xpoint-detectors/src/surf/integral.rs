//! Integral image and Haar-like box patterns (Bay et al., CVIU 2008, §2.1 and §3.1).
//!
//! The integral image of an `H × W` 8-bit gray image is an `(H + 1) × (W + 1)` row-major buffer
//! whose entry `(r, c)` is the sum of the pixels above and to the left of `(r, c)`; a box sum
//! costs four look-ups whatever its size, which is what makes SURF's filters scale-free in cost.

/// The summed-area table, `(height + 1) × (width + 1)`, row-major.
///
/// Values are kept modulo 2³² (wrapping adds): a box sum computed from four corners with
/// wrapping arithmetic is exact as long as the box itself sums to less than 2³¹, which holds
/// for every filter SURF uses, so arbitrarily large images never overflow.
#[derive(Clone, Debug)]
pub(crate) struct Integral {
    /// Width of the table (`width + 1`), the row stride of every pattern offset.
    pub stride: usize,
    /// Height of the table (`height + 1`).
    pub rows: usize,
    data: Vec<u32>,
}

impl Integral {
    /// Builds the table of a row-major `height × width` image.
    pub fn new(gray: &[u8], width: usize, height: usize) -> Self {
        let stride = width + 1;
        let rows = height + 1;
        let mut data = vec![0u32; stride * rows];
        for y in 0..height {
            let mut row_sum = 0u32;
            let src = &gray[y * width..(y + 1) * width];
            let (above, below) = data.split_at_mut((y + 1) * stride);
            let prev = &above[y * stride..(y + 1) * stride];
            let cur = &mut below[..stride];
            for x in 0..width {
                row_sum = row_sum.wrapping_add(u32::from(src[x]));
                cur[x + 1] = prev[x + 1].wrapping_add(row_sum);
            }
        }
        Integral { stride, rows, data }
    }

    /// Width of the source image.
    pub fn width(&self) -> usize {
        self.stride - 1
    }

    /// Height of the source image.
    pub fn height(&self) -> usize {
        self.rows - 1
    }

    /// Evaluates `pattern` with its top-left corner at table index `origin`.
    ///
    /// The accumulation runs in f64 and is rounded to f32 once, so that the response does not
    /// depend on the order of the boxes.
    #[inline]
    pub fn eval(&self, origin: usize, pattern: &[HaarBox]) -> f32 {
        let s = &self.data[origin..];
        let mut d = 0.0f64;
        for b in pattern {
            let sum = s[b.p0]
                .wrapping_add(s[b.p3])
                .wrapping_sub(s[b.p1])
                .wrapping_sub(s[b.p2]) as i32;
            d += f64::from(sum) * f64::from(b.w);
        }
        d as f32
    }
}

/// One weighted box of a pattern, as offsets of its four corners from the pattern origin.
#[derive(Clone, Copy, Debug, Default)]
pub(crate) struct HaarBox {
    p0: usize,
    p1: usize,
    p2: usize,
    p3: usize,
    /// Weight divided by the box area, so a response is a difference of mean intensities.
    w: f32,
}

/// Round half to even, as OpenCV's `cvRound` on an x86 build.
///
/// Adding and subtracting 1.5 · 2²³ rounds in the FPU's default mode (ties to even) without
/// the library call `round_ties_even` becomes on baseline x86-64, which is hot here.
#[inline]
pub(crate) fn round_i(v: f32) -> i32 {
    const MAGIC: f32 = 12_582_912.0;
    if v.abs() < 4_194_304.0 {
        ((v + MAGIC) - MAGIC) as i32
    } else {
        v.round_ties_even() as i32
    }
}

/// Scales a pattern given as `[x1, y1, x2, y2, weight]` boxes on a `base`-pixel grid to a
/// `size`-pixel grid, with corners rounded to the nearest pixel and weights normalised by the
/// rounded area.
pub(crate) fn scale_pattern<const N: usize>(
    src: &[[i32; 5]; N],
    base: i32,
    size: i32,
    stride: usize,
) -> [HaarBox; N] {
    let ratio = size as f32 / base as f32;
    let mut out = [HaarBox::default(); N];
    for (dst, b) in out.iter_mut().zip(src) {
        let x1 = round_i(ratio * b[0] as f32).max(0) as usize;
        let y1 = round_i(ratio * b[1] as f32).max(0) as usize;
        let x2 = round_i(ratio * b[2] as f32).max(0) as usize;
        let y2 = round_i(ratio * b[3] as f32).max(0) as usize;
        let area = ((x2 - x1) * (y2 - y1)).max(1) as f32;
        *dst = HaarBox {
            p0: y1 * stride + x1,
            p1: y2 * stride + x1,
            p2: y1 * stride + x2,
            p3: y2 * stride + x2,
            w: b[4] as f32 / area,
        };
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_rounding_matches_std() {
        for k in -4000..4000 {
            let v = k as f32 * 0.25 + 0.001 * (k % 3) as f32;
            assert_eq!(round_i(v), v.round_ties_even() as i32, "{v}");
        }
        assert_eq!(round_i(2.5), 2);
        assert_eq!(round_i(-2.5), -2);
        assert_eq!(round_i(1e9), 1_000_000_000);
    }

    #[test]
    fn box_sums_are_exact() {
        let (w, h) = (7, 5);
        let gray: Vec<u8> = (0..w * h).map(|i| (i * 37 % 256) as u8).collect();
        let ii = Integral::new(&gray, w, h);
        let pat = scale_pattern(&[[1, 1, 4, 3, 6]], 1, 1, ii.stride);
        let mut want = 0u32;
        for y in 1..3 {
            for x in 1..4 {
                want += u32::from(gray[y * w + x]);
            }
        }
        assert!((ii.eval(0, &pat) - want as f32).abs() < 1e-3);
    }
}
