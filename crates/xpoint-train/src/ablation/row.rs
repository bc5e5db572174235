//! One ablation row: its three stages, each skipped when its output exists.

use std::path::Path;
use std::time::Instant;

use crate::config::LabelsConfig;
use crate::ExperimentConfig;
use xpoint_core::config::component_type;
use xpoint_core::io::write_atomic;
use xpoint_core::{BuildContext, Error, Result};
use xpoint_model::XPointModel;

use super::paper::display_name;
use super::table::{RowSummary, StageSeconds};
use super::AblationOptions;
use crate::data::{PairDataset, Subset};
use crate::eval::{evaluate, EvalOptions, Report, ReportMeta, TestSet};
use crate::labels::{header_for, label_dataset, HomographicAdaptation, LabelSet};
use crate::train::{TrainOptions, Trainer};

/// What every row shares.
pub(super) struct RowEnv<'a> {
    pub ctx: &'a BuildContext,
    pub train: &'a Subset<'a>,
    pub dataset: &'a dyn PairDataset,
    pub set: &'a TestSet,
    pub set_path: &'a Path,
    pub opts: &'a AblationOptions,
}

/// Runs the missing stages of row `stem` and summarises its report.
pub(super) fn run_row(
    stem: &str,
    mut cfg: ExperimentConfig,
    env: &RowEnv<'_>,
    log: &mut dyn FnMut(&str),
) -> Result<RowSummary> {
    let dir = env.opts.out.join(stem);
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    cfg.save_resolved(dir.join("config.yaml"))?;
    let stages_path = dir.join("stages.json");
    let mut times = read_stages(&stages_path)?;
    let in_row = |e: Error| Error::msg(format!("row {stem}: {e}"));

    let mut label_path = None;
    if let Some(labels) = &cfg.labels {
        let path = env.opts.out.join("labels").join(label_file_name(labels)?);
        let t0 = Instant::now();
        let adaptation =
            HomographicAdaptation::from_config(labels, &cfg.context(env.ctx)?).map_err(in_row)?;
        let header = header_for(labels, env.train)?;
        let s = label_dataset(
            env.train,
            &adaptation,
            &header,
            labels.seed,
            &path,
            env.opts.progress,
        )
        .map_err(in_row)?;
        if s.labelled > 0 {
            times.labels = Some(times.labels.unwrap_or(0.0) + t0.elapsed().as_secs_f64());
            write_stages(&stages_path, &times)?;
            log(&format!(
                "labelled {} pairs -> {}",
                s.labelled,
                path.display()
            ));
        } else {
            log(&format!("labels done ({})", path.display()));
        }
        label_path = Some(path);
    }

    if let (Some(model_cfg), Some(label_path)) = (&cfg.model, &label_path) {
        let run_dir = dir.join("train");
        let weights = run_dir.join("final.safetensors");
        if weights.exists() {
            log(&format!("trained ({})", weights.display()));
        } else {
            let t0 = Instant::now();
            let labels = LabelSet::read(label_path)?;
            let model = XPointModel::build(model_cfg, env.ctx).map_err(in_row)?;
            let train_cfg = cfg.train.clone().unwrap_or_default();
            let mut trainer =
                Trainer::new(&model, &train_cfg, env.train, &labels).map_err(in_row)?;
            trainer
                .check_memory(model_cfg, crate::train::available_memory())
                .map_err(in_row)?;
            let total = trainer.total_steps();
            log(&format!("training {total} steps -> {}", run_dir.display()));
            let opts = TrainOptions {
                out: run_dir.clone(),
                resume: true,
                progress: env.opts.progress,
                interrupt: env.opts.interrupt.clone(),
            };
            let s = trainer.run(&opts).map_err(in_row)?;
            times.train = Some(times.train.unwrap_or(0.0) + t0.elapsed().as_secs_f64());
            write_stages(&stages_path, &times)?;
            if s.stopped || !weights.exists() {
                return Err(Error::msg(format!(
                    "row {stem}: training stopped at step {} of {total}; run again to resume",
                    s.steps
                )));
            }
        }
        let abs = std::path::absolute(&weights).map_err(|e| Error::io(&weights, e))?;
        cfg.set_weights(&abs).map_err(in_row)?;
    }

    let eval_dir = dir.join("eval");
    let report_path = eval_dir.join("report.json");
    // The row's `eval` section (protocol included) decides how it is measured.
    let eval_cfg = cfg.eval.clone().unwrap_or_default();
    let earlier = match report_path.exists() {
        true => Some(Report::load(&report_path)?),
        false => None,
    };
    if let Some(r) = earlier.as_ref().filter(|r| r.protocol != eval_cfg.protocol) {
        // Measured under the other protocol: its report and result cache are stale.
        log(&format!(
            "re-evaluating: {} was measured with protocol {}, the row asks for {}",
            report_path.display(),
            r.protocol.name(),
            eval_cfg.protocol.name()
        ));
        for f in [report_path.clone(), eval_dir.join("report.pairs.jsonl")] {
            if f.exists() {
                std::fs::remove_file(&f).map_err(|e| Error::io(&f, e))?;
            }
        }
    }
    let report = match earlier.filter(|r| r.protocol == eval_cfg.protocol) {
        Some(r) => {
            log(&format!("evaluated ({})", report_path.display()));
            r
        }
        None => {
            let t0 = Instant::now();
            let pipeline = cfg.build_pipeline(env.ctx).map_err(in_row)?;
            std::fs::create_dir_all(&eval_dir).map_err(|e| Error::io(&eval_dir, e))?;
            let mut opts = EvalOptions::from_config(
                &eval_cfg,
                Some(eval_dir.join("report.pairs.jsonl")),
                env.opts.progress,
                ReportMeta {
                    label: display_name(stem),
                    test_set: env.set_path.display().to_string(),
                    dataset: env.opts.data.display().to_string(),
                    config: cfg.to_yaml()?,
                    ..ReportMeta::default()
                },
            );
            for t in [3.0, 5.0] {
                if !opts.thresholds.contains(&t) {
                    opts.thresholds.push(t);
                }
            }
            opts.thresholds.sort_by(f64::total_cmp);
            let report = evaluate(
                &pipeline,
                env.dataset,
                env.set,
                &opts,
                &mut |_, _, _| Ok(()),
            )
            .map_err(in_row)?;
            report.save(&report_path)?;
            times.eval = Some(t0.elapsed().as_secs_f64());
            write_stages(&stages_path, &times)?;
            log(&format!("evaluated {} pairs", report.pairs));
            report
        }
    };
    summarise(stem, &cfg, &report, times)
}

/// The summary of a row evaluated in an earlier sitting, if it was.
pub(super) fn earlier_result(
    stem: &str,
    path: &Path,
    out: &Path,
    preset: &super::Preset,
) -> Result<Option<RowSummary>> {
    let dir = out.join(stem);
    let report_path = dir.join("eval/report.json");
    if !report_path.exists() {
        return Ok(None);
    }
    let cfg = super::load_row(path, preset)?;
    let report = Report::load(&report_path)?;
    let times = read_stages(&dir.join("stages.json"))?;
    summarise(stem, &cfg, &report, times).map(Some)
}

fn summarise(
    stem: &str,
    cfg: &ExperimentConfig,
    report: &Report,
    seconds: StageSeconds,
) -> Result<RowSummary> {
    let labels = cfg.labels.as_ref();
    let encoder = match &cfg.model {
        Some(m) => component_type(&m.encoder)?,
        None => component_type(&cfg.infer.detector)?,
    };
    let at = |t: f64| report.at(t);
    Ok(RowSummary {
        row: stem.to_string(),
        acceptance: labels.map(|l| component_type(&l.acceptance)).transpose()?,
        base_detector: labels.map(|l| component_type(&l.detector)).transpose()?,
        encoder,
        homography_head: cfg
            .model
            .as_ref()
            .is_some_and(|m| m.heads.homography.is_some()),
        repeatability: at(5.0).and_then(|t| t.repeatability),
        matching_score: at(5.0).and_then(|t| t.matching_score),
        he3: at(3.0).and_then(|t| t.homography_accuracy),
        he5: at(5.0).and_then(|t| t.homography_accuracy),
        keypoints: 0.5 * (report.means.keypoints_first + report.means.keypoints_second),
        pairs: report.pairs,
        seconds,
    })
}

/// A component config's registered `type`.
/// `ACCEPTANCE-DETECTOR-HASH.jsonl`: rows with the same `labels` section share one file.
fn label_file_name(labels: &LabelsConfig) -> Result<String> {
    let json = serde_json::to_string(labels).map_err(|e| Error::msg(e.to_string()))?;
    // FNV-1a: stable across builds and platforms, unlike the std hasher.
    let hash = json.bytes().fold(0xcbf2_9ce4_8422_2325u64, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    });
    Ok(format!(
        "{}-{}-{:08x}.jsonl",
        component_type(&labels.acceptance)?,
        component_type(&labels.detector)?,
        hash >> 32
    ))
}

fn read_stages(path: &Path) -> Result<StageSeconds> {
    if !path.exists() {
        return Ok(StageSeconds::default());
    }
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    serde_json::from_str(&text).map_err(|e| Error::msg(format!("{}: {e}", path.display())))
}

fn write_stages(path: &Path, times: &StageSeconds) -> Result<()> {
    let text = serde_json::to_string_pretty(times).map_err(|e| Error::msg(e.to_string()))?;
    write_atomic(path, text.as_bytes())
}
