//! VMamba's cross scan and cross merge (arXiv 2401.10166, SS2D): a feature map becomes four
//! token sequences, k0 row-major, k1 column-major, k2 = k0 reversed, k3 = k1 reversed; the
//! merge maps each direction back to spatial order and sums the four.
//!
//! Shapes (`L = H·W`): channel-first scan `B×C×H×W → B×4×C×L`, merge `B×4×C×H×W → B×C×L`;
//! channel-last scan `B×H×W×C → B×L×4×C`, merge `B×H×W×4×C → B×L×C`. (A merge input's
//! `H×W` is only a view of its sequence dimension, as in VMamba's `CrossMerge`.)
//!
//! On f32 CPU tensors the channel-first pair runs the kernels of `cross_op` (each the other's
//! backward). Everywhere else, and for the channel-last pair, each map is one `index_select`
//! over the flattened positions (whose backward is an index-add).

use candle_core::Tensor;

use super::cross_op::{CrossMergeOp, CrossScanOp, Grid};
use xpoint_core::{Error, Result};
use xpoint_nn::util::is_cpu_f32;

/// Position in the column-major sequence of spatial index `i` (row-major) on an `h×w` grid.
fn column_major(i: usize, h: usize, w: usize) -> usize {
    (i % w) * h + i / w
}

/// For each of the `4·L` scan outputs (direction-major), the spatial index it reads.
fn scan_index(h: usize, w: usize) -> Vec<u32> {
    let l = h * w;
    // Inverse of `column_major`: sequence position p reads row p % h, column p / h.
    let col = |p: usize| (p % h) * w + p / h;
    let mut idx = Vec::with_capacity(4 * l);
    idx.extend((0..l).map(|p| p as u32));
    idx.extend((0..l).map(|p| col(p) as u32));
    idx.extend((0..l).map(|p| (l - 1 - p) as u32));
    idx.extend((0..l).map(|p| col(l - 1 - p) as u32));
    idx
}

/// For each direction and spatial index, the position (in the flattened `4·L` scan outputs)
/// that the merge reads.
fn merge_index(h: usize, w: usize) -> Vec<u32> {
    let l = h * w;
    let mut idx = Vec::with_capacity(4 * l);
    idx.extend((0..l).map(|i| i as u32));
    idx.extend((0..l).map(|i| (l + column_major(i, h, w)) as u32));
    idx.extend((0..l).map(|i| (2 * l + l - 1 - i) as u32));
    idx.extend((0..l).map(|i| (3 * l + l - 1 - column_major(i, h, w)) as u32));
    idx
}

fn index_tensor(idx: Vec<u32>, like: &Tensor) -> Result<Tensor> {
    let n = idx.len();
    Ok(Tensor::from_vec(idx, n, like.device())?)
}

fn bad(op: &str, t: &Tensor, want: &str) -> Error {
    Error::SizeMismatch {
        what: format!("{op}: input is {:?}, expected {want}", t.dims()),
    }
}

/// Channel-first cross scan: `B×C×H×W → B×4×C×(H·W)`.
pub fn cross_scan(x: &Tensor) -> Result<Tensor> {
    if is_cpu_f32(x) {
        let (b, c, h, w) = x.dims4().map_err(|_| bad("cross_scan", x, "B×C×H×W"))?;
        return Ok(x
            .contiguous()?
            .apply_op1(CrossScanOp(Grid { b, c, h, w }))?);
    }
    cross_scan_indexed(x)
}

/// [`cross_scan`] through `index_select`, for any dtype and device.
pub(super) fn cross_scan_indexed(x: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = x.dims4().map_err(|_| bad("cross_scan", x, "B×C×H×W"))?;
    let l = h * w;
    let idx = index_tensor(scan_index(h, w), x)?;
    let seq = x.reshape((b, c, l))?.index_select(&idx, 2)?;
    Ok(seq.reshape((b, c, 4, l))?.transpose(1, 2)?.contiguous()?)
}

fn merge_dims(y: &Tensor) -> Result<(usize, usize, usize, usize)> {
    let (b, k, c, h, w) = y.dims5().map_err(|_| bad("cross_merge", y, "B×4×C×H×W"))?;
    if k != 4 {
        return Err(bad("cross_merge", y, "4 directions in dimension 1"));
    }
    Ok((b, c, h, w))
}

/// Channel-first cross merge: `B×4×C×H×W → B×C×(H·W)`.
pub fn cross_merge(y: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = merge_dims(y)?;
    if is_cpu_f32(y) {
        let y = y.contiguous()?.reshape((b, 4, c, h * w))?;
        return Ok(y.apply_op1(CrossMergeOp(Grid { b, c, h, w }))?);
    }
    cross_merge_indexed(y)
}

/// [`cross_merge`] through `index_select`, for any dtype and device.
pub(super) fn cross_merge_indexed(y: &Tensor) -> Result<Tensor> {
    let (b, c, h, w) = merge_dims(y)?;
    let l = h * w;
    let idx = index_tensor(merge_index(h, w), y)?;
    let flat = y
        .reshape((b, 4, c, l))?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((b, c, 4 * l))?;
    Ok(flat.index_select(&idx, 2)?.reshape((b, c, 4, l))?.sum(2)?)
}

/// Channel-last cross scan: `B×H×W×C → B×(H·W)×4×C`.
pub fn cross_scan_channel_last(x: &Tensor) -> Result<Tensor> {
    let (b, h, w, c) = x
        .dims4()
        .map_err(|_| bad("cross_scan_channel_last", x, "B×H×W×C"))?;
    let l = h * w;
    let idx = index_tensor(scan_index(h, w), x)?;
    let seq = x.reshape((b, l, c))?.index_select(&idx, 1)?;
    Ok(seq.reshape((b, 4, l, c))?.transpose(1, 2)?.contiguous()?)
}

/// Channel-last cross merge: `B×H×W×4×C → B×(H·W)×C`.
pub fn cross_merge_channel_last(y: &Tensor) -> Result<Tensor> {
    let (b, h, w, k, c) = y
        .dims5()
        .map_err(|_| bad("cross_merge_channel_last", y, "B×H×W×4×C"))?;
    if k != 4 {
        return Err(bad(
            "cross_merge_channel_last",
            y,
            "4 directions in dimension 3",
        ));
    }
    let l = h * w;
    let idx = index_tensor(merge_index(h, w), y)?;
    let flat = y
        .reshape((b, l, 4, c))?
        .transpose(1, 2)?
        .contiguous()?
        .reshape((b, 4 * l, c))?;
    Ok(flat.index_select(&idx, 1)?.reshape((b, 4, l, c))?.sum(1)?)
}
