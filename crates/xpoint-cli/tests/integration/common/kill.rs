//! Kill-and-resume harness: runs `xpoint` and kills it with SIGKILL at seeded moments, and
//! compares output folders file by file.

use std::collections::{BTreeMap, BTreeSet};
use std::os::unix::process::ExitStatusExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// SplitMix64: a seeded stream of uniform numbers (no dependency needed for a test's moments).
pub struct SplitMix(u64);

impl SplitMix {
    /// The stream of `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix(seed)
    }

    /// Uniform in `[0, 1)`.
    pub fn unit(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// Runs `xpoint args` to completion, asserting success; returns its wall time.
pub fn run_ok(args: &[String]) -> Duration {
    let t0 = Instant::now();
    let o = Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args(args)
        .output()
        .expect("run xpoint");
    assert!(
        o.status.success(),
        "xpoint {args:?} failed: {}",
        super::text(&o)
    );
    t0.elapsed()
}

/// How a run that was to be killed ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Ending {
    /// Killed with SIGKILL while it ran.
    Killed,
    /// Exited on its own after this long, before the kill was due.
    Finished(Duration),
}

/// Starts `xpoint args` and kills it with SIGKILL once `delay` has passed, unless it exits
/// first.
pub fn run_killed(args: &[String], delay: Duration) -> Ending {
    let mut child = Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("start xpoint");
    let t0 = Instant::now();
    while t0.elapsed() < delay {
        if child.try_wait().expect("poll xpoint").is_some() {
            return Ending::Finished(t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(5).min(delay.saturating_sub(t0.elapsed())));
    }
    // `kill` sends SIGKILL on Unix. A run that ended just before it shows a normal exit.
    child.kill().expect("kill xpoint");
    let status = child.wait().expect("reap xpoint");
    if status.signal() == Some(SIGKILL) {
        Ending::Killed
    } else {
        Ending::Finished(t0.elapsed())
    }
}

const SIGKILL: i32 = 9;

/// What one kill-and-resume trial saw.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Trial {
    /// Killed; `true` when after the job's first durable output (a pair written, a
    /// checkpoint), `false` before it.
    Landed(bool),
    /// The job ended after this long, before the moment: nothing was killed.
    Finished(Duration),
}

/// Kills a job at seeded moments within `span` (its uninterrupted wall time) until at least
/// `min` kills landed while it ran, at least one of them early and one late. `trial(delay)`
/// starts the job afresh, kills it at `delay`, resumes it to the end and checks the result.
/// The first `min` moments fall in `min` equal slices of [5 %, 95 %] of the span; a job that
/// ends before its moment sets the span to its run time (the reference run was slowed by
/// other work) and the slice is drawn again, and missing early or late landings get extra
/// moments aimed at them. Returns the moments and where they landed.
pub fn kill_at_seeded_moments(
    what: &str,
    seed: u64,
    span: Duration,
    min: usize,
    mut trial: impl FnMut(Duration) -> Trial,
) -> Vec<(Duration, bool)> {
    let mut rng = SplitMix::new(seed);
    let mut span = span;
    let mut landed: Vec<(Duration, bool)> = Vec::new();
    let mut aim_early = 0.1;
    for attempt in 0.. {
        let early = landed.iter().filter(|l| !l.1).count();
        let late = landed.len() - early;
        if landed.len() >= min && early > 0 && late > 0 {
            break;
        }
        assert!(
            attempt < min + 8,
            "{what}: kills did not land both before and after the first output: {landed:?}"
        );
        let r = rng.unit();
        let fraction = if landed.len() < min {
            0.05 + 0.9 * (landed.len() as f64 + r) / min as f64
        } else if early == 0 {
            aim_early *= 0.5;
            aim_early * (0.5 + r)
        } else {
            0.7 + 0.25 * r
        };
        let delay = span.mul_f64(fraction);
        match trial(delay) {
            Trial::Landed(late) => {
                let at = if late { "late" } else { "early" };
                eprintln!("{what}: killed at {delay:?} of {span:?} ({at})");
                landed.push((delay, late));
            }
            Trial::Finished(took) => {
                eprintln!("{what}: finished in {took:?}, before {delay:?}");
                span = span.min(took);
            }
        }
    }
    landed
}

/// Every folder and every file under `dir`, by path relative to it.
pub fn tree(dir: &Path) -> (BTreeSet<PathBuf>, BTreeMap<PathBuf, PathBuf>) {
    fn walk(root: &Path, dir: &Path, out: &mut (BTreeSet<PathBuf>, BTreeMap<PathBuf, PathBuf>)) {
        for e in std::fs::read_dir(dir).unwrap() {
            let p = e.unwrap().path();
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            if p.is_dir() {
                out.0.insert(rel);
                walk(root, &p, out);
            } else {
                out.1.insert(rel, p);
            }
        }
    }
    let mut out = Default::default();
    if dir.is_dir() {
        walk(dir, dir, &mut out);
    }
    out
}

/// Asserts that `got` holds exactly the folders and files of `want`, none of them temporary,
/// each file equal to its counterpart once passed through `normalise(relative path, bytes)`
/// (which drops what may legitimately differ, such as timings).
pub fn assert_same_outputs(want: &Path, got: &Path, normalise: &dyn Fn(&Path, Vec<u8>) -> Vec<u8>) {
    let ((da, a), (db, b)) = (tree(want), tree(got));
    for rel in db.iter().chain(b.keys()) {
        let name = rel.to_string_lossy();
        assert!(
            !name.ends_with(".tmp") && !name.contains(".tmp-") && !name.contains(".tmp/"),
            "temporary file left: {name}"
        );
    }
    assert_eq!(
        da, db,
        "the resumed run's folders differ from the uninterrupted run's"
    );
    let (ka, kb): (Vec<_>, Vec<_>) = (a.keys().collect(), b.keys().collect());
    assert_eq!(
        ka, kb,
        "the resumed run's files differ from the uninterrupted run's"
    );
    for (rel, pa) in &a {
        let x = normalise(rel, std::fs::read(pa).unwrap());
        let y = normalise(rel, std::fs::read(&b[rel]).unwrap());
        if x != y {
            match (std::str::from_utf8(&x), std::str::from_utf8(&y)) {
                (Ok(x), Ok(y)) => assert_eq!(x, y, "{} differs", rel.display()),
                _ => panic!(
                    "{} differs ({} and {} bytes)",
                    rel.display(),
                    x.len(),
                    y.len()
                ),
            }
        }
    }
}

/// JSON (or JSON lines, one value a line) with every field named in `drop` removed at any
/// depth, re-encoded.
pub fn json_without(bytes: &[u8], drop: &[&str]) -> Vec<u8> {
    fn strip(v: &mut serde_json::Value, drop: &[&str]) {
        match v {
            serde_json::Value::Object(m) => {
                m.retain(|k, _| !drop.contains(&k.as_str()));
                m.values_mut().for_each(|v| strip(v, drop));
            }
            serde_json::Value::Array(a) => a.iter_mut().for_each(|v| strip(v, drop)),
            _ => {}
        }
    }
    let text = std::str::from_utf8(bytes).expect("UTF-8 JSON");
    let values: Vec<serde_json::Value> = match serde_json::from_str(text) {
        Ok(v) => vec![v],
        Err(_) => text
            .lines()
            .map(|l| serde_json::from_str(l).expect("a JSON line"))
            .collect(),
    };
    values
        .into_iter()
        .map(|mut v| {
            strip(&mut v, drop);
            v.to_string() + "\n"
        })
        .collect::<String>()
        .into_bytes()
}

/// The lines of a text file, sorted.
pub fn sorted_lines(bytes: &[u8]) -> Vec<u8> {
    let text = String::from_utf8_lossy(bytes);
    let mut lines: Vec<&str> = text.lines().collect();
    lines.sort_unstable();
    lines.join("\n").into_bytes()
}
