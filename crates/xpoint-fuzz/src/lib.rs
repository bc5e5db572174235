//! A fuzzing harness for the files xpoint reads: images, experiment configs, `.pth` and
//! safetensors checkpoints, label files (JSON lines and HDF5), test sets and benchmark lists.
//!
//! It runs on the stable toolchain in the ordinary dev profile (no sanitizer build of the
//! dependencies): each [`Target`] feeds a mutated file to the entry point the `xpoint` binary
//! reads it with, and only a panic, a signal (a crash in C code such as libhdf5), or an input
//! that runs past the time limit counts as a finding; an `Err` is the expected answer to a bad
//! file. See `docs/fuzzing.md` for running it and for turning a finding into a regression test.

pub mod engine;
pub mod mutate;
pub mod supervise;
pub mod targets;

use std::path::{Path, PathBuf};

// Linked for their registrations, so that configs can name every built-in component.
use xpoint_detectors as _;
use xpoint_encoders as _;
use xpoint_matchers as _;

/// How a target's inputs are mutated beyond plain bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Format {
    /// Bytes only.
    Binary,
    /// Image files: PNG chunk checksums are repaired after most mutations, so the decoders see
    /// more than checksum errors.
    Image,
    /// YAML or JSON text: numbers, values, lines and keys are mutated as well as bytes.
    Text,
    /// A zip archive (`torch.save`): members are mutated and the archive rebuilt with valid
    /// checksums.
    Zip,
    /// A safetensors file: the JSON header is mutated as text and its length prefix updated.
    Safetensors,
}

/// One fuzz target: a file format and the entry point that reads it.
#[derive(Clone, Copy, Debug)]
pub struct Target {
    /// The name on the command line and of the corpus, regression and artifact folders.
    pub name: &'static str,
    /// What is fuzzed, for `--list`.
    pub about: &'static str,
    /// The input's file name in the scratch folder (entry points read paths, and some pick
    /// the format by extension).
    pub file_name: &'static str,
    /// How inputs are mutated.
    pub format: Format,
    /// The C library the entry point reads through, if any. A segfault, or a hang inside an
    /// [`engine::native_call`], is reported apart and fails the run only with `--strict`:
    /// libhdf5 1.10 reads out of bounds, or loops allocating, on some corrupt files in ways no
    /// check before the call can prevent (see `known/`).
    pub native: Option<&'static str>,
    /// Writes the files the input refers to into the scratch folder (the benchmark's images).
    pub setup: fn(&Path) -> std::io::Result<()>,
    /// Reads the file at the path (which holds the bytes), and tells whether the reader
    /// accepted it (how deep the inputs get). It returns on every input, whatever the reader
    /// answered; a panic is a finding.
    pub run: fn(&[u8], &Path) -> bool,
}

/// Every target of this build, in the order they are fuzzed.
pub fn targets() -> Vec<Target> {
    targets::all()
}

/// The target called `name`.
pub fn target(name: &str) -> Option<Target> {
    targets().into_iter().find(|t| t.name == name)
}

/// The crate's folder: `corpus/`, `regressions/` and `artifacts/` are under it.
pub fn crate_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The inputs kept in `dir/<target>/` (for example the seed corpus or the regressions),
/// sorted by file name; a missing folder is empty. Dot files (notes) are left out.
pub fn inputs_in(dir: &Path, target: &str) -> std::io::Result<Vec<(PathBuf, Vec<u8>)>> {
    let dir = dir.join(target);
    if !dir.is_dir() {
        return Ok(Vec::new());
    }
    let mut paths: Vec<PathBuf> = std::fs::read_dir(&dir)?
        .map(|e| e.map(|e| e.path()))
        .collect::<std::io::Result<_>>()?;
    paths.retain(|p| {
        p.is_file()
            && !p
                .file_name()
                .is_some_and(|n| n.to_string_lossy().starts_with('.'))
    });
    paths.sort();
    paths
        .into_iter()
        .map(|p| std::fs::read(&p).map(|b| (p, b)))
        .collect()
}

/// FNV-1a of the bytes: stable across runs and builds, unlike std's hasher.
pub fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325_u64, |h, &b| {
        (h ^ u64::from(b)).wrapping_mul(0x0100_0000_01b3)
    })
}

/// [`fnv1a`] as 16 hex digits: the name of a saved input.
pub fn hex_hash(bytes: &[u8]) -> String {
    format!("{:016x}", fnv1a(bytes))
}
