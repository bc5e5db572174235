//! The fuzz loop of one target inside one process: pick a corpus entry, mutate it, write it to
//! the scratch folder, run the target under `catch_unwind`, and save every input whose panic
//! comes from a new place. A watchdog ends the process when one input runs past the time
//! limit; the input is then still in the scratch folder for the supervisor to save.

use std::panic::{self, AssertUnwindSafe};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::mutate::Mutator;
use crate::{hex_hash, Target};

/// The exit status of a worker that the watchdog stopped.
pub const TIMEOUT_EXIT: i32 = 86;

/// The exit status of a worker that the watchdog stopped inside a [`native_call`].
pub const NATIVE_TIMEOUT_EXIT: i32 = 87;

/// Whether the input in flight is inside a [`native_call`].
static IN_NATIVE: AtomicBool = AtomicBool::new(false);

/// Runs `f`, a call into the target's C library, marked for the watchdog: a hang there is
/// reported like a segfault there ([`crate::Target::native`]).
pub fn native_call<T>(f: impl FnOnce() -> T) -> T {
    IN_NATIVE.store(true, Ordering::SeqCst);
    let out = f();
    IN_NATIVE.store(false, Ordering::SeqCst);
    out
}

/// The folder a target's input is written to, prepared by the target's `setup`.
#[derive(Debug)]
pub struct Scratch {
    dir: PathBuf,
    input: PathBuf,
    remove: bool,
}

impl Scratch {
    /// `dir`, created and set up for `target`; it is left in place when dropped.
    pub fn at(target: &Target, dir: PathBuf) -> std::io::Result<Scratch> {
        std::fs::create_dir_all(&dir)?;
        (target.setup)(&dir)?;
        Ok(Scratch {
            input: dir.join(target.file_name),
            dir,
            remove: false,
        })
    }

    /// A fresh folder under [`scratch_root`], removed when dropped.
    pub fn temporary(target: &Target) -> std::io::Result<Scratch> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let dir = scratch_root().join(format!(
            "xpoint-fuzz-{}-{}-{n}",
            std::process::id(),
            target.name
        ));
        let _ = std::fs::remove_dir_all(&dir);
        let mut s = Scratch::at(target, dir)?;
        s.remove = true;
        Ok(s)
    }

    /// Where the input is written.
    pub fn input(&self) -> &Path {
        &self.input
    }

    /// Writes `bytes` as the input and runs `target` on it: whether the reader accepted it
    /// (a panic propagates).
    pub fn run(&self, target: &Target, bytes: &[u8]) -> std::io::Result<bool> {
        std::fs::write(&self.input, bytes)?;
        Ok((target.run)(bytes, &self.input))
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if self.remove {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

/// Where scratch folders go: memory (`/dev/shm`) where there is one, since a disk turns the
/// rewrite of the input file before every run into a flush, else the temporary folder.
pub fn scratch_root() -> PathBuf {
    let shm = Path::new("/dev/shm");
    if shm.is_dir() && tempfile_ok(shm) {
        shm.to_path_buf()
    } else {
        std::env::temp_dir()
    }
}

/// Whether a file can be created in `dir`.
fn tempfile_ok(dir: &Path) -> bool {
    let probe = dir.join(format!("xpoint-fuzz-probe-{}", std::process::id()));
    let ok = std::fs::write(&probe, b"").is_ok();
    let _ = std::fs::remove_file(&probe);
    ok
}

/// How long and how one worker fuzzes.
#[derive(Clone, Debug)]
pub struct Options {
    /// Fuzzing time.
    pub duration: Duration,
    /// Seed of the mutator and of the choice of corpus entries.
    pub seed: u64,
    /// The largest input.
    pub max_len: usize,
    /// The time one input may take before it counts as a hang.
    pub timeout: Duration,
    /// Where crashing inputs are saved, under `<target>/<hash>`.
    pub artifacts: PathBuf,
    /// Run each corpus entry as it is before mutating (off for a worker restarted after a
    /// crash, which would only find the same seed again).
    pub corpus_pass: bool,
}

/// A finding: the saved input and what happened.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Crash {
    /// The saved input.
    pub file: PathBuf,
    /// The panic message with its location, or how the process ended.
    pub message: String,
    /// A segfault in the target's C library ([`Target::native`]).
    pub native: bool,
}

/// What a worker did.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    /// Inputs run.
    pub execs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Findings, one per panic location.
    pub crashes: Vec<Crash>,
}

/// The last panic's `(location, message)`, filled by the quiet hook.
static LAST_PANIC: Mutex<Option<(String, String)>> = Mutex::new(None);

fn take_panic() -> Option<(String, String)> {
    LAST_PANIC.lock().unwrap_or_else(|e| e.into_inner()).take()
}

/// Fuzzes `target` with inputs derived from `corpus` (each entry first run as it is, with
/// [`Options::corpus_pass`]). `report` sees the counts now and then and every new crash as it
/// is saved.
pub fn fuzz(
    target: &Target,
    scratch: &Scratch,
    corpus: &[Vec<u8>],
    opts: &Options,
    report: &mut dyn FnMut(&Summary, Option<&Crash>),
) -> std::io::Result<Summary> {
    let empty = [Vec::new()];
    let corpus = if corpus.is_empty() {
        &empty[..]
    } else {
        corpus
    };
    let clock = Instant::now();
    let busy_since = watchdog(opts.timeout, clock);
    let previous_hook = panic::take_hook();
    // Panics are expected by the thousand: record them instead of printing them.
    panic::set_hook(Box::new(|info| {
        let location = info
            .location()
            .map_or_else(|| "unknown".to_string(), |l| l.to_string());
        let message = info.to_string();
        *LAST_PANIC.lock().unwrap_or_else(|e| e.into_inner()) = Some((location, message));
    }));
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x5eed);
    let mut mutator = Mutator::new(opts.seed, opts.max_len);
    let mut summary = Summary::default();
    let mut seen = std::collections::BTreeSet::new();
    let mut last_report = Instant::now();
    let result = (|| {
        let plain = if opts.corpus_pass { corpus.len() } else { 0 };
        for i in 0.. {
            if clock.elapsed() >= opts.duration && i >= plain {
                break;
            }
            let input = match corpus.get(i).filter(|_| i < plain) {
                Some(entry) => entry[..entry.len().min(opts.max_len)].to_vec(),
                None => {
                    let a = &corpus[rng.random_range(0..corpus.len())];
                    let b = &corpus[rng.random_range(0..corpus.len())];
                    mutator.mutate(a, b, target.format)
                }
            };
            std::fs::write(scratch.input(), &input)?;
            // A panic inside a native call skips its reset.
            IN_NATIVE.store(false, Ordering::SeqCst);
            busy_since.store(clock.elapsed().as_millis() as u64 + 1, Ordering::SeqCst);
            take_panic();
            let outcome =
                panic::catch_unwind(AssertUnwindSafe(|| (target.run)(&input, scratch.input())));
            busy_since.store(0, Ordering::SeqCst);
            summary.execs += 1;
            summary.accepted += u64::from(matches!(outcome, Ok(true)));
            if outcome.is_err() {
                let (location, message) =
                    take_panic().unwrap_or_else(|| ("unknown".into(), "panic".into()));
                // One saved input per place that panics, or a hot bug buries the others.
                if seen.insert(location) {
                    let crash = save(&opts.artifacts, target.name, &input, message)?;
                    report(&summary, Some(&crash));
                    summary.crashes.push(crash);
                }
            }
            if last_report.elapsed() >= Duration::from_millis(500) {
                report(&summary, None);
                last_report = Instant::now();
            }
        }
        Ok(())
    })();
    busy_since.store(STOP, Ordering::SeqCst);
    panic::set_hook(previous_hook);
    result.map(|()| summary)
}

/// Saves `input` as `dir/<target>/<hash>` and describes it.
pub fn save(dir: &Path, target: &str, input: &[u8], message: String) -> std::io::Result<Crash> {
    let folder = dir.join(target);
    std::fs::create_dir_all(&folder)?;
    let file = folder.join(hex_hash(input));
    std::fs::write(&file, input)?;
    Ok(Crash {
        file,
        message,
        native: false,
    })
}

/// The watchdog's cell value that ends it.
const STOP: u64 = u64::MAX;

/// Starts the thread that ends the process when the input in flight (its start time in the
/// returned cell, in milliseconds since `clock` plus one; 0 when idle) runs past `timeout`.
fn watchdog(timeout: Duration, clock: Instant) -> Arc<AtomicU64> {
    let busy_since = Arc::new(AtomicU64::new(0));
    let cell = busy_since.clone();
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(50));
        let since = cell.load(Ordering::SeqCst);
        if since == STOP {
            return;
        }
        let now = clock.elapsed().as_millis() as u64 + 1;
        if since != 0 && now.saturating_sub(since) > timeout.as_millis() as u64 {
            eprintln!("timeout: one input ran for more than {timeout:?}");
            let native = IN_NATIVE.load(Ordering::SeqCst);
            std::process::exit(if native {
                NATIVE_TIMEOUT_EXIT
            } else {
                TIMEOUT_EXIT
            });
        }
    });
    busy_since
}
