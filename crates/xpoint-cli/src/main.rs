//! `xpoint`: multispectral image registration from the command line.

mod commands;
mod plugins;

use std::process::ExitCode;

use clap::{Parser, Subcommand};

/// Multispectral image registration: keypoints, matching across the spectral gap, and the
/// homography that aligns two images.
#[derive(Debug, Parser)]
#[command(name = "xpoint", version, about, long_about = None, propagate_version = true)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// List every registered component, grouped by kind.
    List(commands::list::Args),
    /// Check a config file: exit 0 when valid, otherwise print the error and exit 1.
    ValidateConfig(commands::validate::Args),
    /// Detect keypoints and descriptors in one image and write them as JSON.
    Detect(commands::detect::Args),
    /// Register image A onto image B: homography, matches and overlays.
    Register(commands::register::Args),
    /// Pseudo labels for aligned pairs by homographic adaptation (resumable JSON lines).
    Label(commands::label::Args),
    /// Draw one pair's labels on both images side by side (PNG).
    ShowLabels(commands::show_labels::Args),
    /// Train the config's model on aligned pairs and their labels (checkpoints, resumable).
    Train(commands::train::Args),
    /// Convert a reference checkpoint (.pth or .safetensors) to safetensors under our key names.
    Convert(commands::convert::Args),
    /// Draw a fixed test set of cropped, warped pairs from aligned pairs (JSON).
    MakeTestSet(commands::make_test_set::Args),
    /// Whole-image registration pairs, one image of each warped by a seeded homography.
    MakeBenchmark(commands::make_benchmark::Args),
    /// Score a pipeline on a test set (the paper's metrics) or a benchmark (resumable).
    Eval(commands::eval::Args),
    /// Every row of an ablation table: labels, training and evaluation, then the table.
    Ablate(commands::ablate::Args),
}

fn main() -> ExitCode {
    // Before any thread starts (see the function's docs).
    xpoint_kernels::threads::elementwise_ops_on_caller();
    let cli = Cli::parse();
    let result = match cli.command {
        Command::List(a) => commands::list::run(a),
        Command::ValidateConfig(a) => commands::validate::run(a),
        Command::Detect(a) => commands::detect::run(a),
        Command::Register(a) => commands::register::run(a),
        Command::Label(a) => commands::label::run(a),
        Command::ShowLabels(a) => commands::show_labels::run(a),
        Command::Train(a) => commands::train::run(a),
        Command::Convert(a) => commands::convert::run(a),
        Command::MakeTestSet(a) => commands::make_test_set::run(a),
        Command::MakeBenchmark(a) => commands::make_benchmark::run(a),
        Command::Eval(a) => commands::eval::run(a),
        Command::Ablate(a) => commands::ablate::run(a),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {}", error_chain(&e));
            ExitCode::FAILURE
        }
    }
}

/// The error and its causes, leaving out a cause that its parent's message already spells out
/// (our I/O errors print their source).
fn error_chain(e: &anyhow::Error) -> String {
    let mut out = String::new();
    for cause in e.chain() {
        let msg = cause.to_string();
        if out.contains(&msg) {
            continue;
        }
        if !out.is_empty() {
            out.push_str(": ");
        }
        out.push_str(&msg);
    }
    out
}
