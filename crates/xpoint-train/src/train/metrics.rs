//! The metrics log (`metrics.jsonl`: one JSON object per step or validation) and its plot.

use std::io::Write;
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Result};
use xpoint_viz::LineChart;

/// One line of the log.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct MetricsRecord {
    /// `train` or `val`.
    pub kind: String,
    /// Optimiser steps done when it was measured.
    pub step: usize,
    /// Learning rate of the step.
    pub lr: f64,
    /// Total loss.
    pub loss: f64,
    /// Detector loss of the first slot.
    pub detector_first: f64,
    /// Detector loss of the second slot.
    pub detector_second: f64,
    /// Descriptor loss (unweighted).
    pub descriptor: f64,
    /// Its positive part.
    pub descriptor_positive: f64,
    /// Its negative part.
    pub descriptor_negative: f64,
    /// Homography loss (unweighted), when the model has the head.
    pub homography: Option<f64>,
    /// Seconds of training so far.
    pub seconds: f64,
}

impl MetricsRecord {
    /// A record from the parts `[total, detector 1, detector 2, descriptor, positive,
    /// negative]` and the homography loss.
    pub fn new(kind: &str, step: usize, lr: f64, p: [f64; 6], hom: Option<f64>, s: f64) -> Self {
        MetricsRecord {
            kind: kind.into(),
            step,
            lr,
            loss: p[0],
            detector_first: p[1],
            detector_second: p[2],
            descriptor: p[3],
            descriptor_positive: p[4],
            descriptor_negative: p[5],
            homography: hom,
            seconds: s,
        }
    }
}

/// The append-only log of a run.
#[derive(Debug)]
pub struct MetricsLog {
    path: PathBuf,
    records: Vec<MetricsRecord>,
}

impl MetricsLog {
    /// Opens `path`, keeping only records up to step `upto` (a resumed run drops what the
    /// interrupted one logged after its last checkpoint); `None` starts afresh.
    pub fn open(path: &Path, upto: Option<usize>) -> Result<Self> {
        let mut records = Vec::new();
        if let (Some(upto), true) = (upto, path.is_file()) {
            let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
            for line in text.lines().filter(|l| !l.trim().is_empty()) {
                // A torn last line from a kill is skipped.
                if let Ok(r) = serde_json::from_str::<MetricsRecord>(line) {
                    if r.step <= upto {
                        records.push(r);
                    }
                }
            }
        }
        let mut text = String::new();
        for r in &records {
            text.push_str(&line(r)?);
        }
        xpoint_core::io::write_atomic(path, text.as_bytes())?;
        Ok(MetricsLog {
            path: path.to_path_buf(),
            records,
        })
    }

    /// Appends one record.
    pub fn push(&mut self, r: MetricsRecord) -> Result<()> {
        let mut f = std::fs::OpenOptions::new()
            .append(true)
            .open(&self.path)
            .map_err(|e| Error::io(&self.path, e))?;
        f.write_all(line(&r)?.as_bytes())
            .map_err(|e| Error::io(&self.path, e))?;
        self.records.push(r);
        Ok(())
    }

    /// Every record so far.
    pub fn records(&self) -> &[MetricsRecord] {
        &self.records
    }

    /// Plots the training loss and its parts, and the validation loss, against the step.
    pub fn plot(&self, path: &Path) -> Result<()> {
        let series = |kind: &str, f: fn(&MetricsRecord) -> Option<f64>| -> Vec<(f64, f64)> {
            self.records
                .iter()
                .filter(|r| r.kind == kind)
                .filter_map(|r| f(r).map(|v| (r.step as f64, v)))
                .filter(|(_, v)| v.is_finite())
                .collect()
        };
        let train = series("train", |r| Some(r.loss));
        if train.len() < 2 {
            return Ok(());
        }
        let mut chart = LineChart::new("training loss", "step", "loss")
            .series("total", &train)
            .series(
                "detector (first)",
                &series("train", |r| Some(r.detector_first)),
            )
            .series(
                "detector (second)",
                &series("train", |r| Some(r.detector_second)),
            )
            .series("descriptor", &series("train", |r| Some(r.descriptor)));
        let hom = series("train", |r| r.homography);
        if !hom.is_empty() {
            chart = chart.series("homography", &hom);
        }
        let val = series("val", |r| Some(r.loss));
        if !val.is_empty() {
            chart = chart.series("validation total", &val);
        }
        chart.save_png(path)
    }
}

fn line(r: &MetricsRecord) -> Result<String> {
    let s = serde_json::to_string(r).map_err(|e| Error::msg(format!("metrics: {e}")))?;
    Ok(format!("{s}\n"))
}
