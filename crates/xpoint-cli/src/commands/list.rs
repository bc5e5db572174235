//! `xpoint list`: the component catalog grouped by kind.

use std::process::ExitCode;

use xpoint_core::registry::{catalog, ComponentKind};

/// Arguments of `xpoint list`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Also print each component's example YAML.
    #[arg(long)]
    pub examples: bool,
}

/// Prints the catalog.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let all = catalog();
    for kind in ComponentKind::ALL {
        let entries: Vec<_> = all.iter().filter(|c| c.kind == kind).collect();
        if entries.is_empty() {
            continue;
        }
        println!("{}:", kind.label());
        for c in entries {
            println!("  {:<16} {}", c.name, c.summary);
            if args.examples {
                for line in c.example_yaml.lines() {
                    println!("      {line}");
                }
            }
        }
    }
    Ok(ExitCode::SUCCESS)
}
