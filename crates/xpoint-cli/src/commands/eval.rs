//! `xpoint eval --config FILE --test-set SET --out DIR`: the paper's metrics on a persisted
//! test set (fidelity §7.5), resumable, with a table, `report.json`, an accuracy plot and
//! example images.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use xpoint_core::pipeline::Registration;
use xpoint_core::Result;
use xpoint_train::data::open_pairs;
use xpoint_train::eval::{
    evaluate, evaluate_pair, EvalOptions, MaterialisedPair, Report, ReportMeta, TestSet,
};
use xpoint_viz::LineChart;

use xpoint_viz as viz;

/// Arguments of `xpoint eval`.
#[derive(Debug, clap::Args)]
pub struct Args {
    /// Experiment config: the `infer` section builds the pipeline, `eval` sets thresholds.
    #[arg(long)]
    pub config: PathBuf,
    /// The test set (from `xpoint make-test-set`).
    #[arg(long)]
    pub test_set: PathBuf,
    /// Output folder: report.json, accuracy.png, examples/, and the resumable
    /// report.pairs.jsonl.
    #[arg(long)]
    pub out: PathBuf,
    /// Model weights, overriding `infer.weights`.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// Earlier reports to compare with (table columns and accuracy curves).
    #[arg(long, num_args = 1..)]
    pub compare: Vec<PathBuf>,
    /// The dataset, when it is no longer where the test set says.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// Name of this run in tables and legends (default: the config file's stem).
    #[arg(long)]
    pub label: Option<String>,
    /// Example pairs to draw (default: `eval.examples`).
    #[arg(long)]
    pub examples: Option<usize>,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Evaluates, then writes and prints the results.
pub fn run(args: Args) -> anyhow::Result<ExitCode> {
    let (mut cfg, ctx) = super::load_config(Some(&args.config))?;
    super::apply_weights(&mut cfg, args.weights.as_deref())?;
    let pipeline = cfg.build_pipeline(&ctx)?;
    let eval_cfg = cfg.eval.clone().unwrap_or_default();
    let set = TestSet::load(&args.test_set)?;
    let data = dataset_path(&args, &set)?;
    let [m0, m1] = &set.modalities;
    let dataset = open_pairs(&data, Some([m0.as_str(), m1.as_str()]))?;
    let label = args.label.clone().unwrap_or_else(|| {
        args.config
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_else(|| "run".into())
    });
    let opts = EvalOptions {
        thresholds: eval_cfg.thresholds_px.clone(),
        reference_compat: eval_cfg.reference_compat,
        cache: Some(args.out.join("report.pairs.jsonl")),
        progress: !args.quiet,
        meta: ReportMeta {
            label,
            test_set: args.test_set.display().to_string(),
            dataset: data.display().to_string(),
            config: cfg.to_yaml()?,
            reference_compat: eval_cfg.reference_compat,
        },
    };
    let compared = args
        .compare
        .iter()
        .map(Report::load)
        .collect::<Result<Vec<_>>>()?;
    let n_examples = args.examples.unwrap_or(eval_cfg.examples);
    let examples = args.out.join("examples");
    let started = std::time::Instant::now();
    let mut draw = |i: usize, pair: &MaterialisedPair, reg: &Registration| {
        if i < n_examples {
            draw_example(pair, reg, &examples)?;
        }
        Ok(())
    };
    let report = evaluate(&pipeline, dataset.as_ref(), &set, &opts, &mut draw)?;
    // Pairs taken from the cache of an earlier run were not drawn by this one.
    for i in 0..n_examples.min(set.pairs.len()) {
        if !example_path(&examples, &set.pairs[i].name, "matches").exists() {
            let pair = set.materialise(i, dataset.as_ref())?;
            let (_, reg) =
                evaluate_pair(&pipeline, &pair, &opts.thresholds, opts.reference_compat)?;
            draw_example(&pair, &reg, &examples)?;
        }
    }
    cfg.save_resolved(args.out.join("config.yaml"))?;
    report.save(args.out.join("report.json"))?;
    let mut all = vec![&report];
    all.extend(compared.iter());
    plot_accuracy(&all, &args.out.join("accuracy.png"))?;
    print_table(&all);
    eprintln!(
        "{} pairs in {:.1} s -> {}",
        report.pairs,
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// `--data`, else the set's dataset as written, else that path relative to the set's folder.
fn dataset_path(args: &Args, set: &TestSet) -> anyhow::Result<PathBuf> {
    if let Some(d) = &args.data {
        return Ok(d.clone());
    }
    let given = PathBuf::from(&set.dataset);
    if given.exists() {
        return Ok(given);
    }
    let beside = args.test_set.parent().map(|p| p.join(&given));
    beside.filter(|p| p.exists()).with_context(|| {
        format!(
            "{}: dataset {} not found; pass --data",
            args.test_set.display(),
            set.dataset
        )
    })
}

fn example_path(dir: &Path, name: &str, what: &str) -> PathBuf {
    let stem = Path::new(name)
        .file_stem()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_else(|| name.to_string());
    dir.join(format!("{stem}_{what}.png"))
}

/// The matches side by side and, with an estimate, the checkerboard of the second image and
/// the first warped onto it.
fn draw_example(pair: &MaterialisedPair, reg: &Registration, dir: &Path) -> Result<()> {
    viz::draw_matches(
        &pair.first,
        &pair.second,
        &reg.first,
        &reg.second,
        &reg.matches,
        &reg.estimate.inliers,
    )?
    .save_png(example_path(dir, &pair.name, "matches"))?;
    let board = example_path(dir, &pair.name, "checkerboard");
    match reg.homography() {
        Some(h) => {
            let (w, hgt) = (pair.second.width(), pair.second.height());
            let warped = viz::warp_into(&pair.first, h, w, hgt)?;
            viz::checkerboard(&pair.second, &warped, 32)?.save_png(board)
        }
        None => {
            // A board from an earlier run would contradict this one.
            let _ = std::fs::remove_file(board);
            Ok(())
        }
    }
}

/// Homography accuracy against the threshold, one curve per report.
fn plot_accuracy(reports: &[&Report], path: &Path) -> Result<()> {
    let mut chart = LineChart::new(
        "Homography estimation accuracy",
        "threshold (px)",
        "accuracy",
    )
    .y_range(0.0, 1.0);
    for r in reports {
        let curve = r.accuracy_curve();
        if !curve.is_empty() {
            chart = chart.series(r.label.clone(), &curve);
        }
    }
    chart.save_png(path)
}

/// The paper's numbers, one column per report.
fn print_table(reports: &[&Report]) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.3}"));
    let mut rows: Vec<(String, Vec<String>)> = vec![
        (
            "repeatability@5".into(),
            reports
                .iter()
                .map(|r| f(r.at(5.0).and_then(|t| t.repeatability)))
                .collect(),
        ),
        (
            "M-score@5".into(),
            reports
                .iter()
                .map(|r| f(r.at(5.0).and_then(|t| t.matching_score)))
                .collect(),
        ),
    ];
    for th in [1.0, 3.0, 5.0, 10.0] {
        rows.push((
            format!("HE accuracy@{th}"),
            reports
                .iter()
                .map(|r| f(r.at(th).and_then(|t| t.homography_accuracy)))
                .collect(),
        ));
    }
    let kp = |r: &Report| 0.5 * (r.means.keypoints_first + r.means.keypoints_second);
    rows.push((
        "keypoints".into(),
        reports.iter().map(|r| format!("{:.1}", kp(r))).collect(),
    ));
    rows.push((
        "ms".into(),
        reports
            .iter()
            .map(|r| format!("{:.1}", r.means.total_ms))
            .collect(),
    ));
    let head: Vec<String> = reports.iter().map(|r| r.label.clone()).collect();
    let width = head.iter().map(String::len).max().unwrap_or(0).max(8);
    print!("{:<16}", "");
    for h in &head {
        print!("  {h:>width$}");
    }
    println!();
    for (name, vals) in rows {
        print!("{name:<16}");
        for v in vals {
            print!("  {v:>width$}");
        }
        println!();
    }
}
