//! `xpoint eval --benchmark BENCH`: registers every pair of a whole-image benchmark and scores
//! it (landmark RMSE, or the corner error against `H`), resumable, with a table,
//! `report.json`, a success-rate plot and example images.

use std::path::Path;
use std::process::ExitCode;

use xpoint_core::pipeline::Registration;
use xpoint_core::Result;
use xpoint_train::eval::benchmark::{
    evaluate_benchmark, load_pair, Benchmark, BenchmarkOptions, BenchmarkReport, LoadedPair,
};
use xpoint_viz::LineChart;

use super::Args;

/// Registers, scores, then writes and prints the results.
pub fn run(args: &Args, bench_dir: &Path) -> anyhow::Result<ExitCode> {
    if args.data.is_some() {
        anyhow::bail!("--data belongs to --test-set; a benchmark's images are in its folder");
    }
    let (mut cfg, ctx) = super::super::load_config(Some(&args.config))?;
    super::super::apply_weights(&mut cfg, args.weights.as_deref())?;
    let pipeline = cfg.build_pipeline(&ctx)?;
    let eval_cfg = cfg.eval.clone().unwrap_or_default();
    let bench = Benchmark::load(bench_dir)?;
    let opts = BenchmarkOptions {
        success_px: eval_cfg.success_px,
        min_landmarks: eval_cfg.min_landmarks,
        cache: Some(args.out.join("report.pairs.jsonl")),
        progress: !args.quiet,
        label: super::run_label(args),
        config: cfg.to_yaml()?,
        ..BenchmarkOptions::default()
    };
    let compared = args
        .compare
        .iter()
        .map(BenchmarkReport::load)
        .collect::<Result<Vec<_>>>()?;
    let n_examples = args.examples.unwrap_or(eval_cfg.examples);
    let examples = args.out.join("examples");
    let started = std::time::Instant::now();
    let mut draw = |i: usize, p: &LoadedPair, reg: &Registration| {
        if i < n_examples {
            super::draw_example(&p.first, &p.second, &p.pair.name, reg, &examples)?;
        }
        Ok(())
    };
    let report = evaluate_benchmark(&pipeline, &bench, &opts, &mut draw)?;
    // Pairs taken from the cache of an earlier run were not drawn by this one.
    for pair in bench.pairs.iter().take(n_examples) {
        if !super::example_path(&examples, &pair.name, "matches").exists() {
            let p = load_pair(&bench, pair)?;
            let reg = pipeline.register(&p.first, &p.second)?;
            super::draw_example(&p.first, &p.second, &pair.name, &reg, &examples)?;
        }
    }
    cfg.save_resolved(args.out.join("config.yaml"))?;
    report.save(args.out.join("report.json"))?;
    let mut all = vec![&report];
    all.extend(compared.iter());
    plot_success(&all, &args.out.join("accuracy.png"))?;
    print_table(&all);
    eprintln!(
        "{} pairs in {:.1} s -> {}",
        report.benchmark.pairs,
        started.elapsed().as_secs_f64(),
        args.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

/// Success rate against the threshold, one curve per report.
fn plot_success(reports: &[&BenchmarkReport], path: &Path) -> Result<()> {
    let mut chart = LineChart::new(
        "Registration success",
        "error threshold (px)",
        "success rate",
    )
    .y_range(0.0, 1.0);
    for r in reports {
        if !r.accuracy.is_empty() {
            chart = chart.series(r.label.clone(), &r.accuracy);
        }
    }
    chart.save_png(path)
}

/// The headline numbers, one column per report.
fn print_table(reports: &[&BenchmarkReport]) {
    let f = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let rows: Vec<(String, Vec<String>)> = vec![
        (
            "pairs".into(),
            reports
                .iter()
                .map(|r| r.benchmark.pairs.to_string())
                .collect(),
        ),
        (
            format!("successes <{}px", reports[0].success_px),
            reports
                .iter()
                .map(|r| r.benchmark.successes.to_string())
                .collect(),
        ),
        (
            "success rate".into(),
            reports
                .iter()
                .map(|r| format!("{:.3}", r.benchmark.success_rate))
                .collect(),
        ),
        (
            "mean err (ok)".into(),
            reports
                .iter()
                .map(|r| f(r.benchmark.mean_rmse_success))
                .collect(),
        ),
        (
            "median err".into(),
            reports.iter().map(|r| f(r.benchmark.median_rmse)).collect(),
        ),
        (
            "ms".into(),
            reports
                .iter()
                .map(|r| format!("{:.1}", r.mean_ms))
                .collect(),
        ),
    ];
    let head: Vec<String> = reports.iter().map(|r| r.label.clone()).collect();
    super::print_columns(&head, rows, 18);
}
