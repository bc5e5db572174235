//! Ablations: one YAML file per row of the paper's table (`configs/ablation/`), each run
//! labels → training → evaluation on one dataset, with every stage skipped when its output
//! is already there, and the results tabulated beside the paper's.
//!
//! Layout of an output folder: `run.json` (what the folder was made with), `test-set.json`
//! (drawn once from the held-out split), `labels/*.jsonl` (one file per distinct `labels`
//! section, shared by the rows that have it), and per row `ROW/config.yaml` (resolved,
//! preset applied), `ROW/train/` (the trainer's run folder), `ROW/eval/report.json` and
//! `ROW/stages.json`; then `ablation.json`, `ablation.md` and `accuracy.png` for all rows.

mod paper;
mod preset;
mod row;
mod table;

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;
use std::sync::Arc;

use crate::ExperimentConfig;
use rand::seq::SliceRandom;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use xpoint_core::io::write_atomic;
use xpoint_core::{BuildContext, Error, Result};
use xpoint_viz::LineChart;

pub use paper::{display_name, paper_numbers, row_order, PaperNumbers, PAPER_ROWS};
pub use preset::{Preset, PRESETS};
pub use table::{render_markdown, RowSummary, StageSeconds};

use crate::config::DataConfig;
use crate::data::{open_pairs_with, split_names, PairDataset, Subset};
use crate::eval::{Report, TestSet, TestSetOptions};

/// What to run and where.
#[derive(Clone, Debug)]
pub struct AblationOptions {
    /// The folder of row configs (`*.yaml`).
    pub config_dir: PathBuf,
    /// The aligned pairs (a folder or HDF5 file): split into training and test pairs.
    pub data: PathBuf,
    /// The two modality subfolders (default: the first known pair present).
    pub modalities: Option<[String; 2]>,
    /// The output folder.
    pub out: PathBuf,
    /// Stage sizes.
    pub preset: Preset,
    /// Only these rows (file stems); all when `None`.
    pub rows: Option<Vec<String>>,
    /// Fraction of the pairs held out for the test set.
    pub test_fraction: f64,
    /// Seed of the split, the training subset and the test set.
    pub seed: u64,
    /// Progress bars.
    pub progress: bool,
    /// Set by a Ctrl-C handler: training checkpoints and the run stops (it resumes later).
    pub interrupt: Option<Arc<AtomicBool>>,
}

/// What an output folder was made with; a rerun must match it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct RunRecord {
    format: String,
    data: String,
    /// Folders made before rows could set `data` read it with the defaults.
    #[serde(default)]
    data_section: DataConfig,
    modalities: [String; 2],
    preset: String,
    test_fraction: f64,
    seed: u64,
    train_pairs: Option<usize>,
    test_pairs: Option<usize>,
}

/// The row configs in `dir`, `(stem, path)` in the paper's order; `only` picks some by stem.
pub fn discover_rows(dir: &Path, only: Option<&[String]>) -> Result<Vec<(String, PathBuf)>> {
    let entries = std::fs::read_dir(dir).map_err(|e| Error::io(dir, e))?;
    let mut rows = Vec::new();
    for entry in entries {
        let path = entry.map_err(|e| Error::io(dir, e))?.path();
        let is_yaml = path
            .extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| e == "yaml" || e == "yml");
        if let (true, Some(stem)) = (is_yaml, path.file_stem().and_then(|s| s.to_str())) {
            rows.push((stem.to_string(), path.clone()));
        }
    }
    rows.sort_by_key(|(stem, _)| row_order(stem));
    if rows.is_empty() {
        return Err(Error::msg(format!(
            "{}: no row configs (*.yaml)",
            dir.display()
        )));
    }
    if let Some(only) = only {
        let known: Vec<&str> = rows.iter().map(|(s, _)| s.as_str()).collect();
        if let Some(bad) = only
            .iter()
            .find(|o| !known.iter().any(|k| k.eq_ignore_ascii_case(o)))
        {
            return Err(Error::invalid(
                "rows",
                bad,
                format!("rows in {}: {}", dir.display(), known.join(", ")),
            ));
        }
        rows.retain(|(s, _)| only.iter().any(|o| o.eq_ignore_ascii_case(s)));
    }
    Ok(rows)
}

/// A row's config with the preset applied, validated; errors name the file.
pub fn load_row(path: &Path, preset: &Preset) -> Result<ExperimentConfig> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let in_file = |e: Error| Error::msg(format!("{}: {e}", path.display()));
    let mut doc: serde_yaml_ng::Value =
        serde_yaml_ng::from_str(&text).map_err(|e| in_file(Error::msg(e.to_string())))?;
    preset.apply(&mut doc).map_err(in_file)?;
    let text = serde_yaml_ng::to_string(&doc).map_err(|e| in_file(Error::msg(e.to_string())))?;
    let cfg = ExperimentConfig::from_yaml_str_at(&text, path)?;
    if cfg.model.is_some() && cfg.labels.is_none() {
        return Err(in_file(Error::msg(
            "a row with a `model` needs a `labels` section to train on",
        )));
    }
    let detector = xpoint_core::config::component_type(&cfg.infer.detector)?;
    if cfg.model.is_some() && detector != "learned" {
        return Err(in_file(Error::msg(format!(
            "a row with a `model` evaluates it: its `infer.detector` must be `type: learned` \
             (the weights come from the row's training), not `{detector}`"
        ))));
    }
    Ok(cfg)
}

/// Runs every row (each stage only when its output is missing) and writes the tables and
/// the accuracy plot. `log` gets one line per stage.
pub fn run_ablation(opts: &AblationOptions, log: &mut dyn FnMut(&str)) -> Result<Vec<RowSummary>> {
    let rows = discover_rows(&opts.config_dir, opts.rows.as_deref())?;
    // Every row parses and validates before anything runs.
    let configs = rows
        .iter()
        .map(|(stem, path)| Ok((stem.clone(), load_row(path, &opts.preset)?)))
        .collect::<Result<Vec<_>>>()?;
    let modalities = opts
        .modalities
        .as_ref()
        .map(|[a, b]| [a.as_str(), b.as_str()]);
    let data = shared_data_section(&configs)?;
    let dataset = open_pairs_with(&opts.data, modalities, &data)?;
    std::fs::create_dir_all(&opts.out).map_err(|e| Error::io(&opts.out, e))?;
    check_record(opts, dataset.as_ref(), &data)?;
    let (mut train_names, test_names) =
        split_names(dataset.as_ref(), opts.test_fraction, opts.seed)?;
    if let Some(n) = opts.preset.train_pairs {
        train_names.shuffle(&mut ChaCha8Rng::seed_from_u64(opts.seed ^ 0x7261_696e));
        train_names.truncate(n);
    }
    let train = Subset::new(dataset.as_ref(), train_names)?;
    let test = Subset::new(dataset.as_ref(), test_names)?;
    let set_path = opts.out.join("test-set.json");
    let set = test_set(&set_path, &test, opts)?;
    log(&format!(
        "{} rows; {} training pairs, {} test pairs ({}) -> {}",
        configs.len(),
        train.names().len(),
        set.pairs.len(),
        set_path.display(),
        opts.out.display()
    ));
    let ctx = BuildContext {
        base_dir: Some(opts.config_dir.clone()),
        ..BuildContext::default()
    };
    let env = row::RowEnv {
        ctx: &ctx,
        train: &train,
        dataset: dataset.as_ref(),
        set: &set,
        set_path: &set_path,
        opts,
    };
    let mut summaries = Vec::new();
    for (k, (stem, cfg)) in configs.into_iter().enumerate() {
        let prefix = format!("[{}/{}] {}", k + 1, rows.len(), display_name(&stem));
        let s = row::run_row(&stem, cfg, &env, &mut |m| log(&format!("{prefix}: {m}")))?;
        summaries.push(s);
    }
    // Rows run in earlier sittings (another `--rows`) join the table.
    let ran: Vec<String> = summaries.iter().map(|s| s.row.clone()).collect();
    for (stem, path) in discover_rows(&opts.config_dir, None)? {
        if !ran.contains(&stem) {
            if let Some(s) = row::earlier_result(&stem, &path, &opts.out, &opts.preset)? {
                summaries.push(s);
            }
        }
    }
    summaries.sort_by_key(|s| row_order(&s.row));
    write_results(&opts.out, &summaries)?;
    Ok(summaries)
}

/// The `data` section every row reads the one dataset with (the rows share its split and
/// test set); rows that read it differently are an error naming them.
fn shared_data_section(configs: &[(String, ExperimentConfig)]) -> Result<DataConfig> {
    let of = |c: &ExperimentConfig| c.data.clone().unwrap_or_default();
    let Some((first, cfg)) = configs.first() else {
        return Ok(DataConfig::default());
    };
    let data = of(cfg);
    if let Some((other, _)) = configs.iter().find(|(_, c)| of(c) != data) {
        return Err(Error::invalid(
            "data",
            format!("{first} vs {other}"),
            "the rows of one ablation share one dataset, so their `data` sections must agree; \
             run rows that read it differently into separate --out folders",
        ));
    }
    Ok(data)
}

/// The folder's record, written on first use; a different dataset, preset or split later is
/// an error rather than a silent mix of results.
fn check_record(
    opts: &AblationOptions,
    dataset: &dyn PairDataset,
    data: &DataConfig,
) -> Result<()> {
    let record = RunRecord {
        format: "xpoint-ablation".into(),
        data: opts.data.display().to_string(),
        data_section: data.clone(),
        modalities: dataset.modalities(),
        preset: opts.preset.name.clone(),
        test_fraction: opts.test_fraction,
        seed: opts.seed,
        train_pairs: opts.preset.train_pairs,
        test_pairs: opts.preset.test_pairs,
    };
    let path = opts.out.join("run.json");
    if path.exists() {
        let text = std::fs::read_to_string(&path).map_err(|e| Error::io(&path, e))?;
        let old: RunRecord = serde_json::from_str(&text)
            .map_err(|e| Error::msg(format!("{}: {e}", path.display())))?;
        if old != record {
            return Err(Error::msg(format!(
                "{} was made by another run ({old:?}); this one is {record:?}: use a new --out",
                opts.out.display()
            )));
        }
        return Ok(());
    }
    let text = serde_json::to_string_pretty(&record).map_err(|e| Error::msg(e.to_string()))?;
    write_atomic(&path, text.as_bytes())
}

/// The persisted test set, drawn on first use from the held-out pairs.
fn test_set(path: &Path, test: &Subset<'_>, opts: &AblationOptions) -> Result<TestSet> {
    if path.exists() {
        return TestSet::load(path);
    }
    if test.names().is_empty() {
        return Err(Error::invalid(
            "test_fraction",
            opts.test_fraction,
            "leaves no test pairs",
        ));
    }
    let set_opts = TestSetOptions {
        // A preset's count is an upper bound: a small dataset gives what it holds.
        count: opts.preset.test_pairs.map(|n| n.min(test.names().len())),
        seed: opts.seed,
        skip_small: true,
        ..TestSetOptions::default()
    };
    let set = TestSet::generate(test, &opts.data.display().to_string(), &set_opts)?;
    set.save(path)?;
    Ok(set)
}

/// `ablation.json`, `ablation.md` and the accuracy curves of every row.
fn write_results(out: &Path, rows: &[RowSummary]) -> Result<()> {
    let json = serde_json::to_string_pretty(rows).map_err(|e| Error::msg(e.to_string()))?;
    write_atomic(out.join("ablation.json"), json.as_bytes())?;
    write_atomic(out.join("ablation.md"), render_markdown(rows).as_bytes())?;
    let mut chart = LineChart::new(
        "Homography estimation accuracy",
        "threshold (px)",
        "accuracy",
    )
    .y_range(0.0, 1.0);
    for r in rows {
        let report = Report::load(out.join(&r.row).join("eval/report.json"))?;
        let curve = report.accuracy_curve();
        if !curve.is_empty() {
            chart = chart.series(display_name(&r.row), &curve);
        }
    }
    chart.save_png(out.join("accuracy.png"))
}
