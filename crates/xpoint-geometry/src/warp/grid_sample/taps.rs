//! The sampling rule of PyTorch's `grid_sample`, written once for every caller: which source
//! pixels one normalised grid point reads, with which weights, and how those weights move with
//! the grid point (for the network layer's backward pass). Generic over the arithmetic, so
//! the label warper samples in f64 and the network layer in f32 from the same rule.

use std::ops::{Add, Div, Mul, Neg, Rem, Sub};

use super::{GridSampleOptions, Padding};
use crate::warp::Interpolation;

/// The float types the rule is evaluated in (`f32`, `f64`).
pub trait SampleFloat:
    Copy
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Rem<Output = Self>
    + Neg<Output = Self>
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// 2.
    const TWO: Self;
    /// `n` converted (rounded) to this type.
    fn from_usize(n: usize) -> Self;
    /// A pixel value widened or kept.
    fn from_f32(v: f32) -> Self;
    /// Largest integer not above.
    fn floor(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Nearest integer, ties to even (PyTorch's `nearbyint`).
    fn round_ties_even(self) -> Self;
    /// Neither infinite nor NaN.
    fn is_finite(self) -> bool;
    /// Saturating conversion to an index; out-of-range values stay out of range.
    fn to_index(self) -> i64;
}

macro_rules! sample_float {
    ($t:ty) => {
        impl SampleFloat for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const TWO: Self = 2.0;
            fn from_usize(n: usize) -> Self {
                n as $t
            }
            fn from_f32(v: f32) -> Self {
                v as $t
            }
            fn floor(self) -> Self {
                <$t>::floor(self)
            }
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            fn round_ties_even(self) -> Self {
                <$t>::round_ties_even(self)
            }
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            fn to_index(self) -> i64 {
                self as i64
            }
        }
    };
}
sample_float!(f32);
sample_float!(f64);

/// The source pixels one grid point reads (row-major indices `y·W + x`), taps that read zero
/// padding left out, in the order top-left, top-right, bottom-left, bottom-right.
#[derive(Clone, Copy, Debug)]
pub struct Taps<T> {
    /// Source indices of the first `len` taps.
    pub idx: [usize; 4],
    /// Interpolation weights.
    pub weight: [T; 4],
    /// `∂weight / ∂x` in source pixels (bilinear; 0 for nearest).
    pub dweight_dx: [T; 4],
    /// `∂weight / ∂y` in source pixels.
    pub dweight_dy: [T; 4],
    /// How many taps are used.
    pub len: usize,
    /// `∂x_source / ∂grid_x` and `∂y_source / ∂grid_y`, with the padding rule's factors.
    pub dsource_dgrid: (T, T),
}

impl<T: SampleFloat> Taps<T> {
    fn empty(dsource_dgrid: (T, T)) -> Self {
        Self {
            idx: [0; 4],
            weight: [T::ZERO; 4],
            dweight_dx: [T::ZERO; 4],
            dweight_dy: [T::ZERO; 4],
            len: 0,
            dsource_dgrid,
        }
    }

    fn push(&mut self, i: usize, w: T, dx: T, dy: T) {
        let k = self.len;
        self.idx[k] = i;
        self.weight[k] = w;
        self.dweight_dx[k] = dx;
        self.dweight_dy[k] = dy;
        self.len += 1;
    }

    /// The weighted sum of `value(index)` over the taps, accumulated in tap order from 0.
    pub fn apply(&self, value: impl Fn(usize) -> f32) -> T {
        let mut acc = T::ZERO;
        for k in 0..self.len {
            acc = acc + self.weight[k] * T::from_f32(value(self.idx[k]));
        }
        acc
    }
}

/// The taps for the normalised grid point `(gx, gy)` on a `width × height` input.
pub fn taps<T: SampleFloat>(
    gx: T,
    gy: T,
    width: usize,
    height: usize,
    opts: GridSampleOptions,
) -> Taps<T> {
    let (x, mx) = source_coordinate(gx, width, opts);
    let (y, my) = source_coordinate(gy, height, opts);
    let mut t = Taps::empty((mx, my));
    if !x.is_finite() || !y.is_finite() {
        return t;
    }
    let inside =
        |xi: i64, yi: i64| (0..width as i64).contains(&xi) && (0..height as i64).contains(&yi);
    let at = |xi: i64, yi: i64| yi as usize * width + xi as usize;
    match opts.mode {
        Interpolation::Nearest => {
            let (xi, yi) = (
                x.round_ties_even().to_index(),
                y.round_ties_even().to_index(),
            );
            if inside(xi, yi) {
                t.push(at(xi, yi), T::ONE, T::ZERO, T::ZERO);
            }
        }
        Interpolation::Bilinear => {
            let (x0, y0) = (x.floor(), y.floor());
            let (fx, fy) = (x - x0, y - y0);
            let (xi, yi) = (x0.to_index(), y0.to_index());
            let (gx0, gy0) = (T::ONE - fx, T::ONE - fy);
            let corners = [
                (xi, yi, gx0, gy0, -T::ONE, -T::ONE),
                (xi.saturating_add(1), yi, fx, gy0, T::ONE, -T::ONE),
                (xi, yi.saturating_add(1), gx0, fy, -T::ONE, T::ONE),
                (
                    xi.saturating_add(1),
                    yi.saturating_add(1),
                    fx,
                    fy,
                    T::ONE,
                    T::ONE,
                ),
            ];
            for (cx, cy, wx, wy, sx, sy) in corners {
                if inside(cx, cy) {
                    t.push(at(cx, cy), wx * wy, sx * wy, sy * wx);
                }
            }
        }
    }
    t
}

/// Grid coordinate → source pixel coordinate with the padding rule applied (PyTorch's
/// `grid_sampler_compute_source_index`), and its derivative.
fn source_coordinate<T: SampleFloat>(g: T, size: usize, opts: GridSampleOptions) -> (T, T) {
    let s = T::from_usize(size);
    let (x, d) = if opts.align_corners {
        ((g + T::ONE) / T::TWO * (s - T::ONE), (s - T::ONE) / T::TWO)
    } else {
        (((g + T::ONE) * s - T::ONE) / T::TWO, s / T::TWO)
    };
    match opts.padding {
        Padding::Zeros => (x, d),
        Padding::Border => {
            let (c, dc) = clip(x, s);
            (c, d * dc)
        }
        Padding::Reflection => {
            let (r, dr) = if opts.align_corners {
                reflect(x, T::ZERO, T::TWO * (s - T::ONE))
            } else {
                reflect(x, -T::ONE, T::TWO * s - T::ONE)
            };
            let (c, dc) = clip(r, s);
            (c, d * dr * dc)
        }
    }
}

/// Clamps to `[0, size − 1]`; the derivative is 0 where clamped (PyTorch's convention). NaN
/// passes through.
fn clip<T: SampleFloat>(x: T, size: T) -> (T, T) {
    let hi = size - T::ONE;
    if x <= T::ZERO {
        (T::ZERO, T::ZERO)
    } else if x >= hi {
        (hi, T::ZERO)
    } else {
        (x, T::ONE)
    }
}

/// Reflects `x` into `[twice_low / 2, twice_high / 2]` (bounds doubled so half-pixel bounds
/// stay integers, as in PyTorch), with `∂out / ∂x` (±1).
pub(super) fn reflect<T: SampleFloat>(x: T, twice_low: T, twice_high: T) -> (T, T) {
    if twice_low == twice_high {
        return (T::ZERO, T::ZERO);
    }
    let min = twice_low / T::TWO;
    let span = (twice_high - twice_low) / T::TWO;
    let shifted = x - min;
    let sign = if shifted < T::ZERO { -T::ONE } else { T::ONE };
    let a = shifted.abs();
    let extra = a % span;
    let flips = (a / span).floor();
    if flips % T::TWO == T::ZERO {
        (extra + min, sign)
    } else {
        (span - extra + min, -sign)
    }
}
