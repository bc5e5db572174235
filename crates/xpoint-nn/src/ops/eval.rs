//! Borrowed f32 views of CPU tensors, for handing tensor data to the row kernels of
//! `xpoint-kernels` (which compute what the differentiable ops compute, without an autograd
//! graph); the tests check the kernels against those ops.

use crate::{Error, Result};
use candle_core::{Layout, Storage, StorageRef, Tensor};

/// A borrowed view of a contiguous f32 CPU tensor; several can be held at once.
pub struct F32View<'a> {
    storage: StorageRef<'a>,
    start: usize,
    end: usize,
}

impl<'a> F32View<'a> {
    /// Borrows `t`'s data; errors on other devices, dtypes or non-contiguous layouts.
    pub fn new(t: &'a Tensor, what: &str) -> Result<Self> {
        let (storage, layout): (_, &Layout) = t.storage_and_layout();
        let range = layout.contiguous_offsets();
        let ok = matches!(&*storage, Storage::Cpu(c) if c.as_slice::<f32>().is_ok());
        match range {
            Some((start, end)) if ok => Ok(F32View {
                storage,
                start,
                end,
            }),
            _ => Err(Error::msg(format!(
                "{what}: needs a contiguous f32 CPU tensor, got {:?} {:?}",
                t.dtype(),
                t.dims()
            ))),
        }
    }

    /// The data.
    pub fn as_slice(&self) -> &[f32] {
        match &*self.storage {
            Storage::Cpu(c) => c
                .as_slice::<f32>()
                .map_or(&[], |s| &s[self.start..self.end]),
            _ => &[],
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use crate::ops::{gelu, gelu_in_place, layer_norm};
    use candle_core::Device;
    use xpoint_kernels::{
        add_rows, layer_norm_rows, layer_norm_rows_of, linear_rows, linear_rows_into,
    };

    fn vec_of(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    #[test]
    fn kernels_match_the_tensor_ops() {
        let dev = Device::Cpu;
        let (rows, cin, cout) = (300, 24, 40);
        let x = crate::ops::seeded_normal(1, 0f32, 1., (rows, cin)).unwrap();
        let w = crate::ops::seeded_normal(2, 0f32, 0.3, (cout, cin)).unwrap();
        let b = crate::ops::seeded_normal(3, 0f32, 1., cout).unwrap();
        let want = x
            .matmul(&w.t().unwrap())
            .unwrap()
            .broadcast_add(&b)
            .unwrap();
        let (xv, wv, bv) = (vec_of(&x), vec_of(&w), vec_of(&b));
        let got = linear_rows(&xv, cin, &wv, Some(&bv)).unwrap();
        assert!(max_diff(&got, &vec_of(&want)) < 1e-4);
        let nobias = linear_rows(&xv, cin, &wv, None).unwrap();
        let want = vec_of(&x.matmul(&w.t().unwrap()).unwrap());
        assert!(max_diff(&nobias, &want) < 1e-4);
        assert!(linear_rows(&xv, cin + 1, &wv, None).is_err());
        // Into a reused buffer: the same values, and a buffer of the wrong size is an error.
        let mut buf = vec![f32::NAN; nobias.len()];
        linear_rows_into(&xv, cin, &wv, None, &mut buf).unwrap();
        assert_eq!(buf, nobias);
        assert!(linear_rows_into(&xv, cin, &wv, None, &mut buf[1..]).is_err());

        let g = crate::ops::seeded_normal(4, 1f32, 0.2, cout).unwrap();
        let res = crate::ops::seeded_normal(5, 0f32, 1., (rows, cout)).unwrap();
        let y = Tensor::from_vec(got.clone(), (rows, cout), &dev).unwrap();
        let want = (layer_norm(&y, &g, &b, 1e-5).unwrap() + &res).unwrap();
        let (gv, rv) = (vec_of(&g), vec_of(&res));
        let ln = layer_norm_rows(got.clone(), Some(&rv), &gv, &bv, 1e-5).unwrap();
        assert!(max_diff(&ln, &vec_of(&want)) < 1e-5);
        // Out of place: the same values, the input left as it was.
        assert_eq!(
            layer_norm_rows_of(&got, Some(&rv), &gv, &bv, 1e-5).unwrap(),
            ln
        );
        assert!(layer_norm_rows_of(&got, Some(&rv[1..]), &gv, &bv, 1e-5).is_err());
        assert_eq!(
            add_rows(got.clone(), &rv).unwrap(),
            vec_of(&(&y + &res).unwrap())
        );

        let mut h = got.clone();
        gelu_in_place(&mut h);
        assert_eq!(h, vec_of(&gelu(&y).unwrap()));
        assert_eq!(crate::ops::gelu_of(&got), h);
        let view = F32View::new(&y, "test").unwrap();
        assert_eq!(view.as_slice(), &got[..]);
        assert!(F32View::new(&y.t().unwrap(), "test").is_err());
    }
}
