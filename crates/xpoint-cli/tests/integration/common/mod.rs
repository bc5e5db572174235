//! Helpers shared by the binary's end-to-end tests.

#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

#[cfg(unix)]
pub mod kill;
pub mod pairs;

/// Runs `xpoint` with `args`.
pub fn xpoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args(args)
        .output()
        .expect("run xpoint")
}

/// The repository root.
pub fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// stdout then stderr.
pub fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// A path as an argument.
pub fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// The run failed with a clear error: its output names each of `names` and shows no panic.
pub fn assert_clear_failure(o: &Output, names: &[&str]) {
    let t = text(o);
    assert!(!o.status.success(), "{t}");
    for name in names {
        assert!(t.contains(name), "no {name:?} in: {t}");
    }
    assert!(!t.contains("panicked"), "{t}");
}
