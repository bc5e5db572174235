//! Small helpers shared by the custom ops: contiguous f32 views of CPU storage.

use candle_core::{CpuStorage, Layout, Tensor};

/// The contiguous f32 slice that `layout` describes inside `storage` (the view a custom op's
/// CPU kernel reads its inputs through).
pub fn f32_slice<'a>(
    storage: &'a CpuStorage,
    layout: &Layout,
    op: &'static str,
) -> candle_core::Result<&'a [f32]> {
    let data = storage.as_slice::<f32>()?;
    match layout.contiguous_offsets() {
        Some((start, end)) => Ok(&data[start..end]),
        None => Err(candle_core::Error::Msg(format!(
            "{op}: expected a contiguous input"
        ))),
    }
}

/// Copies a tensor into a flat f32 vector (any device, any layout).
pub fn to_f32_vec(t: &Tensor) -> candle_core::Result<Vec<f32>> {
    t.to_dtype(candle_core::DType::F32)?
        .flatten_all()?
        .to_vec1::<f32>()
}

/// Whether `t` is f32 on the CPU, where the custom ops have their kernels.
pub fn is_cpu_f32(t: &Tensor) -> bool {
    t.dtype() == candle_core::DType::F32 && t.device().is_cpu()
}

/// Errors unless `t` is f32 on the CPU (the custom ops' only kernel).
pub fn ensure_cpu_f32(t: &Tensor, op: &str) -> crate::Result<()> {
    if t.dtype() != candle_core::DType::F32 || !t.device().is_cpu() {
        return Err(crate::Error::msg(format!(
            "{op}: needs an f32 tensor on the CPU, got {:?} on {:?}",
            t.dtype(),
            t.device().location()
        )));
    }
    Ok(())
}

/// Splits `dims` into (planes, height, width) for ops over the last two dimensions.
pub fn planes_hw(dims: &[usize], op: &str) -> crate::Result<(usize, usize, usize)> {
    if dims.len() < 2 {
        return Err(crate::Error::SizeMismatch {
            what: format!("{op}: needs at least 2 dimensions, got {dims:?}"),
        });
    }
    let h = dims[dims.len() - 2];
    let w = dims[dims.len() - 1];
    let planes = dims[..dims.len() - 2].iter().product();
    Ok((planes, h, w))
}

/// Runs `f` on the contiguous f32 CPU data of `t` (no copy; errors on other devices, dtypes or
/// non-contiguous layouts).
pub fn with_f32<R>(
    t: &Tensor,
    op: &'static str,
    f: impl FnOnce(&[f32]) -> R,
) -> candle_core::Result<R> {
    let (storage, layout) = t.storage_and_layout();
    match &*storage {
        candle_core::Storage::Cpu(cpu) => Ok(f(f32_slice(cpu, layout, op)?)),
        _ => Err(candle_core::Error::Msg(format!(
            "{op}: expected a CPU tensor"
        ))),
    }
}
