//! Helpers for golden tests: locating `../shared` and reading `.npy` fixtures.
//!
//! A test that needs `../shared` fails when the folder is absent, unless the run opts out with
//! `XPOINT_SKIP_GOLDEN=1` (it then skips, printing why).

use std::path::{Path, PathBuf};

/// The workspace root (the folder holding the workspace `Cargo.toml`).
pub fn workspace_root() -> PathBuf {
    // This crate sits at `crates/xpoint-core`.
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .ancestors()
        .nth(2)
        .map(Path::to_path_buf)
        .unwrap_or_default()
}

/// The project's own small fixtures, `tests/fixtures/` at the workspace root.
pub fn project_fixtures() -> PathBuf {
    workspace_root().join("tests").join("fixtures")
}

/// The shared data folder (`XPOINT_SHARED`, else `../shared` beside the workspace). When it
/// is absent a golden test fails, unless the run opts out with `XPOINT_SKIP_GOLDEN=1`: then
/// this returns `None` with a printed reason and the test skips.
pub fn shared_dir(test: &str) -> Option<PathBuf> {
    let dir = std::env::var_os("XPOINT_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| workspace_root().join("..").join("shared"));
    if dir.join("fixtures").is_dir() {
        return Some(dir);
    }
    let skip = std::env::var("XPOINT_SKIP_GOLDEN").is_ok_and(|v| v == "1");
    assert!(
        skip,
        "{test}: shared data folder {} is missing; point XPOINT_SHARED at it, or set \
         XPOINT_SKIP_GOLDEN=1 to skip the golden tests",
        dir.display()
    );
    eprintln!(
        "skipping {test}: shared data folder {} not found (XPOINT_SKIP_GOLDEN=1)",
        dir.display()
    );
    None
}

/// A `.npy` array: its shape and its values converted to f64 (C order).
#[derive(Clone, Debug)]
pub struct NpyArray {
    /// The shape.
    pub shape: Vec<usize>,
    /// The values in C order.
    pub data: Vec<f64>,
}

/// Reads a `.npy` file of any numeric dtype (f32, f64, u8, u16, i32, i64) into f64.
pub fn read_npy(path: impl AsRef<Path>) -> NpyArray {
    let path = path.as_ref();
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let npy = npyz::NpyFile::new(&bytes[..]).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let shape: Vec<usize> = npy.shape().iter().map(|&d| d as usize).collect();
    let order = npy.order();
    assert!(
        matches!(order, npyz::Order::C),
        "{}: only C-order arrays are supported",
        path.display()
    );
    // npyz renders the dtype as a Python literal (`'<f4'`): strip quotes and byte order.
    let descr = npy.dtype().descr();
    let code = descr
        .trim_matches(|c| c == '\'' || c == '"')
        .trim_start_matches(['<', '|', '='])
        .to_string();
    let data: Vec<f64> = match code.as_str() {
        "f8" => npy.into_vec::<f64>(),
        "f4" => npy
            .into_vec::<f32>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "u1" => npy
            .into_vec::<u8>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "u2" => npy
            .into_vec::<u16>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "i4" => npy
            .into_vec::<i32>()
            .map(|v| v.into_iter().map(f64::from).collect()),
        "i8" => npy
            .into_vec::<i64>()
            .map(|v| v.into_iter().map(|x| x as f64).collect()),
        "b1" => npy
            .into_vec::<bool>()
            .map(|v| v.into_iter().map(|b| if b { 1.0 } else { 0.0 }).collect()),
        other => panic!("{}: unsupported dtype {other}", path.display()),
    }
    .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    NpyArray { shape, data }
}
