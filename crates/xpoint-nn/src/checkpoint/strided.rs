//! Copying a strided view (PyTorch's size / stride / storage offset, in elements) out of a raw
//! storage into row-major order, for any element size.

/// The elements of a strided view in row-major order, `None` when it reaches past `data`.
pub(super) fn gather(
    data: &[u8],
    elem: usize,
    offset: usize,
    size: &[usize],
    stride: &[usize],
) -> Option<Vec<u8>> {
    let n = size.iter().try_fold(1usize, |a, &s| a.checked_mul(s))?;
    if n == 0 {
        return Some(Vec::new());
    }
    let mut last = offset;
    for (&s, &st) in size.iter().zip(stride) {
        last = last.checked_add((s - 1).checked_mul(st)?)?;
    }
    if last.checked_add(1)?.checked_mul(elem)? > data.len() {
        return None;
    }
    let contiguous = size
        .iter()
        .zip(stride)
        .rev()
        .try_fold(1usize, |want, (&s, &st)| {
            (s == 1 || st == want).then(|| want * s)
        })
        .is_some();
    if contiguous {
        return data
            .get(offset * elem..(offset + n) * elem)
            .map(<[u8]>::to_vec);
    }
    let mut out = Vec::with_capacity(n * elem);
    let mut idx = vec![0usize; size.len()];
    let mut pos = offset;
    for _ in 0..n {
        out.extend_from_slice(data.get(pos * elem..(pos + 1) * elem)?);
        // Odometer over the dims, last fastest; `pos` follows it through the strides.
        for d in (0..size.len()).rev() {
            idx[d] += 1;
            pos += stride[d];
            if idx[d] < size[d] {
                break;
            }
            pos -= stride[d] * size[d];
            idx[d] = 0;
        }
    }
    Some(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gathers_strided_views() {
        let data: Vec<u8> = (0u8..6).collect();
        // A transposed 2×3 view of a 3×2 row-major storage.
        assert_eq!(
            gather(&data, 1, 0, &[2, 3], &[1, 2]).unwrap(),
            [0, 2, 4, 1, 3, 5]
        );
        assert_eq!(gather(&data, 2, 1, &[2], &[1]).unwrap(), [2, 3, 4, 5]);
        assert_eq!(gather(&data, 1, 0, &[3], &[0]).unwrap(), [0, 0, 0]);
        assert!(gather(&data, 2, 2, &[2], &[1]).is_none());
        assert_eq!(gather(&data, 1, 5, &[], &[]).unwrap(), [5]);
    }
}
