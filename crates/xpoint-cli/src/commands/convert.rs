//! `xpoint convert IN OUT.safetensors [--table xpoint|vmamba|swinv2] [--config FILE]`.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{bail, Context};
use xpoint_model::XPointModel;
use xpoint_nn::checkpoint::KeyTable;
use xpoint_nn::checkpoint::{
    import_into, map_names, read_checkpoint, save_safetensors, ImportReport,
};

/// Arguments of `xpoint convert`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// The checkpoint to read: a PyTorch `.pth` (the zip of `torch.save`, a state dict or a
    /// training checkpoint holding one) or a `.safetensors` file.
    pub input: PathBuf,
    /// The safetensors file to write, under our key names (replaced atomically).
    pub output: PathBuf,
    /// The key-name table from the reference's names to ours, one that a linked crate
    /// registers (xpoint, superpoint, vmamba, swinv2 are built in; an unknown name lists them).
    #[arg(long, default_value = "xpoint")]
    pub table: String,
    /// Import into the model of this experiment config instead of renaming alone: every
    /// variable of the model must be found (shapes checked), and exactly the model's variables
    /// are written.
    #[arg(long)]
    pub config: Option<PathBuf>,
}

/// Reads, renames, writes, and prints what was kept and skipped.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let is_safetensors = args
        .output
        .extension()
        .is_some_and(|e| e.eq_ignore_ascii_case("safetensors"));
    if !is_safetensors {
        bail!(
            "{}: the output is written as safetensors and must be named `*.safetensors`",
            args.output.display()
        );
    }
    let table = KeyTable::preset(&args.table)?;
    let ckpt = read_checkpoint(&args.input)?;
    if let Some(cfg_path) = &args.config {
        return into_model(&args, cfg_path, &ckpt, &table);
    }
    let mapped = map_names(&ckpt, &table)?;
    if mapped.tensors.is_empty() {
        bail!("{}: no float tensors to write", args.input.display());
    }
    save_safetensors(&args.output, &mapped.tensors)?;
    let source = match &ckpt.root {
        Some(key) => format!("{} (`{key}`)", args.input.display()),
        None => args.input.display().to_string(),
    };
    let report = ImportReport {
        loaded: mapped.tensors.iter().map(|(n, _)| n.clone()).collect(),
        skipped: mapped.skipped,
        ..ImportReport::default()
    };
    println!(
        "{source} -> {} (table {})",
        args.output.display(),
        table.name()
    );
    println!("{report}");
    Ok(ExitCode::SUCCESS)
}

/// `--config`: the checkpoint imported into the assembled model, then the model saved.
fn into_model(
    args: &Args,
    cfg_path: &std::path::Path,
    ckpt: &xpoint_nn::checkpoint::Checkpoint,
    table: &KeyTable,
) -> anyhow::Result<ExitCode> {
    let (cfg, ctx) = super::load_config(Some(cfg_path))?;
    let Some(model_cfg) = &cfg.model else {
        bail!("{}: --config needs a `model` section", cfg_path.display());
    };
    let model = XPointModel::build(model_cfg, &ctx)?;
    let report = import_into(model.store(), ckpt, table)?;
    println!(
        "{} -> model of {}",
        args.input.display(),
        cfg_path.display()
    );
    println!("{report}");
    model
        .check_complete(&args.input, &report)
        .with_context(|| format!("the model of {}", cfg_path.display()))?;
    model.save_weights(&args.output)?;
    println!("wrote {}", args.output.display());
    Ok(ExitCode::SUCCESS)
}
