//! Helpers for the network crates' golden tests.

/// max |a − b| over two tensors of the same shape, in f32 (panics on a shape mismatch or a
/// tensor error: a test helper).
pub fn max_abs(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "max_abs: shapes differ");
    let f = |t: &candle_core::Tensor| {
        t.to_dtype(candle_core::DType::F32)
            .unwrap_or_else(|e| panic!("max_abs: {e}"))
    };
    (f(a) - f(b))
        .and_then(|d| d.abs()?.flatten_all()?.max(0)?.to_scalar::<f32>())
        .unwrap_or_else(|e| panic!("max_abs: {e}"))
}
