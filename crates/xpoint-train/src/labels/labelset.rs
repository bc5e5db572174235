//! The label file: JSON lines, append-only, one self-contained line per pair.
//!
//! ```text
//! {"format":"xpoint-labels","version":1,"modalities":["vis","ir"],"config":{…}}
//! {"name":"FLIR_00006.jpg","width":500,"height":329,"shared":false,"first":[[x,y],…],"second":[[x,y],…]}
//! {"name":"FLIR_00018.jpg",…}
//! ```
//!
//! * Line 1, the header: the format tag and version, the two modality folders (first, second)
//!   and the resolved `labels` config that produced the file. A rerun must produce the same
//!   header text, so that one file never mixes settings.
//! * Every other line: one pair, named exactly like the dataset member (the file name with its
//!   extension, or the HDF5 group). `first`/`second` are the labels of the first and second
//!   modality as integer pixel positions `[x, y]` (column, row), sorted row-major; `shared`
//!   is true when the rule yields one set for both spectra (then `first == second`).
//! * Lines are in completion order (parallel runs finish pairs in any order); the set of lines
//!   is what is deterministic. A pair is written in one `write` of its whole line, and a run
//!   that is killed leaves at most a torn last line without its newline: readers ignore it, and
//!   a resumed run cuts it off before appending. A later duplicate of a name is ignored.

use std::collections::{BTreeMap, BTreeSet};
use std::fs::{File, OpenOptions};
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};
use xpoint_core::{Error, Point, Result};

/// The `format` tag of the header line.
pub const FORMAT: &str = "xpoint-labels";
/// The format version written by this crate.
pub const VERSION: u32 = 1;

/// The header line.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct LabelHeader {
    /// Always [`FORMAT`].
    pub format: String,
    /// The format version.
    pub version: u32,
    /// The modality folders of the first and second image (`["optical", "thermal"]` for HDF5).
    pub modalities: [String; 2],
    /// The resolved `labels` config section.
    pub config: serde_json::Value,
}

impl LabelHeader {
    /// A header for `modalities` and a config value.
    pub fn new(modalities: [String; 2], config: serde_json::Value) -> Self {
        LabelHeader {
            format: FORMAT.into(),
            version: VERSION,
            modalities,
            config,
        }
    }
}

/// The labels of one pair.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct PairLabels {
    /// The dataset member's name.
    pub name: String,
    /// Image width.
    pub width: usize,
    /// Image height.
    pub height: usize,
    /// One set shared by both spectra.
    pub shared: bool,
    /// Labels of the first image, `[x, y]`.
    pub first: Vec<[u32; 2]>,
    /// Labels of the second image, `[x, y]`.
    pub second: Vec<[u32; 2]>,
}

impl PairLabels {
    /// The first image's labels as points.
    pub fn first_points(&self) -> Vec<Point> {
        to_points(&self.first)
    }

    /// The second image's labels as points.
    pub fn second_points(&self) -> Vec<Point> {
        to_points(&self.second)
    }
}

fn to_points(p: &[[u32; 2]]) -> Vec<Point> {
    p.iter()
        .map(|&[x, y]| Point::new(f64::from(x), f64::from(y)))
        .collect()
}

/// A label file read back: the header and the pairs by name.
#[derive(Clone, Debug, PartialEq)]
pub struct LabelSet {
    header: LabelHeader,
    header_line: String,
    pairs: BTreeMap<String, PairLabels>,
    /// Byte length of the complete lines (where a resumed run appends).
    complete_len: u64,
}

impl LabelSet {
    /// Reads a label file; a torn last line is ignored, any other bad line is an error naming
    /// the file and line.
    pub fn read(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let bytes = std::fs::read(path).map_err(|e| Error::io(path, e))?;
        Self::parse(&bytes, path)
    }

    fn parse(bytes: &[u8], path: &Path) -> Result<Self> {
        let bad = |line: usize, why: String| {
            Error::msg(format!("label file {}:{line}: {why}", path.display()))
        };
        let complete = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |i| i + 1);
        let text = std::str::from_utf8(&bytes[..complete])
            .map_err(|e| bad(0, format!("not UTF-8: {e}")))?;
        let mut lines = text.lines();
        let header_line = lines
            .next()
            .ok_or_else(|| bad(1, "empty file, no header".into()))?;
        let header = parse_header(header_line, path)?;
        let mut pairs = BTreeMap::new();
        for (i, line) in lines.enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            let p: PairLabels =
                serde_json::from_str(line).map_err(|e| bad(i + 2, e.to_string()))?;
            pairs.entry(p.name.clone()).or_insert(p);
        }
        Ok(LabelSet {
            header,
            header_line: header_line.to_string(),
            pairs,
            complete_len: complete as u64,
        })
    }

    /// A set built in memory (for other formats); later duplicates of a name are ignored.
    pub fn from_pairs(
        header: LabelHeader,
        pairs: impl IntoIterator<Item = PairLabels>,
    ) -> Result<Self> {
        let header_line = serde_json::to_string(&header)
            .map_err(|e| Error::msg(format!("cannot encode label header: {e}")))?;
        let mut map = BTreeMap::new();
        for p in pairs {
            map.entry(p.name.clone()).or_insert(p);
        }
        Ok(LabelSet {
            header,
            header_line,
            pairs: map,
            complete_len: 0,
        })
    }

    /// The header.
    pub fn header(&self) -> &LabelHeader {
        &self.header
    }

    /// The labels of `name`, if present.
    pub fn get(&self, name: &str) -> Option<&PairLabels> {
        self.pairs.get(name)
    }

    /// True when `name` has labels.
    pub fn contains(&self, name: &str) -> bool {
        self.pairs.contains_key(name)
    }

    /// Pair names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.pairs.keys().map(String::as_str)
    }

    /// Every pair's labels, sorted by name.
    pub fn iter(&self) -> impl Iterator<Item = &PairLabels> {
        self.pairs.values()
    }

    /// Number of pairs.
    pub fn len(&self) -> usize {
        self.pairs.len()
    }

    /// True when no pair has labels yet.
    pub fn is_empty(&self) -> bool {
        self.pairs.is_empty()
    }

    /// Errors unless every name in `names` has labels (the training dataset's start-up check).
    pub fn check_covers<'a>(&self, names: impl IntoIterator<Item = &'a str>) -> Result<()> {
        let missing: Vec<&str> = names.into_iter().filter(|n| !self.contains(n)).collect();
        if missing.is_empty() {
            return Ok(());
        }
        let shown: Vec<&str> = missing.iter().take(5).copied().collect();
        Err(Error::msg(format!(
            "{} pairs have no labels (first: {})",
            missing.len(),
            shown.join(", ")
        )))
    }
}

/// The header line parsed and checked for the format and version.
fn parse_header(line: &str, path: &Path) -> Result<LabelHeader> {
    let bad = |why: String| Error::msg(format!("label file {}:1: {why}", path.display()));
    let header: LabelHeader =
        serde_json::from_str(line).map_err(|e| bad(format!("bad header: {e}")))?;
    if header.format != FORMAT || header.version != VERSION {
        return Err(bad(format!(
            "not an {FORMAT} v{VERSION} file (format {:?}, version {})",
            header.format, header.version
        )));
    }
    Ok(header)
}

/// What a resumed run needs of a label file: its header line, the names it holds and the
/// byte length of its complete lines. Read a line at a time, keeping names only, so that
/// resuming costs memory for the names, not for every pair's labels.
struct Scan {
    header_line: String,
    names: BTreeSet<String>,
    complete_len: u64,
}

fn scan(path: &Path) -> Result<Scan> {
    /// A pair line, its name only (the labels are skipped, not stored).
    #[derive(Deserialize)]
    struct Named {
        name: String,
    }
    let bad = |line: usize, why: String| {
        Error::msg(format!("label file {}:{line}: {why}", path.display()))
    };
    let file = File::open(path).map_err(|e| Error::io(path, e))?;
    let mut reader = BufReader::new(file);
    let (mut header_line, mut names, mut complete_len) = (None, BTreeSet::new(), 0u64);
    let mut line = Vec::new();
    for no in 1.. {
        line.clear();
        let n = reader
            .read_until(b'\n', &mut line)
            .map_err(|e| Error::io(path, e))?;
        if n == 0 || line.last() != Some(&b'\n') {
            // The end, or a torn last line from a kill: ignored.
            break;
        }
        complete_len += n as u64;
        let text = std::str::from_utf8(&line).map_err(|e| bad(no, format!("not UTF-8: {e}")))?;
        let text = text.trim_end_matches(['\n', '\r']);
        if no == 1 {
            parse_header(text, path)?;
            header_line = Some(text.to_string());
        } else if !text.trim().is_empty() {
            let p: Named = serde_json::from_str(text).map_err(|e| bad(no, e.to_string()))?;
            names.insert(p.name);
        }
    }
    let header_line = header_line.ok_or_else(|| bad(1, "empty file, no header".into()))?;
    Ok(Scan {
        header_line,
        names,
        complete_len,
    })
}

/// Appends pairs to a label file, creating it or resuming it.
#[derive(Debug)]
pub struct LabelWriter {
    path: PathBuf,
    file: File,
}

impl LabelWriter {
    /// Opens `path` for `header`: a new file is created atomically with the header line; an
    /// existing one must have the same header text, its torn last line (if any) is cut off,
    /// and the names of its pairs are returned so that those pairs can be skipped.
    pub fn open(path: impl AsRef<Path>, header: &LabelHeader) -> Result<(Self, BTreeSet<String>)> {
        let path = path.as_ref();
        let line = serde_json::to_string(header)
            .map_err(|e| Error::msg(format!("cannot encode label header: {e}")))?;
        if !path.exists() {
            xpoint_core::io::write_atomic(path, format!("{line}\n").as_bytes())?;
        }
        let existing = scan(path)?;
        if existing.header_line != line {
            return Err(Error::msg(format!(
                "label file {} was made with other settings or modalities; \
                 write to a new file or remove it (its header: {}; now: {line})",
                path.display(),
                existing.header_line
            )));
        }
        let file = OpenOptions::new()
            .append(true)
            .open(path)
            .map_err(|e| Error::io(path, e))?;
        let len = file.metadata().map_err(|e| Error::io(path, e))?.len();
        if len != existing.complete_len {
            file.set_len(existing.complete_len)
                .map_err(|e| Error::io(path, e))?;
        }
        Ok((
            LabelWriter {
                path: path.to_path_buf(),
                file,
            },
            existing.names,
        ))
    }

    /// Appends one pair as one line and syncs it to disk.
    pub fn append(&mut self, labels: &PairLabels) -> Result<()> {
        let mut line = serde_json::to_vec(labels)
            .map_err(|e| Error::msg(format!("cannot encode labels of {}: {e}", labels.name)))?;
        line.push(b'\n');
        self.file
            .write_all(&line)
            .map_err(|e| Error::io(&self.path, e))?;
        self.file.sync_data().map_err(|e| Error::io(&self.path, e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pair(name: &str, n: u32) -> PairLabels {
        PairLabels {
            name: name.into(),
            width: 10,
            height: 8,
            shared: false,
            first: (0..n).map(|i| [i, 1]).collect(),
            second: vec![[3, 4]],
        }
    }

    fn header() -> LabelHeader {
        LabelHeader::new(["a".into(), "b".into()], serde_json::json!({"seed": 0}))
    }

    #[test]
    fn round_trip_and_resume_after_a_torn_line() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.jsonl");
        let (mut w, existing) = LabelWriter::open(&p, &header()).unwrap();
        assert!(existing.is_empty());
        w.append(&pair("x.png", 2)).unwrap();
        w.append(&pair("y.png", 3)).unwrap();
        drop(w);
        // A run killed mid-line.
        let mut f = OpenOptions::new().append(true).open(&p).unwrap();
        f.write_all(b"{\"name\":\"z.png\",\"wid").unwrap();
        drop(f);
        let set = LabelSet::read(&p).unwrap();
        assert_eq!(set.names().collect::<Vec<_>>(), vec!["x.png", "y.png"]);
        assert_eq!(set.get("y.png").unwrap().first.len(), 3);
        let (mut w, existing) = LabelWriter::open(&p, &header()).unwrap();
        assert_eq!(existing.len(), 2);
        w.append(&pair("z.png", 1)).unwrap();
        drop(w);
        let set = LabelSet::read(&p).unwrap();
        assert_eq!(set.len(), 3);
        assert_eq!(set.get("z.png").unwrap(), &pair("z.png", 1));
        set.check_covers(["x.png", "z.png"]).unwrap();
        assert!(set
            .check_covers(["q.png"])
            .unwrap_err()
            .to_string()
            .contains("q.png"));
    }

    #[test]
    fn other_settings_and_bad_lines_are_errors() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("l.jsonl");
        LabelWriter::open(&p, &header()).unwrap();
        let other = LabelHeader::new(["a".into(), "b".into()], serde_json::json!({"seed": 1}));
        assert!(LabelWriter::open(&p, &other)
            .unwrap_err()
            .to_string()
            .contains("other settings"));
        let text = std::fs::read_to_string(&p).unwrap();
        std::fs::write(&p, format!("{text}garbage\n{{}}\n")).unwrap();
        let e = LabelSet::read(&p).unwrap_err().to_string();
        assert!(e.contains("l.jsonl:2"), "{e}");
        std::fs::write(&p, "").unwrap();
        assert!(LabelSet::read(&p).is_err());
    }
}
