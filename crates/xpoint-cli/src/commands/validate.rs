//! `xpoint validate-config FILE`.

use std::path::PathBuf;
use std::process::ExitCode;

use xpoint_train::ExperimentConfig;

/// Arguments of `xpoint validate-config`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The experiment config (YAML).
    pub file: PathBuf,
    /// Print the resolved config (every default filled in).
    #[arg(long)]
    pub print_resolved: bool,
}

/// Parses and validates the file.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    match ExperimentConfig::from_file(&args.file) {
        Ok(cfg) => {
            if args.print_resolved {
                print!("{}", cfg.to_yaml()?);
            } else {
                println!("{}: valid", args.file.display());
            }
            Ok(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::FAILURE)
        }
    }
}
