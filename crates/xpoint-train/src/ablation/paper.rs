//! The paper's ablation table ("Ablation Study of XPoint Architectural Configurations",
//! optical–thermal; fidelity §8): its row order and its numbers, printed beside ours.

/// The paper's four metrics for one row.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperNumbers {
    /// Repeatability.
    pub repeatability: f64,
    /// Matching score.
    pub matching_score: f64,
    /// Homography estimation accuracy at ε = 3 px.
    pub he3: f64,
    /// Homography estimation accuracy at ε = 5 px.
    pub he5: f64,
}

/// The rows in the paper's order, by the file stem of their config in `configs/ablation/`.
pub const PAPER_ROWS: [(&str, PaperNumbers); 10] = [
    ("rift2", row(0.534, 0.006, 0.000, 0.001)),
    ("base", row(0.286, 0.156, 0.164, 0.271)),
    ("xp1", row(0.311, 0.149, 0.181, 0.293)),
    ("xp2", row(0.346, 0.145, 0.201, 0.350)),
    ("xp3", row(0.439, 0.122, 0.257, 0.451)),
    ("xp4", row(0.323, 0.340, 0.256, 0.374)),
    ("xp5", row(0.379, 0.344, 0.296, 0.482)),
    ("xp6", row(0.391, 0.373, 0.344, 0.521)),
    ("xp7", row(0.462, 0.401, 0.573, 0.794)),
    ("xpoint", row(0.469, 0.426, 0.631, 0.813)),
];

const fn row(repeatability: f64, matching_score: f64, he3: f64, he5: f64) -> PaperNumbers {
    PaperNumbers {
        repeatability,
        matching_score,
        he3,
        he5,
    }
}

/// The paper's numbers for the row named `stem` (case-insensitive).
pub fn paper_numbers(stem: &str) -> Option<PaperNumbers> {
    let stem = stem.to_ascii_lowercase();
    PAPER_ROWS.iter().find(|(n, _)| *n == stem).map(|(_, p)| *p)
}

/// Sort key: the paper's rows in its order, then any other row by name.
pub fn row_order(stem: &str) -> (usize, String) {
    let lower = stem.to_ascii_lowercase();
    let pos = PAPER_ROWS.iter().position(|(n, _)| *n == lower);
    (pos.unwrap_or(PAPER_ROWS.len()), lower)
}

/// The paper's name for a row (`xp3` → `XP3`, `xpoint` → `XPoint`).
pub fn display_name(stem: &str) -> String {
    match stem.to_ascii_lowercase().as_str() {
        "rift2" => "RIFT2".into(),
        "base" => "Base".into(),
        "xpoint" => "XPoint".into(),
        s if s.starts_with("xp") && s[2..].chars().all(|c| c.is_ascii_digit()) => {
            s.to_ascii_uppercase()
        }
        _ => stem.to_string(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rows_sort_in_the_papers_order_with_others_last() {
        let mut stems = vec!["mine", "XPoint", "xp7", "base", "rift2", "xp1", "another"];
        stems.sort_by_key(|s| row_order(s));
        assert_eq!(
            stems,
            ["rift2", "base", "xp1", "xp7", "XPoint", "another", "mine"]
        );
        assert_eq!(display_name("xp3"), "XP3");
        assert_eq!(display_name("xpoint"), "XPoint");
        assert_eq!(display_name("mine"), "mine");
        assert_eq!(paper_numbers("XP3").map(|p| p.he5), Some(0.451));
        assert!(paper_numbers("mine").is_none());
    }
}
