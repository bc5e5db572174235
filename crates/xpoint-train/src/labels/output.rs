//! The two label file formats, chosen by extension: JSON lines (ours, [`super::labelset`]) and,
//! for `.h5`/`.hdf5`, the reference's label HDF5 ([`super::reference`]).
//!
//! An HDF5 output is written whole and atomically, since an HDF5 file that is killed while
//! being written may not open again. A run journals its pairs to `LABELS.h5.partial.jsonl`
//! (JSON lines, synced pair by pair) and, when it ends, copies the existing `LABELS.h5` (if
//! any) to a temporary file, adds the journal's pairs to it, renames it over `LABELS.h5` and
//! removes the journal. A killed run leaves `LABELS.h5` as it was and the journal behind; the
//! rerun skips the pairs in either and merges both. An existing `LABELS.h5` must have been
//! written by `xpoint label` with the same settings.

use std::collections::BTreeSet;
use std::ffi::OsString;
use std::path::{Path, PathBuf};

use xpoint_core::Result;

use super::labelset::{LabelHeader, LabelSet, LabelWriter};

/// True when `path` names an HDF5 label file (`.h5` or `.hdf5`).
pub fn is_hdf5(path: &Path) -> bool {
    path.extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| matches!(e.to_ascii_lowercase().as_str(), "h5" | "hdf5"))
}

/// Reads a label file of either format, chosen by extension.
pub fn read_labels(path: impl AsRef<Path>) -> Result<LabelSet> {
    let path = path.as_ref();
    if is_hdf5(path) {
        super::read_reference_labels(path)
    } else {
        LabelSet::read(path)
    }
}

/// The modalities `set`, read from `path`, records its `first`/`second` sets for: `None` for a
/// label HDF5 of the reference's or MultiPoint's, which records none (its header's
/// `optical`/`thermal` are a stand-in).
pub fn recorded_modalities<'a>(path: &Path, set: &'a LabelSet) -> Option<[&'a str; 2]> {
    let [a, b] = &set.header().modalities;
    let foreign = is_hdf5(path) && set.header().config.is_null();
    (!foreign).then_some([a.as_str(), b.as_str()])
}

/// The journal of an HDF5 output: `LABELS.h5.partial.jsonl`.
pub fn journal_path(out: &Path) -> PathBuf {
    let mut name = out.file_name().map(OsString::from).unwrap_or_default();
    name.push(".partial.jsonl");
    out.with_file_name(name)
}

/// Where a label run writes: `out` itself (JSON lines) or the journal of an HDF5 `out`.
#[derive(Clone, Debug)]
pub struct LabelOutput {
    out: PathBuf,
    hdf5: bool,
}

impl LabelOutput {
    /// The output `out`, its format chosen by extension.
    pub fn new(out: &Path) -> Self {
        LabelOutput {
            out: out.to_path_buf(),
            hdf5: is_hdf5(out),
        }
    }

    /// The writer a run appends its pairs to, and the names of the pairs already done.
    pub fn open(&self, header: &LabelHeader) -> Result<(LabelWriter, BTreeSet<String>)> {
        if !self.hdf5 {
            return LabelWriter::open(&self.out, header);
        }
        let mut done = hdf5_names(&self.out, header)?;
        let (writer, journaled) = LabelWriter::open(journal_path(&self.out), header)?;
        done.extend(journaled);
        Ok((writer, done))
    }

    /// Ends a run whose pairs went to the writer of [`Self::open`] (now dropped) with
    /// `result`: an HDF5 output gets the journal's pairs, even after a failed pair, so that
    /// pairs finished before a failure are in the file as with JSON lines.
    pub fn finish(&self, header: &LabelHeader, result: Result<()>) -> Result<()> {
        if !self.hdf5 {
            return result;
        }
        let merged = merge(&self.out, &journal_path(&self.out), header);
        result.and(merged)
    }
}

#[cfg(not(feature = "hdf5"))]
fn hdf5_names(out: &Path, _header: &LabelHeader) -> Result<BTreeSet<String>> {
    Err(crate::no_hdf5(out))
}

#[cfg(not(feature = "hdf5"))]
fn merge(out: &Path, _journal: &Path, _header: &LabelHeader) -> Result<()> {
    Err(crate::no_hdf5(out))
}

#[cfg(feature = "hdf5")]
use with_hdf5::{hdf5_names, merge};

#[cfg(feature = "hdf5")]
mod with_hdf5 {
    use std::collections::BTreeSet;
    use std::io::BufRead;
    use std::path::Path;

    use xpoint_core::{Error, Result};

    use super::super::reference::{existing_names, ReferenceLabelWriter};
    use super::super::{LabelHeader, PairLabels};

    pub(super) fn hdf5_names(out: &Path, header: &LabelHeader) -> Result<BTreeSet<String>> {
        if out.exists() {
            existing_names(out, header)
        } else {
            Ok(BTreeSet::new())
        }
    }

    /// Adds the journal's pairs to a copy of `out` (or a new file), renames it over `out`, and
    /// removes the journal. One pair is in memory at a time.
    pub(super) fn merge(out: &Path, journal: &Path, header: &LabelHeader) -> Result<()> {
        if !journal.exists() {
            return Ok(());
        }
        xpoint_core::io::write_atomic_to_path(out, |tmp| {
            let mut w = if out.exists() {
                std::fs::copy(out, tmp).map_err(|e| Error::io(out, e))?;
                ReferenceLabelWriter::append(tmp)?
            } else {
                ReferenceLabelWriter::create(tmp, header)?
            };
            for_each_pair(journal, |p| {
                // A pair already in the file (a run killed after its rename) stays as it is.
                if w.contains(&p.name) {
                    Ok(())
                } else {
                    w.write(&p)
                }
            })?;
            w.finish()
        })?;
        std::fs::remove_file(journal).map_err(|e| Error::io(journal, e))
    }

    /// Calls `f` on every complete pair line of a JSON-lines label file, a line at a time;
    /// the header line and a torn last line are skipped.
    fn for_each_pair(path: &Path, mut f: impl FnMut(PairLabels) -> Result<()>) -> Result<()> {
        let file = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
        let mut reader = std::io::BufReader::new(file);
        let mut line = Vec::new();
        for no in 1usize.. {
            line.clear();
            let n = reader
                .read_until(b'\n', &mut line)
                .map_err(|e| Error::io(path, e))?;
            if n == 0 || line.last() != Some(&b'\n') {
                return Ok(());
            }
            if no == 1 || line.iter().all(u8::is_ascii_whitespace) {
                continue;
            }
            let pair: PairLabels = serde_json::from_slice(&line)
                .map_err(|e| Error::msg(format!("label file {}:{no}: {e}", path.display())))?;
            f(pair)?;
        }
        Ok(())
    }
}

#[cfg(all(test, feature = "hdf5"))]
mod tests {
    #![allow(clippy::unwrap_used)]
    use std::io::Write;

    use super::super::PairLabels;
    use super::*;
    use xpoint_core::Error;

    fn header() -> LabelHeader {
        LabelHeader::new(["a".into(), "b".into()], serde_json::json!({"seed": 0}))
    }

    fn pair(name: &str) -> PairLabels {
        PairLabels {
            name: name.into(),
            width: 8,
            height: 6,
            shared: false,
            first: vec![[1, 2], [7, 5]],
            second: vec![[3, 3]],
        }
    }

    /// A run that labels `names` into `out` and ends.
    fn run(out: &Path, names: &[&str]) -> BTreeSet<String> {
        let o = LabelOutput::new(out);
        let (mut w, done) = o.open(&header()).unwrap();
        for n in names.iter().filter(|n| !done.contains(**n)) {
            w.append(&pair(n)).unwrap();
        }
        drop(w);
        o.finish(&header(), Ok(())).unwrap();
        done
    }

    #[test]
    fn hdf5_output_resumes_from_the_file_and_from_a_killed_run_journal() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("labels.h5");
        assert!(run(&out, &["p1.png"]).is_empty());
        assert!(!journal_path(&out).exists());
        // A killed run: two pairs journaled, one of them torn, the file untouched.
        let o = LabelOutput::new(&out);
        let (mut w, done) = o.open(&header()).unwrap();
        assert_eq!(done.iter().collect::<Vec<_>>(), ["p1.png"]);
        w.append(&pair("p2.png")).unwrap();
        drop(w);
        let mut j = std::fs::OpenOptions::new()
            .append(true)
            .open(journal_path(&out))
            .unwrap();
        j.write_all(br#"{"name":"p3.png","wi"#).unwrap();
        assert_eq!(read_labels(&out).unwrap().len(), 1);
        // The rerun skips the file's pair and the journal's complete one, then merges.
        let done = run(&out, &["p1.png", "p2.png", "p3.png"]);
        assert_eq!(done.iter().collect::<Vec<_>>(), ["p1.png", "p2.png"]);
        let set = read_labels(&out).unwrap();
        assert_eq!(
            set.names().collect::<Vec<_>>(),
            ["p1.png", "p2.png", "p3.png"]
        );
        assert_eq!(set.get("p3.png").unwrap(), &pair("p3.png"));
        assert_eq!(set.header(), &header());
        assert!(!journal_path(&out).exists());
        // Killed after the rename, before the journal went: the merge is not repeated twice.
        std::fs::write(
            journal_path(&out),
            format!(
                "{}\n{}\n",
                serde_json::to_string(&header()).unwrap(),
                serde_json::to_string(&pair("p2.png")).unwrap()
            ),
        )
        .unwrap();
        run(&out, &["p1.png", "p2.png", "p3.png"]);
        assert_eq!(read_labels(&out).unwrap().len(), 3);
        let left: Vec<_> = std::fs::read_dir(dir.path()).unwrap().collect();
        assert_eq!(left.len(), 1, "{left:?}");
    }

    #[test]
    fn a_failed_run_keeps_its_finished_pairs_and_reports_the_failure() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("labels.hdf5");
        let o = LabelOutput::new(&out);
        let (mut w, _) = o.open(&header()).unwrap();
        w.append(&pair("p1.png")).unwrap();
        drop(w);
        let e = o.finish(&header(), Err(Error::msg("pair p2.png: boom")));
        assert!(e.unwrap_err().to_string().contains("p2.png"));
        assert_eq!(read_labels(&out).unwrap().len(), 1);
    }
}

#[cfg(all(test, not(feature = "hdf5")))]
mod no_hdf5_tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn an_hdf5_output_names_the_feature() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("labels.h5");
        let header = LabelHeader::new(["a".into(), "b".into()], serde_json::Value::Null);
        let e = LabelOutput::new(&out)
            .open(&header)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("labels.h5") && e.contains("`hdf5` feature"),
            "{e}"
        );
        assert!(!journal_path(&out).exists());
    }
}
