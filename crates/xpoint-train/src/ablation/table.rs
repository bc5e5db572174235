//! One row's results and the table in the paper's layout, ours beside the paper's.

use serde::{Deserialize, Serialize};

use super::paper::{display_name, paper_numbers};

/// Wall-clock seconds of each stage, as measured when it ran (a skipped stage keeps the
/// time of the run that did it).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageSeconds {
    /// Label export (shared by rows with the same `labels` section; charged to the first).
    pub labels: Option<f64>,
    /// Training.
    pub train: Option<f64>,
    /// Evaluation.
    pub eval: Option<f64>,
}

impl StageSeconds {
    /// All stages together.
    pub fn total(&self) -> f64 {
        [self.labels, self.train, self.eval].iter().flatten().sum()
    }
}

/// What one row is and what it scored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RowSummary {
    /// The config's file stem.
    pub row: String,
    /// Acceptance rule of the labels (`None` for a classical row).
    pub acceptance: Option<String>,
    /// Base detector of the labels.
    pub base_detector: Option<String>,
    /// The encoder, or for a classical row its detector.
    pub encoder: String,
    /// Whether the model has a homography head.
    pub homography_head: bool,
    /// Repeatability at 5 px.
    pub repeatability: Option<f64>,
    /// Matching score at 5 px.
    pub matching_score: Option<f64>,
    /// Homography accuracy at 3 px.
    pub he3: Option<f64>,
    /// Homography accuracy at 5 px.
    pub he5: Option<f64>,
    /// Mean keypoints per image.
    pub keypoints: f64,
    /// Pairs evaluated.
    pub pairs: usize,
    /// Stage times.
    pub seconds: StageSeconds,
}

fn cell(ours: Option<f64>, paper: Option<f64>) -> String {
    let o = ours.map_or("-".to_string(), |v| format!("{v:.3}"));
    match paper {
        Some(p) => format!("{o} ({p:.3})"),
        None => o,
    }
}

fn minutes(s: f64) -> String {
    if s < 90.0 {
        format!("{s:.0} s")
    } else {
        format!("{:.1} min", s / 60.0)
    }
}

/// A Markdown table in the paper's layout: each metric as `ours (paper)`.
pub fn render_markdown(rows: &[RowSummary]) -> String {
    let mut out = String::from(
        "| Row | Acceptance | Base det. | Encoder | H-head | Rep. | M-Score | HE ε=3 | HE ε=5 \
         | keypoints | time |\n|---|---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let p = paper_numbers(&r.row);
        let dash = |s: &Option<String>| s.clone().unwrap_or_else(|| "–".into());
        out.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} | {} | {:.0} | {} |\n",
            display_name(&r.row),
            dash(&r.acceptance),
            dash(&r.base_detector),
            r.encoder,
            if r.acceptance.is_none() {
                "–"
            } else if r.homography_head {
                "✓"
            } else {
                "✗"
            },
            cell(r.repeatability, p.map(|p| p.repeatability)),
            cell(r.matching_score, p.map(|p| p.matching_score)),
            cell(r.he3, p.map(|p| p.he3)),
            cell(r.he5, p.map(|p| p.he5)),
            r.keypoints,
            minutes(r.seconds.total()),
        ));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn summary(row: &str, learned: bool) -> RowSummary {
        RowSummary {
            row: row.into(),
            acceptance: learned.then(|| "proposed_window".into()),
            base_detector: learned.then(|| "rift2".into()),
            encoder: if learned { "vmamba" } else { "rift2" }.into(),
            homography_head: learned,
            repeatability: Some(0.5),
            matching_score: Some(0.25),
            he3: None,
            he5: Some(0.125),
            keypoints: 512.4,
            pairs: 10,
            seconds: StageSeconds {
                labels: Some(30.0),
                train: Some(600.0),
                eval: None,
            },
        }
    }

    #[test]
    fn table_has_ours_beside_the_papers_numbers() {
        let md = render_markdown(&[summary("rift2", false), summary("xpoint", true)]);
        let lines: Vec<&str> = md.lines().collect();
        assert_eq!(lines.len(), 4, "{md}");
        assert_eq!(
            lines[2],
            "| RIFT2 | – | – | rift2 | – | 0.500 (0.534) | 0.250 (0.006) | - (0.000) \
             | 0.125 (0.001) | 512 | 10.5 min |"
        );
        assert!(lines[3].starts_with("| XPoint | proposed_window | rift2 | vmamba | ✓ |"));
        let md = render_markdown(&[summary("mine", true)]);
        assert!(md.contains("| 0.500 | 0.250 | - | 0.125 |"), "{md}");
    }
}
