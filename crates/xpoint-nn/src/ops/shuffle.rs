//! Depth-to-space and space-to-depth, as reshapes and permutations (so candle differentiates
//! them). Two channel orders exist (fidelity §0):
//!
//! * CRD (PyTorch `PixelShuffle`): output `(c, r·h+i, r·w+j)` = input `(c·r² + i·r + j, h, w)`;
//!   the interest-point head decodes with this (with C' = 1, class `8·dy + dx`).
//! * DCR (TensorFlow style): output `(c, r·h+i, r·w+j)` = input `((i·r + j)·C' + c, h, w)`; the
//!   reference's transformer encoders use this order.
//!
//! Shapes: `B×(C'·r²)×H×W ↔ B×C'×(r·H)×(r·W)`.

use candle_core::Tensor;

use crate::{Error, Result};

fn dims4(x: &Tensor, op: &str) -> Result<(usize, usize, usize, usize)> {
    x.dims4().map_err(|_| Error::SizeMismatch {
        what: format!("{op}: expected a B×C×H×W tensor, got {:?}", x.dims()),
    })
}

fn check_block(r: usize, op: &str) -> Result<()> {
    if r == 0 {
        return Err(Error::invalid(
            "block_size",
            r,
            format!("{op}: must be positive"),
        ));
    }
    Ok(())
}

fn channels_per_block(c: usize, r: usize, op: &str) -> Result<usize> {
    check_block(r, op)?;
    if !c.is_multiple_of(r * r) {
        return Err(Error::SizeMismatch {
            what: format!(
                "{op}: {c} channels are not a multiple of block² = {}",
                r * r
            ),
        });
    }
    Ok(c / (r * r))
}

/// CRD depth-to-space (`PixelShuffle(r)`): `B×(C'·r²)×H×W → B×C'×(r·H)×(r·W)`.
pub fn depth_to_space(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x, "depth_to_space")?;
    let co = channels_per_block(c, r, "depth_to_space")?;
    let t = x.reshape(vec![b, co, r, r, h, w])?;
    let t = t.permute(vec![0, 1, 4, 2, 5, 3])?;
    Ok(t.contiguous()?.reshape((b, co, h * r, w * r))?)
}

/// Inverse of [`depth_to_space`] (`PixelUnshuffle(r)`): `B×C×(r·H)×(r·W) → B×(C·r²)×H×W`.
pub fn space_to_depth(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x, "space_to_depth")?;
    let (hc, wc) = block_grid(h, w, r, "space_to_depth")?;
    let t = x.reshape(vec![b, c, hc, r, wc, r])?;
    let t = t.permute(vec![0, 1, 3, 5, 2, 4])?;
    Ok(t.contiguous()?.reshape((b, c * r * r, hc, wc))?)
}

/// DCR depth-to-space (TensorFlow order): `B×(r²·C')×H×W → B×C'×(r·H)×(r·W)`.
pub fn depth_to_space_dcr(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x, "depth_to_space_dcr")?;
    let co = channels_per_block(c, r, "depth_to_space_dcr")?;
    let t = x.reshape(vec![b, r, r, co, h, w])?;
    let t = t.permute(vec![0, 3, 4, 1, 5, 2])?;
    Ok(t.contiguous()?.reshape((b, co, h * r, w * r))?)
}

/// Inverse of [`depth_to_space_dcr`]: `B×C×(r·H)×(r·W) → B×(r²·C)×H×W`.
pub fn space_to_depth_dcr(x: &Tensor, r: usize) -> Result<Tensor> {
    let (b, c, h, w) = dims4(x, "space_to_depth_dcr")?;
    let (hc, wc) = block_grid(h, w, r, "space_to_depth_dcr")?;
    let t = x.reshape(vec![b, c, hc, r, wc, r])?;
    let t = t.permute(vec![0, 3, 5, 1, 2, 4])?;
    Ok(t.contiguous()?.reshape((b, r * r * c, hc, wc))?)
}

fn block_grid(h: usize, w: usize, r: usize, op: &str) -> Result<(usize, usize)> {
    check_block(r, op)?;
    if !h.is_multiple_of(r) || !w.is_multiple_of(r) {
        return Err(Error::SizeMismatch {
            what: format!("{op}: size {h}x{w} is not a multiple of the block {r}"),
        });
    }
    Ok((h / r, w / r))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::ops::gradcheck::check_gradient;
    use candle_core::Device;

    fn ramp(dims: (usize, usize, usize, usize)) -> Tensor {
        let n = dims.0 * dims.1 * dims.2 * dims.3;
        Tensor::arange(0u32, n as u32, &Device::Cpu)
            .unwrap()
            .to_dtype(candle_core::DType::F32)
            .unwrap()
            .reshape(dims)
            .unwrap()
    }

    #[test]
    fn crd_and_dcr_orders() {
        // 2 output channels, block 2: 8 input channels of 1×1.
        let x = ramp((1, 8, 1, 1));
        let crd: Vec<f32> = depth_to_space(&x, 2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // c=0 takes inputs 0..4 (c·r² + i·r + j); c=1 takes 4..8.
        assert_eq!(crd, vec![0., 1., 2., 3., 4., 5., 6., 7.]);
        let dcr: Vec<f32> = depth_to_space_dcr(&x, 2)
            .unwrap()
            .flatten_all()
            .unwrap()
            .to_vec1()
            .unwrap();
        // c=0 takes (i·r + j)·C' + 0 = 0, 2, 4, 6.
        assert_eq!(dcr, vec![0., 2., 4., 6., 1., 3., 5., 7.]);
    }

    #[test]
    fn cell_class_is_8dy_plus_dx() {
        let x = ramp((1, 64, 1, 1));
        let y = depth_to_space(&x, 8).unwrap();
        let v: Vec<Vec<f32>> = y.squeeze(0).unwrap().squeeze(0).unwrap().to_vec2().unwrap();
        assert_eq!(v[3][5], 29.0);
    }

    #[test]
    fn round_trips() {
        let x = ramp((2, 3, 8, 12));
        let a = space_to_depth(&x, 4).unwrap();
        assert_eq!(a.dims(), &[2, 48, 2, 3]);
        let back = depth_to_space(&a, 4).unwrap();
        assert_eq!(
            back.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            x.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
        let d = space_to_depth_dcr(&x, 2).unwrap();
        let back = depth_to_space_dcr(&d, 2).unwrap();
        assert_eq!(
            back.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            x.flatten_all().unwrap().to_vec1::<f32>().unwrap()
        );
    }

    #[test]
    fn gradients() {
        let x = crate::ops::seeded_normal(1, 0f32, 1., (1, 8, 2, 3)).unwrap();
        check_gradient(|t| depth_to_space(t, 2), &x, 1e-2, 1e-3).unwrap();
        check_gradient(|t| depth_to_space_dcr(t, 2), &x, 1e-2, 1e-3).unwrap();
    }

    #[test]
    fn rejects_bad_sizes() {
        assert!(depth_to_space(&ramp((1, 6, 1, 1)), 2).is_err());
        assert!(space_to_depth(&ramp((1, 1, 3, 4)), 2).is_err());
        assert!(space_to_depth(&ramp((1, 1, 4, 4)), 0).is_err());
    }
}
