//! Runs each target in a child process (this binary with `--worker`), so that a crash the
//! panic machinery cannot catch (a signal from C code such as libhdf5, a stack overflow, an
//! abort on a failed allocation) or a hang ends one worker, not the run. The input in flight
//! is then still in the worker's scratch folder, and is saved from there; the worker is
//! started again for what is left of the target's time.

use std::io::{BufRead, BufReader, Read};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use anyhow::Context;

use crate::engine::{self, Crash, NATIVE_TIMEOUT_EXIT, TIMEOUT_EXIT};
use crate::Target;

/// Workers started per target at most (the first and restarts after crashes).
const MAX_STARTS: usize = 4;

/// What to fuzz, for how long.
#[derive(Clone, Debug)]
pub struct Plan {
    /// The targets, fuzzed one after the other.
    pub targets: Vec<Target>,
    /// The whole run's time, split equally among the targets.
    pub total: Duration,
    /// The run's seed; each target and restart derives its own.
    pub seed: u64,
    /// The time one input may take.
    pub timeout: Duration,
    /// The largest input.
    pub max_len: usize,
    /// Where findings are saved, under `<target>/`.
    pub artifacts: PathBuf,
    /// This program (started with `--worker`).
    pub exe: PathBuf,
}

/// What happened to one target.
#[derive(Clone, Debug, Default)]
pub struct TargetReport {
    /// The target's name.
    pub name: &'static str,
    /// Inputs run (those of a worker that died count up to its last progress line).
    pub execs: u64,
    /// Inputs the reader accepted.
    pub accepted: u64,
    /// Time spent.
    pub elapsed: Duration,
    /// Findings.
    pub crashes: Vec<Crash>,
}

/// Fuzzes every target of `plan` in turn, printing one line per target to stderr.
pub fn run(plan: &Plan) -> anyhow::Result<Vec<TargetReport>> {
    let n = plan.targets.len().max(1) as u32;
    let share = plan.total / n;
    let mut reports = Vec::new();
    for target in &plan.targets {
        let start = Instant::now();
        let mut report = TargetReport {
            name: target.name,
            ..TargetReport::default()
        };
        for attempt in 0..MAX_STARTS {
            let left = share.saturating_sub(start.elapsed());
            if attempt > 0 && left.is_zero() {
                break;
            }
            // By name, so a target alone gets the stream it gets in a full run.
            let seed = plan.seed ^ crate::fnv1a(target.name.as_bytes()) ^ attempt as u64;
            let done = run_worker(plan, target, seed, left, attempt, &mut report)?;
            if done {
                break;
            }
        }
        report.elapsed = start.elapsed();
        let rate = report.execs as f64 / report.elapsed.as_secs_f64().max(1e-9);
        let native = report.crashes.iter().filter(|c| c.native).count();
        let native = match target.native {
            Some(lib) if native > 0 => format!(" ({native} in {lib})"),
            _ => String::new(),
        };
        let ok = 100.0 * report.accepted as f64 / report.execs.max(1) as f64;
        eprintln!(
            "{:<22} {:>9} execs {:>8.0}/s {:>5.1}% accepted {:>3} crashes{native}",
            target.name,
            report.execs,
            rate,
            ok,
            report.crashes.len()
        );
        reports.push(report);
    }
    Ok(reports)
}

/// One worker for `left`; true when it finished normally.
fn run_worker(
    plan: &Plan,
    target: &Target,
    seed: u64,
    left: Duration,
    attempt: usize,
    report: &mut TargetReport,
) -> anyhow::Result<bool> {
    let scratch = engine::scratch_root().join(format!(
        "xpoint-fuzz-{}-{}-{attempt}",
        std::process::id(),
        target.name
    ));
    let _ = std::fs::remove_dir_all(&scratch);
    let mut child = Command::new(&plan.exe)
        .args(["--worker", target.name, "--seed", &seed.to_string()])
        .args(["--seconds", &left.as_secs_f64().to_string()])
        .args(["--timeout", &plan.timeout.as_secs_f64().to_string()])
        .args(["--max-len", &plan.max_len.to_string()])
        .arg("--scratch")
        .arg(&scratch)
        .arg("--artifacts")
        .arg(&plan.artifacts)
        .args((attempt > 0).then_some("--restarted"))
        // OpenBLAS threads spin while they wait; one worker is one thread.
        .env("OPENBLAS_NUM_THREADS", "1")
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .with_context(|| format!("cannot start {}", plan.exe.display()))?;
    let lines = child.stdout.take().map(|out| {
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                let _ = tx.send(line);
            }
        });
        rx
    });
    // Only the end of stderr is kept: what a dying process says last.
    let tail = child.stderr.take().map(|mut err| {
        std::thread::spawn(move || {
            let mut all = Vec::new();
            let _ = err.read_to_end(&mut all);
            let from = all.len().saturating_sub(2000);
            String::from_utf8_lossy(&all[from..]).trim().to_string()
        })
    });
    // The worker's watchdog should end a hang; this is the backstop.
    let kill_at = Instant::now() + left + plan.timeout + Duration::from_secs(10);
    let (mut execs, mut accepted) = (0, 0);
    let mut killed = false;
    if let Some(rx) = lines {
        loop {
            match rx.recv_timeout(Duration::from_millis(100)) {
                Ok(line) => {
                    if let Some(crash) = parse_line(&line, &mut execs, &mut accepted) {
                        report.crashes.push(crash);
                    }
                }
                Err(mpsc::RecvTimeoutError::Timeout) => {
                    if !killed && Instant::now() > kill_at {
                        let _ = child.kill();
                        killed = true;
                    }
                }
                Err(mpsc::RecvTimeoutError::Disconnected) => break,
            }
        }
    }
    let status = child.wait()?;
    let tail = tail.and_then(|t| t.join().ok()).unwrap_or_default();
    report.execs += execs;
    report.accepted += accepted;
    let native_hang = status.code() == Some(NATIVE_TIMEOUT_EXIT);
    let native = target.native.filter(|_| native_hang || segfault(&status));
    let finding = if status.success() {
        None
    } else if killed || native_hang || status.code() == Some(TIMEOUT_EXIT) {
        let place = native.map_or(String::new(), |lib| format!(" inside {lib}"));
        Some(format!(
            "timeout: one input ran for more than {:?}{place}",
            plan.timeout
        ))
    } else {
        let last: Vec<&str> = tail.lines().rev().take(6).collect();
        let last: Vec<&str> = last.into_iter().rev().collect();
        let place = native.map_or(String::new(), |lib| format!(" (in {lib})"));
        Some(format!(
            "worker ended with {status}{place}\n{}",
            last.join("\n")
        ))
    };
    let input = scratch.join(target.file_name);
    if let Some(message) = &finding {
        let mut crash = match std::fs::read(&input) {
            Ok(bytes) => engine::save(&plan.artifacts, target.name, &bytes, message.clone())?,
            // It failed before its first input: nothing to save, but still a failure.
            Err(_) => Crash {
                file: PathBuf::new(),
                message: message.clone(),
                native: false,
            },
        };
        crash.native = native.is_some();
        report.crashes.push(crash);
    }
    let _ = std::fs::remove_dir_all(&scratch);
    Ok(finding.is_none())
}

/// Whether the process ended by an invalid memory access (SIGSEGV or SIGBUS).
#[cfg(unix)]
fn segfault(status: &std::process::ExitStatus) -> bool {
    use std::os::unix::process::ExitStatusExt;
    matches!(status.signal(), Some(7 | 11))
}

#[cfg(not(unix))]
fn segfault(_: &std::process::ExitStatus) -> bool {
    false
}

/// A worker's progress line: `{"execs": N, "accepted": M}`, with
/// `"crash": {"file", "message"}` for a new finding.
fn parse_line(line: &str, execs: &mut u64, accepted: &mut u64) -> Option<Crash> {
    let v: serde_json::Value = serde_json::from_str(line).ok()?;
    let count = |key| v.get(key).and_then(serde_json::Value::as_u64);
    if let (Some(n), Some(a)) = (count("execs"), count("accepted")) {
        (*execs, *accepted) = (n, a);
    }
    let c = v.get("crash")?;
    Some(Crash {
        file: PathBuf::from(c.get("file")?.as_str()?),
        message: c.get("message")?.as_str()?.to_string(),
        native: false,
    })
}

/// The progress line for [`parse_line`].
pub fn progress_line(summary: &engine::Summary, crash: Option<&Crash>) -> String {
    let mut v = serde_json::json!({ "execs": summary.execs, "accepted": summary.accepted });
    if let Some(c) = crash {
        v["crash"] = serde_json::json!({
            "file": c.file.display().to_string(),
            "message": c.message,
        });
    }
    v.to_string()
}

/// The findings' files relative to `base` where they are under it, for short reports.
pub fn shown(path: &Path, base: &Path) -> String {
    path.strip_prefix(base)
        .unwrap_or(path)
        .display()
        .to_string()
}
