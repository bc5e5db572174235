//! Parallel copies for the row kernels: a large `to_vec` or `concat` runs on the calling thread
//! alone, and inside a custom op that leaves rayon's other workers idle for its whole length
//! (in a SwinV2-T training step, the blocks' saved intermediates and packed gradients).

use std::mem::MaybeUninit;

use rayon::prelude::*;

/// Values per task: large enough to amortise the scheduling, small enough to balance.
const CHUNK: usize = 1 << 16;

/// Copies `src` into `dst` (of one length) chunk by chunk in parallel, each chunk handed to `f`
/// with its index once written.
fn copy_map_into(
    dst: &mut [MaybeUninit<f32>],
    src: &[f32],
    chunk: usize,
    f: &(impl Fn(usize, &mut [f32]) + Sync),
) {
    dst.par_chunks_mut(chunk.max(1))
        .zip(src.par_chunks(chunk.max(1)))
        .enumerate()
        .for_each(|(i, (d, s))| f(i, write_chunk(d, s)));
}

/// Copies `s` into `d` (of one length) and returns it, now initialised.
fn write_chunk<'a>(d: &'a mut [MaybeUninit<f32>], s: &[f32]) -> &'a mut [f32] {
    d.iter_mut().zip(s).for_each(|(d, &s)| {
        d.write(s);
    });
    // SAFETY: every element of `d` was written above (the zip covers all of it, both slices
    // having one length), and `MaybeUninit<f32>` has `f32`'s layout.
    unsafe { &mut *(d as *mut [MaybeUninit<f32>] as *mut [f32]) }
}

/// `src.to_vec()`, the copy spread over rayon's workers.
pub fn par_copy(src: &[f32]) -> Vec<f32> {
    par_copy_map(src, CHUNK, |_, _| {})
}

/// A copy of `src` transformed by `f`, in parallel over chunks of `chunk` values (the last may
/// be shorter; `chunk` 0 counts as 1): each task copies its chunk and hands it to `f` with the
/// chunk's index while it is still in cache, so a copy followed by an in-place op costs one
/// pass over memory instead of two.
pub fn par_copy_map(src: &[f32], chunk: usize, f: impl Fn(usize, &mut [f32]) + Sync) -> Vec<f32> {
    let mut out = Vec::with_capacity(src.len());
    copy_map_into(&mut out.spare_capacity_mut()[..src.len()], src, chunk, &f);
    // SAFETY: the tasks above wrote all `src.len()` values.
    unsafe { out.set_len(src.len()) };
    out
}

/// `parts.concat()`, the copy spread over rayon's workers.
pub fn par_concat<P: AsRef<[f32]> + Sync>(parts: &[P]) -> Vec<f32> {
    let total: usize = parts.iter().map(|p| p.as_ref().len()).sum();
    if total < CHUNK {
        return parts
            .iter()
            .flat_map(|p| p.as_ref().iter().copied())
            .collect();
    }
    let mut out = Vec::with_capacity(total);
    let mut rest = &mut out.spare_capacity_mut()[..total];
    for p in parts {
        let (head, tail) = rest.split_at_mut(p.as_ref().len());
        copy_map_into(head, p.as_ref(), CHUNK, &|_, _| {});
        rest = tail;
    }
    // SAFETY: the loop above wrote all `total` values (the parts' lengths sum to it).
    unsafe { out.set_len(total) };
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn copies_and_concatenations_match_the_serial_ones() {
        let a: Vec<f32> = (0..3 * CHUNK + 17).map(|i| i as f32 * 0.5).collect();
        let b: Vec<f32> = (0..CHUNK / 3).map(|i| -(i as f32)).collect();
        let empty: Vec<f32> = Vec::new();
        assert_eq!(par_copy(&a), a);
        assert_eq!(par_copy(&b), b);
        assert_eq!(par_copy(&empty), empty);
        let parts = [a.clone(), empty.clone(), b.clone(), a.clone()];
        assert_eq!(par_concat(&parts), parts.concat());
        assert_eq!(par_concat(&[&b[..10], &b[10..]]), b);
        let doubled = par_copy_map(&a, 1000, |i, c| {
            c.iter_mut().for_each(|v| *v = 2.0 * *v + i as f32)
        });
        let want: Vec<f32> = a
            .iter()
            .enumerate()
            .map(|(j, v)| 2.0 * v + (j / 1000) as f32)
            .collect();
        assert_eq!(doubled, want);
        assert!(par_copy_map(&empty, 0, |_, _| unreachable!()).is_empty());
    }
}
