//! `xpoint eval --test-set SET` (or the config's `eval.test_set`): the paper's metrics on a
//! persisted test set (fidelity §7.5) under `eval.protocol`, resumable, with a table,
//! `report.json`, an accuracy plot and example images.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use super::Args;
use anyhow::Context;
use xpoint_core::pipeline::Registration;
use xpoint_core::Result;
use xpoint_train::data::open_pairs;
use xpoint_train::eval::{
    evaluate, evaluate_pair, EvalOptions, MaterialisedPair, Report, ReportMeta, TestSet,
};
use xpoint_viz::LineChart;

/// Evaluates on `given` (else the config's `eval.test_set`), then writes and prints the
/// results.
pub fn run(args: &Args, given: Option<&Path>) -> anyhow::Result<ExitCode> {
    let (mut cfg, ctx) = super::super::load_config(Some(&args.config))?;
    super::super::apply_weights(&mut cfg, args.weights.as_deref())?;
    let eval_cfg = cfg.eval.clone().unwrap_or_default();
    // The config's path resolves against its folder, as its other paths do.
    let test_set = match (given, &eval_cfg.test_set) {
        (Some(p), _) => p.to_path_buf(),
        (None, Some(p)) => ctx.resolve(p),
        (None, None) => anyhow::bail!(
            "{}: no test set to evaluate on: pass --test-set SET (or --benchmark BENCH), or set \
             `eval.test_set` in the config",
            args.config.display()
        ),
    };
    let test_set = test_set.as_path();
    let pipeline = cfg.build_pipeline(&ctx)?;
    let set = TestSet::load(test_set)?;
    let data = dataset_path(args, test_set, &set)?;
    let [m0, m1] = &set.modalities;
    let dataset = open_pairs(&data, Some([m0.as_str(), m1.as_str()]))?;
    let label = super::run_label(args);
    let opts = EvalOptions::from_config(
        &eval_cfg,
        Some(args.out.join("report.pairs.jsonl")),
        !args.quiet,
        ReportMeta {
            label,
            test_set: test_set.display().to_string(),
            dataset: data.display().to_string(),
            config: cfg.to_yaml()?,
            ..ReportMeta::default()
        },
    );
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
            super::draw_example(&pair.first, &pair.second, &pair.name, reg, &examples)?;
        }
        Ok(())
    };
    let report = evaluate(&pipeline, dataset.as_ref(), &set, &opts, &mut draw)?;
    // Pairs taken from the cache of an earlier run were not drawn by this one.
    for i in 0..n_examples.min(set.pairs.len()) {
        if !super::example_path(&examples, &set.pairs[i].name, "matches").exists() {
            let pair = set.materialise(i, dataset.as_ref())?;
            let (_, reg) = evaluate_pair(&pipeline, &pair, &opts)?;
            super::draw_example(&pair.first, &pair.second, &pair.name, &reg, &examples)?;
        }
    }
    cfg.save_resolved(args.out.join("config.yaml"))?;
    report.save(args.out.join("report.json"))?;
    let mut all = vec![&report];
    all.extend(compared.iter());
    plot_accuracy(&all, &args.out.join("accuracy.png"))?;
    plot_precision_recall(&all, &args.out.join("precision-recall.png"))?;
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
fn dataset_path(args: &Args, test_set: &Path, set: &TestSet) -> anyhow::Result<PathBuf> {
    if let Some(d) = &args.data {
        return Ok(d.clone());
    }
    let given = PathBuf::from(&set.dataset);
    if given.exists() {
        return Ok(given);
    }
    let beside = test_set.parent().map(|p| p.join(&given));
    beside.filter(|p| p.exists()).with_context(|| {
        format!(
            "{}: dataset {} not found; pass --data",
            test_set.display(),
            set.dataset
        )
    })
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

/// Descriptor precision against recall at the report's curve threshold, both directions of
/// every report.
fn plot_precision_recall(reports: &[&Report], path: &Path) -> Result<()> {
    let th = reports
        .iter()
        .find_map(|r| r.precision_recall.as_ref().map(|c| c.threshold_px))
        .unwrap_or(xpoint_train::eval::PR_THRESHOLD_PX);
    let mut chart = LineChart::new(
        format!("Descriptor precision / recall at {th} px"),
        "recall",
        "precision",
    )
    .y_range(0.0, 1.0);
    let pts = |c: &[[f64; 2]]| c.iter().map(|&[r, p]| (r, p)).collect::<Vec<_>>();
    for r in reports {
        if let Some(c) = &r.precision_recall {
            chart = chart
                .series(format!("{} first->second", r.label), &pts(&c.first))
                .series(format!("{} second->first", r.label), &pts(&c.second));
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
    rows.push((
        "NN-mAP@5".into(),
        reports
            .iter()
            .map(|r| f(r.at(5.0).and_then(|t| t.nn_map)))
            .collect(),
    ));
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
    super::print_columns(&head, rows, 16);
}
