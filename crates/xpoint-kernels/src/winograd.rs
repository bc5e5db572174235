//! 3×3, stride-1, 1-px-padded convolution by Winograd's minimal filtering F(2×2, 3×3)
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016): every 2×2
//! output tile is `Aᵀ[(G g Gᵀ) ⊙ (Bᵀ d B)]A` of its 4×4 input tile `d`, so the channel sums are
//! 16 GEMMs with 16 multiplications per tile instead of 36, 2.25× fewer. Eval-mode inference
//! only: the epilogue (bias, ReLU, batch norm) is applied as the tiles are written, and a
//! following 2×2 max pool is fused too, since a 2×2 output tile is exactly one pooling window.
//!
//! Shapes: input `C×H×W` per image, kernel `O×C×3×3` (the PyTorch layout), output `O×H×W`, or
//! `O×⌊H/2⌋×⌊W/2⌋` pooled. Work is split into bands of tile rows, one thread each; a band's
//! transformed input `V` (`16×C×T`) and products `M` (`16×O×T`) for its `T` tiles stay in the
//! caches.

use std::cell::RefCell;

use gemm::{gemm, Parallelism};
use rayon::prelude::*;

use crate::conv_direct::{reflect, resize_stale, PadMode};

/// Bytes of `V` and `M` a band aims at (about a core's L2).
const BAND_BYTES: usize = 1 << 20;

/// One image's geometry.
#[derive(Clone, Copy, Debug)]
pub struct Geometry {
    /// Input channels.
    pub c: usize,
    /// Output channels.
    pub o: usize,
    /// Input (and unpooled output) height.
    pub h: usize,
    /// Input (and unpooled output) width.
    pub w: usize,
    /// Fuse a 2×2, stride-2 max pool (floor mode, NaN wins as in PyTorch).
    pub pool: bool,
}

impl Geometry {
    /// Output height and width.
    pub fn out_hw(&self) -> (usize, usize) {
        if self.pool {
            (self.h / 2, self.w / 2)
        } else {
            (self.h, self.w)
        }
    }

    /// Tile rows and columns: pooled outputs need only whole windows.
    fn tiles(&self) -> (usize, usize) {
        if self.pool {
            (self.h / 2, self.w / 2)
        } else {
            (self.h.div_ceil(2), self.w.div_ceil(2))
        }
    }
}

/// The transformed kernel `U = G g Gᵀ`, laid out `16×O×C` (one `O×C` matrix per tile position).
pub fn transform_kernel(kernel: &[f32], o: usize, c: usize) -> Vec<f32> {
    let mut u = vec![0f32; 16 * o * c];
    for oc in 0..o {
        for ci in 0..c {
            let g = &kernel[(oc * c + ci) * 9..][..9];
            // t = G g (4×3), then U = t Gᵀ (4×4); G = [1 0 0; ½ ½ ½; ½ −½ ½; 0 0 1].
            let mut t = [[0f32; 3]; 4];
            for j in 0..3 {
                let (g0, g1, g2) = (g[j], g[3 + j], g[6 + j]);
                t[0][j] = g0;
                t[1][j] = 0.5 * (g0 + g1 + g2);
                t[2][j] = 0.5 * (g0 - g1 + g2);
                t[3][j] = g2;
            }
            for (i, r) in t.iter().enumerate() {
                let row = [
                    r[0],
                    0.5 * (r[0] + r[1] + r[2]),
                    0.5 * (r[0] - r[1] + r[2]),
                    r[2],
                ];
                for (j, v) in row.into_iter().enumerate() {
                    u[((i * 4 + j) * o + oc) * c + ci] = v;
                }
            }
        }
    }
    u
}

thread_local! {
    /// A band's `V`, `M` and row-transform buffers, reused across bands and layers.
    static BAND: RefCell<(Vec<f32>, Vec<f32>, Vec<f32>)> =
        const { RefCell::new((Vec::new(), Vec::new(), Vec::new())) };
}

/// Padded row `r` (input row `r − 1`) of channel `ci`, `wq` wide, into `dst`.
fn padded_row(x: &[f32], g: &Geometry, mode: PadMode, ci: usize, r: usize, dst: &mut [f32]) {
    let (h, w) = (g.h, g.w);
    let y = r as isize - 1;
    let row = match mode {
        _ if y >= 0 && (y as usize) < h => Some(y as usize),
        PadMode::Reflect if y == -1 || y == h as isize => Some(reflect(y, h)),
        _ => None,
    };
    dst.fill(0.0);
    let Some(row) = row else { return };
    let s = &x[(ci * h + row) * w..][..w];
    dst[1..=w].copy_from_slice(s);
    if mode == PadMode::Reflect {
        dst[0] = s[reflect(-1, w)];
        dst[w + 1] = s[reflect(w as isize, w)];
    }
}

/// What follows the convolution, per output channel: `y = v + bias`, an optional ReLU, then
/// `y·scale + shift`, then an optional ReLU (eval-mode batch norm before or after the ReLU).
#[derive(Clone, Debug, Default)]
pub struct Epilogue {
    pub bias: Vec<f32>,
    pub scale: Vec<f32>,
    pub shift: Vec<f32>,
    pub relu_before: bool,
    pub relu_after: bool,
}

impl Epilogue {
    /// Channel `oc`'s epilogue of one value.
    #[inline]
    pub fn value(&self, oc: usize, v: f32) -> f32 {
        let mut y = v + self.bias[oc];
        if self.relu_before {
            y = y.max(0.0);
        }
        y = y * self.scale[oc] + self.shift[oc];
        if self.relu_after {
            y = y.max(0.0);
        }
        y
    }

    /// Applies channel `oc`'s epilogue to `v` in place.
    pub fn apply(&self, oc: usize, v: &mut [f32]) {
        let (b, a, s) = (self.bias[oc], self.scale[oc], self.shift[oc]);
        match (self.relu_before, self.relu_after) {
            (false, false) => v.iter_mut().for_each(|y| *y = (*y + b) * a + s),
            (true, false) => v.iter_mut().for_each(|y| *y = (*y + b).max(0.0) * a + s),
            (false, true) => v.iter_mut().for_each(|y| *y = ((*y + b) * a + s).max(0.0)),
            (true, true) => v
                .iter_mut()
                .for_each(|y| *y = ((*y + b).max(0.0) * a + s).max(0.0)),
        }
    }
}

/// Convolves one image `x` (`C×H×W`) with the transformed kernel `u` (from
/// [`transform_kernel`]) into `out` (`O×Ho×Wo`, see [`Geometry::out_hw`]): every convolution
/// output goes through `epi`, then the pool if asked. Needs `H, W ≥ 2` for reflection and
/// `epi`'s vectors of length `O`.
pub fn conv3x3_into(
    x: &[f32],
    u: &[f32],
    g: &Geometry,
    mode: PadMode,
    epi: &Epilogue,
    out: &mut [f32],
) {
    let (nty, ntx) = g.tiles();
    let (ho, wo) = g.out_hw();
    debug_assert_eq!(x.len(), g.c * g.h * g.w);
    debug_assert_eq!(u.len(), 16 * g.o * g.c);
    debug_assert_eq!(out.len(), g.o * ho * wo);
    if nty == 0 || ntx == 0 {
        return;
    }
    let per_tile = 16 * (g.c + g.o) * std::mem::size_of::<f32>();
    let rows_per_band = (BAND_BYTES / per_tile / ntx).clamp(1, nty);
    let bands: Vec<(usize, usize)> = (0..nty)
        .step_by(rows_per_band)
        .map(|s| (s, (s + rows_per_band).min(nty)))
        .collect();
    let out_ptr = SendPtr(out.as_mut_ptr());
    bands.par_iter().for_each(|&(ty0, ty1)| {
        BAND.with(|cell| {
            let mut bufs = cell.borrow_mut();
            let (v, m, rows) = &mut *bufs;
            let dst = out_ptr;
            input_transform(x, g, mode, (ty0, ty1), v, rows);
            let t = (ty1 - ty0) * ntx;
            resize_stale(m, 16 * g.o * t);
            for k in 0..16 {
                // SAFETY: M_k (O×T, row stride T) = U_k (O×C, row stride C) · V_k (C×T, row
                // stride T), all inside their buffers, which this thread owns.
                unsafe {
                    gemm(
                        g.o,
                        t,
                        g.c,
                        m.as_mut_ptr().add(k * g.o * t),
                        1,
                        t as isize,
                        false,
                        u.as_ptr().add(k * g.o * g.c),
                        1,
                        g.c as isize,
                        v.as_ptr().add(k * g.c * t),
                        1,
                        t as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        Parallelism::None,
                    );
                }
            }
            output_transform(m, g, epi, (ty0, ty1), dst);
        })
    });
}

/// `V = Bᵀ d B` of every tile of the band and every channel into `v` (`16×C×T`), from padded
/// rows split into even and odd columns, so that every step is a contiguous vector loop.
fn input_transform(
    x: &[f32],
    g: &Geometry,
    mode: PadMode,
    (ty0, ty1): (usize, usize),
    v: &mut Vec<f32>,
    rows: &mut Vec<f32>,
) {
    let (_, ntx) = g.tiles();
    let t = (ty1 - ty0) * ntx;
    // Tiles read 2·ntx + 2 padded columns; a row is built whole (w + 2) even when pooling an
    // odd width leaves its last column unread.
    let wq = (2 * ntx + 2).max(g.w + 2).next_multiple_of(2);
    let half = wq / 2;
    resize_stale(v, 16 * g.c * t);
    resize_stale(rows, 9 * wq);
    // `padded`: one padded row; `sp`: the band's 4 rows as [even columns | odd columns];
    // `tr`: Bᵀ d of those 4 rows, same layout.
    let (padded, rest) = rows.split_at_mut(wq);
    let (sp, tr) = rest.split_at_mut(4 * wq);
    let mut planes: Vec<&mut [f32]> = v.chunks_exact_mut(g.c * t).collect();
    for ci in 0..g.c {
        for ty in ty0..ty1 {
            for (i, r) in sp.chunks_exact_mut(wq).enumerate() {
                padded_row(x, g, mode, ci, 2 * ty + i, padded);
                let (e, o) = r.split_at_mut(half);
                for ((pair, e), o) in padded.chunks_exact(2).zip(e).zip(o) {
                    *e = pair[0];
                    *o = pair[1];
                }
            }
            let (r0, rest) = sp.split_at(wq);
            let (r1, rest) = rest.split_at(wq);
            let (r2, r3) = rest.split_at(wq);
            let (t0, rest) = tr.split_at_mut(wq);
            let (t1, rest) = rest.split_at_mut(wq);
            let (t2, t3) = rest.split_at_mut(wq);
            for k in 0..wq {
                t0[k] = r0[k] - r2[k];
                t1[k] = r1[k] + r2[k];
                t2[k] = r2[k] - r1[k];
                t3[k] = r1[k] - r3[k];
            }
            let at = ci * t + (ty - ty0) * ntx;
            for (quad, ti) in planes.chunks_exact_mut(4).zip(tr.chunks_exact(wq)) {
                let [p0, p1, p2, p3] = quad else { continue };
                let (e, o) = ti.split_at(half);
                let (e, o) = (&e[..=ntx], &o[..=ntx]);
                let (p0, p1) = (&mut p0[at..at + ntx], &mut p1[at..at + ntx]);
                let (p2, p3) = (&mut p2[at..at + ntx], &mut p3[at..at + ntx]);
                for tx in 0..ntx {
                    p0[tx] = e[tx] - e[tx + 1];
                    p1[tx] = o[tx] + e[tx + 1];
                    p2[tx] = e[tx + 1] - o[tx];
                    p3[tx] = o[tx] - o[tx + 1];
                }
            }
        }
    }
}

/// `Aᵀ M A` of every tile of the band, per output channel, through the epilogue, then pooled
/// or written as 2×2 tiles. Works in place in `m`.
fn output_transform(
    m: &mut [f32],
    g: &Geometry,
    epi: &Epilogue,
    (ty0, ty1): (usize, usize),
    dst: SendPtr,
) {
    let (_, ntx) = g.tiles();
    let (ho, wo) = g.out_hw();
    let t = (ty1 - ty0) * ntx;
    let mut planes: Vec<&mut [f32]> = m.chunks_exact_mut(g.o * t).collect();
    for oc in 0..g.o {
        let mut q: Vec<&mut [f32]> = planes
            .iter_mut()
            .map(|p| &mut p[oc * t..(oc + 1) * t])
            .collect();
        // s = Aᵀ m into rows 0 and 1 (Aᵀ = [1 1 1 0; 0 1 −1 −1]), then y = s A into
        // positions 0, 1 (first output row) and 4, 5 (second).
        for j in 0..4 {
            let (top, bottom) = q.split_at_mut(8);
            let (r0, r1) = top.split_at_mut(4);
            let (r2, r3) = bottom.split_at_mut(4);
            let rows = r0[j].iter_mut().zip(r1[j].iter_mut());
            for ((a, b), (&m2, &m3)) in rows.zip(r2[j].iter().zip(r3[j].iter())) {
                let (m0, m1) = (*a, *b);
                *a = m0 + m1 + m2;
                *b = m1 - m2 - m3;
            }
        }
        for row in [0, 4] {
            let (s, rest) = q[row..row + 4].split_at_mut(1);
            let (s1, rest) = rest.split_at_mut(1);
            let cols = s[0].iter_mut().zip(s1[0].iter_mut());
            for ((a, b), (&s2, &s3)) in cols.zip(rest[0].iter().zip(rest[1].iter())) {
                let (s0, s1) = (*a, *b);
                *a = s0 + s1 + s2;
                *b = s1 - s2 - s3;
            }
        }
        for k in [0, 1, 4, 5] {
            epi.apply(oc, q[k]);
        }
        let plane = oc * ho * wo;
        for ty in ty0..ty1 {
            let at = (ty - ty0) * ntx;
            let [y00, y01, y10, y11] = [0, 1, 4, 5].map(|k| &q[k][at..at + ntx]);
            if g.pool {
                // SAFETY: row ty of plane oc, inside `out`; other bands write other rows.
                let row = unsafe { std::slice::from_raw_parts_mut(dst.0.add(plane + ty * wo), wo) };
                let top = y00.iter().zip(y01);
                for ((px, (&a, &b)), (&c, &d)) in row.iter_mut().zip(top).zip(y10.iter().zip(y11)) {
                    *px = nan_max(nan_max(a, b), nan_max(c, d));
                }
                continue;
            }
            for (dy, (l, r)) in [(y00, y01), (y10, y11)].into_iter().enumerate() {
                let yy = 2 * ty + dy;
                if yy >= ho {
                    break;
                }
                // SAFETY: row yy of plane oc, as above.
                let row = unsafe { std::slice::from_raw_parts_mut(dst.0.add(plane + yy * wo), wo) };
                let (pairs, tail) = row.split_at_mut(wo / 2 * 2);
                for (px, (&a, &b)) in pairs.chunks_exact_mut(2).zip(l.iter().zip(r)) {
                    px[0] = a;
                    px[1] = b;
                }
                if let Some(last) = tail.first_mut() {
                    *last = l[ntx - 1];
                }
            }
        }
    }
}

/// The larger of two values, NaN winning (PyTorch's max pool).
#[inline]
fn nan_max(a: f32, b: f32) -> f32 {
    if b > a || b.is_nan() {
        b
    } else {
        a
    }
}

#[derive(Clone, Copy)]
struct SendPtr(*mut f32);
// SAFETY: bands write disjoint output rows of one buffer.
unsafe impl Send for SendPtr {}
unsafe impl Sync for SendPtr {}

/// Whether [`conv3x3_into`] applies and pays: a 3×3 kernel, 1 px of padding, stride 1, enough
/// channels for the GEMMs, and an image of at least 2×2.
pub fn fits(c: usize, kh: usize, kw: usize, pad: usize, h: usize, w: usize) -> bool {
    c >= 16 && kh == 3 && kw == 3 && pad == 1 && h >= 2 && w >= 2
}

#[cfg(test)]
#[path = "winograd_tests.rs"]
mod tests;
