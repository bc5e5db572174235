//! `label_dataset` end to end with RIFT2 on a few RoadScene pairs: deterministic whatever the
//! thread count, and resumable (a run on a subset then the full set, and a torn last line, give
//! the same labels as one uninterrupted run).

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use xpoint_core::registry::BuildContext;
use xpoint_detectors as _;
use xpoint_train::config::LabelsConfig;
use xpoint_train::data::{open_pairs, PairDataset, Subset};
use xpoint_train::labels::{header_for, label_dataset, HomographicAdaptation, LabelSet};

const PAIRS: [&str; 3] = ["FLIR_00006.jpg", "FLIR_00018.jpg", "FLIR_00060.jpg"];

const CONFIG: &str = "
detector: { type: rift2, npt: 300 }
acceptance: { type: proposed_window }
num_homographies: 3
min_count: 2
seed: 11
";

fn small_roadscene(dir: &Path) -> Option<PathBuf> {
    let shared = xpoint_core::testutil::shared_dir("label_run")?;
    let src = shared.join("data/roadscene/train");
    for m in ["vis", "ir"] {
        std::fs::create_dir_all(dir.join(m)).unwrap();
        for n in PAIRS {
            std::fs::copy(src.join(m).join(n), dir.join(m).join(n)).unwrap();
        }
    }
    Some(dir.to_path_buf())
}

fn run(ds: &dyn PairDataset, out: &Path, threads: usize) -> xpoint_train::labels::LabelRunSummary {
    let labels: &LabelsConfig = &serde_yaml_ng::from_str(CONFIG).unwrap();
    let ha = HomographicAdaptation::from_config(labels, &BuildContext::default()).unwrap();
    let header = header_for(labels, ds).unwrap();
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| label_dataset(ds, &ha, &header, labels.seed, out, false))
        .unwrap()
}

fn pairs_of(path: &Path) -> Vec<xpoint_train::labels::PairLabels> {
    LabelSet::read(path).unwrap().iter().cloned().collect()
}

#[test]
fn deterministic_and_resumable() {
    let tmp = tempfile::tempdir().unwrap();
    let Some(root) = small_roadscene(&tmp.path().join("data")) else {
        return;
    };
    let ds = open_pairs(&root, None).unwrap();
    assert_eq!(ds.names().len(), 3);

    let full = tmp.path().join("full.jsonl");
    let s = run(ds.as_ref(), &full, 1);
    assert_eq!((s.total, s.skipped, s.labelled), (3, 0, 3));
    let reference = pairs_of(&full);
    assert_eq!(reference.len(), 3);
    assert!(
        reference
            .iter()
            .all(|p| !p.first.is_empty() && !p.second.is_empty()),
        "{reference:?}"
    );

    // Two threads, interrupted after a subset, then resumed on the full set.
    let resumed = tmp.path().join("resumed.jsonl");
    let subset = Subset::new(ds.as_ref(), vec![PAIRS[1].to_string()]).unwrap();
    run(&subset, &resumed, 2);
    let s = run(ds.as_ref(), &resumed, 2);
    assert_eq!((s.skipped, s.labelled), (1, 2));
    assert_eq!(pairs_of(&resumed), reference);

    // A run killed while writing its last line: the torn line is dropped and redone.
    let text = std::fs::read_to_string(&full).unwrap();
    let cut = text.trim_end().rfind('\n').unwrap() + 20;
    std::fs::write(&full, &text[..cut]).unwrap();
    assert_eq!(LabelSet::read(&full).unwrap().len(), 2);
    let s = run(ds.as_ref(), &full, 2);
    assert_eq!((s.skipped, s.labelled), (2, 1));
    assert_eq!(pairs_of(&full), reference);
    // Nothing left to do.
    assert_eq!(run(ds.as_ref(), &full, 2).labelled, 0);
    assert_eq!(std::fs::read_to_string(&full).unwrap().lines().count(), 4);
}
