//! `xpoint-fuzz [--seconds TOTAL] [--seed N] [--target NAME]... [--list]`: fuzzes xpoint's
//! file readers for a bounded time on the seed corpus; exits with 1 when anything crashed.

use std::path::PathBuf;
use std::process::ExitCode;
use std::time::Duration;

use anyhow::{bail, Context};
use clap::Parser;
use xpoint_fuzz::engine::{self, Scratch};
use xpoint_fuzz::mutate::DEFAULT_MAX_LEN;
use xpoint_fuzz::supervise::{self, progress_line, Plan};
use xpoint_fuzz::{crate_dir, inputs_in, Target};

/// Fuzzes xpoint's file readers (images, configs, checkpoints, labels, test sets,
/// benchmarks) for a bounded time, starting from the checked-in seed corpus.
#[derive(Debug, Parser)]
#[command(name = "xpoint-fuzz")]
struct Args {
    /// Total time in seconds, split equally among the targets.
    #[arg(long, default_value_t = 60.0)]
    seconds: f64,
    /// Seed of the mutations (default: from the clock; printed, so a run can be repeated).
    #[arg(long)]
    seed: Option<u64>,
    /// Fuzz only these targets (repeatable; default: all).
    #[arg(long = "target", value_name = "NAME")]
    targets: Vec<String>,
    /// List the targets and exit.
    #[arg(long)]
    list: bool,
    /// Seconds one input may take before it counts as a hang.
    #[arg(long, default_value_t = 10.0)]
    timeout: f64,
    /// The largest input in bytes.
    #[arg(long, default_value_t = DEFAULT_MAX_LEN)]
    max_len: usize,
    /// Run this file through the one `--target`, panics uncaught (to debug a finding).
    #[arg(long, value_name = "FILE")]
    replay: Option<PathBuf>,
    /// Where findings are saved (default: the crate's `artifacts/`).
    #[arg(long)]
    artifacts: Option<PathBuf>,
    /// Fail on segfaults in a target's C library too (libhdf5); they are reported either way.
    #[arg(long)]
    strict: bool,
    /// Internal: run one target's fuzz loop in this process.
    #[arg(long, hide = true)]
    worker: Option<String>,
    /// Internal: the worker's scratch folder.
    #[arg(long, hide = true)]
    scratch: Option<PathBuf>,
    /// Internal: a restarted worker, which skips the plain run of the corpus.
    #[arg(long, hide = true)]
    restarted: bool,
}

fn main() -> anyhow::Result<ExitCode> {
    let args = Args::parse();
    let root = crate_dir();
    let artifacts = args.artifacts.clone().unwrap_or(root.join("artifacts"));
    if args.list {
        for t in xpoint_fuzz::targets() {
            println!("{:<22} {}", t.name, t.about);
        }
        return Ok(ExitCode::SUCCESS);
    }
    let targets = selected(&args.targets)?;
    let seconds = |s: f64, what: &str| {
        Duration::try_from_secs_f64(s).with_context(|| format!("--{what} {s}: not a duration"))
    };
    let timeout = seconds(args.timeout, "timeout")?;
    if let Some(file) = &args.replay {
        let [target] = targets.as_slice() else {
            bail!("--replay needs exactly one --target");
        };
        let bytes = std::fs::read(file).with_context(|| file.display().to_string())?;
        let accepted = Scratch::temporary(target)?.run(target, &bytes)?;
        let answer = if accepted { "accepted" } else { "refused" };
        eprintln!("{}: no panic ({answer})", file.display());
        return Ok(ExitCode::SUCCESS);
    }
    if let Some(name) = &args.worker {
        let target = xpoint_fuzz::target(name).with_context(|| format!("no target {name}"))?;
        let scratch = args.scratch.clone().context("--worker needs --scratch")?;
        let opts = engine::Options {
            duration: seconds(args.seconds, "seconds")?,
            seed: args.seed.unwrap_or(0),
            max_len: args.max_len,
            timeout,
            artifacts,
            corpus_pass: !args.restarted,
        };
        worker(&target, scratch, &opts, &root)?;
        return Ok(ExitCode::SUCCESS);
    }
    let seed = args.seed.unwrap_or_else(clock_seed);
    eprintln!(
        "xpoint-fuzz: {} targets, {} s, seed {seed}",
        targets.len(),
        args.seconds
    );
    let plan = Plan {
        targets,
        total: seconds(args.seconds, "seconds")?,
        seed,
        timeout,
        max_len: args.max_len,
        artifacts,
        exe: std::env::current_exe().context("cannot find this program")?,
    };
    let reports = supervise::run(&plan)?;
    let crashes: Vec<_> = reports
        .iter()
        .flat_map(|r| r.crashes.iter().map(move |c| (r.name, c)))
        .collect();
    if crashes.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    eprintln!("\n{} crash(es), seed {seed}:", crashes.len());
    for (name, c) in &crashes {
        eprintln!("\n{name}: {}", supervise::shown(&c.file, &root));
        eprintln!("  {}", c.message.replace('\n', "\n  "));
    }
    eprintln!(
        "\nreplay one with `cargo run -p xpoint-fuzz -- --target NAME --replay FILE`; once \
         fixed, move it to crates/xpoint-fuzz/regressions/NAME/ (see docs/fuzzing.md)"
    );
    if !args.strict && crashes.iter().all(|(_, c)| c.native) {
        eprintln!(
            "only segfaults or hangs inside a C library (see crates/xpoint-fuzz/known/): not a failure \
             without --strict"
        );
        return Ok(ExitCode::SUCCESS);
    }
    Ok(ExitCode::FAILURE)
}

/// The targets named, or all.
fn selected(names: &[String]) -> anyhow::Result<Vec<Target>> {
    if names.is_empty() {
        return Ok(xpoint_fuzz::targets());
    }
    names
        .iter()
        .map(|n| {
            xpoint_fuzz::target(n).with_context(|| {
                let all: Vec<_> = xpoint_fuzz::targets().iter().map(|t| t.name).collect();
                format!("no target {n}; targets: {}", all.join(", "))
            })
        })
        .collect()
}

/// One target's loop, reporting progress and findings as JSON lines on stdout.
fn worker(
    target: &Target,
    scratch: PathBuf,
    opts: &engine::Options,
    root: &std::path::Path,
) -> anyhow::Result<()> {
    let scratch = Scratch::at(target, scratch)?;
    let mut corpus = Vec::new();
    for dir in ["corpus", "regressions"] {
        corpus.extend(
            inputs_in(&root.join(dir), target.name)?
                .into_iter()
                .map(|(_, b)| b),
        );
    }
    // One thread: the readers' parallel loops then run inline. Handing tiny images to other
    // threads cost more than the work, and a lot more on a loaded machine.
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
    let summary = pool.install(|| {
        engine::fuzz(target, &scratch, &corpus, opts, &mut |s, crash| {
            println!("{}", progress_line(s, crash));
        })
    })?;
    println!("{}", progress_line(&summary, None));
    Ok(())
}

fn clock_seed() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map_or(0, |d| d.as_nanos() as u64)
}
