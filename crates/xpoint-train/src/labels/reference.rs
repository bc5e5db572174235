//! The reference's label HDF5 (fidelity §2.6), read into a [`LabelSet`] and written from one:
//! one group per sample named like the dataset member, with `keypoints_optical` and
//! `keypoints_thermal`, or `keypoints` shared by both, each int64 `(N, 2)` rows of `(row, col)`.
//!
//! Files we write add attributes, which the reference's readers (and h5py's `keys()`) do not
//! see: the root's [`HEADER_ATTR`] holds our header line (modalities and the `labels` config,
//! so that a resumed run can check its settings), and each group's `width` and `height` hold
//! the image size. A file without them (the reference's, MultiPoint's) reads with size 0 × 0.

use std::collections::BTreeSet;
use std::path::{Path, PathBuf};

use h5::types::VarLenUnicode;
use hdf5_metno as h5;
use xpoint_core::{Error, Result};

use super::labelset::{LabelHeader, LabelSet, PairLabels};

fn h5err(path: &Path, member: &str, e: h5::Error) -> Error {
    Error::msg(format!("{}:{member}: {e}", path.display()))
}

/// The most keypoint rows one dataset may claim (one per pixel of a 2048² image, 64 MB):
/// the shape is checked before reading, so a corrupt header cannot ask for petabytes.
const MAX_KEYPOINTS: usize = 1 << 22;

/// `(row, col)` rows as `[x, y]`, sorted row-major.
fn points(path: &Path, member: &str, ds: &h5::Dataset) -> Result<Vec<[u32; 2]>> {
    let shape = ds.shape();
    if shape.contains(&0) {
        return Ok(Vec::new());
    }
    let &[n, 2] = shape.as_slice() else {
        return Err(Error::msg(format!(
            "{}:{member}: expected (N, 2) keypoints, got shape {shape:?}",
            path.display(),
        )));
    };
    if n > MAX_KEYPOINTS {
        return Err(Error::msg(format!(
            "{}:{member}: {n} keypoints, more than the {MAX_KEYPOINTS} a label file may hold",
            path.display(),
        )));
    }
    // The conversion buffer is sized by the file's element size, which a corrupt file can
    // set to gigabytes.
    let size = ds.dtype().map_err(|e| h5err(path, member, e))?.size();
    if size > 8 {
        return Err(Error::msg(format!(
            "{}:{member}: keypoints of {size}-byte elements, expected integers of at most 8",
            path.display(),
        )));
    }
    // Data stored in place must have the size its shape and type say, inside the file:
    // libhdf5 1.10 reads out of bounds, and crashes, on a corrupt size or address.
    let bytes = (n * 2 * size) as u64;
    let in_place = matches!(
        ds.layout(),
        h5::dataset::Layout::Compact | h5::dataset::Layout::Contiguous
    );
    let file_len = std::fs::metadata(path)
        .map_err(|e| Error::io(path, e))?
        .len();
    let end = ds
        .offset()
        .map_or(0, |o| o.saturating_add(ds.storage_size()));
    if in_place && (ds.storage_size() != bytes || end > file_len) {
        return Err(Error::msg(format!(
            "{}:{member}: {} bytes of keypoint data ending at byte {end} of {file_len}, \
             {bytes} expected",
            path.display(),
            ds.storage_size(),
        )));
    }
    let raw = ds.read_raw::<i64>().map_err(|e| h5err(path, member, e))?;
    let mut out = Vec::with_capacity(raw.len() / 2);
    for rc in raw.chunks_exact(2) {
        let (Ok(row), Ok(col)) = (u32::try_from(rc[0]), u32::try_from(rc[1])) else {
            return Err(Error::msg(format!(
                "{}:{member}: keypoint ({}, {}) is out of range",
                path.display(),
                rc[0],
                rc[1]
            )));
        };
        out.push([col, row]);
    }
    out.sort_by_key(|&[x, y]| (y, x));
    Ok(out)
}

/// The root attribute holding the header line of a label file we wrote.
pub const HEADER_ATTR: &str = "xpoint_header";

/// The header line stored in `file`, or `None` for a file we did not write.
fn header_line(path: &Path, file: &h5::File) -> Result<Option<String>> {
    let names = file.attr_names().map_err(|e| h5err(path, "/", e))?;
    if !names.iter().any(|n| n == HEADER_ATTR) {
        return Ok(None);
    }
    let member = format!("/@{HEADER_ATTR}");
    let attr = file
        .attr(HEADER_ATTR)
        .map_err(|e| h5err(path, &member, e))?;
    let text: VarLenUnicode = attr.read_scalar().map_err(|e| h5err(path, &member, e))?;
    Ok(Some(text.as_str().to_string()))
}

/// A group's `width`/`height` attribute, 0 when absent.
fn size_attr(path: &Path, g: &h5::Group, name: &str, key: &str) -> Result<usize> {
    if !g
        .attr_names()
        .map_err(|e| h5err(path, name, e))?
        .iter()
        .any(|n| n == key)
    {
        return Ok(0);
    }
    let member = format!("/{name}/@{key}");
    let v: u64 = g
        .attr(key)
        .and_then(|a| a.read_scalar())
        .map_err(|e| h5err(path, &member, e))?;
    usize::try_from(v)
        .map_err(|_| Error::msg(format!("{}:{member}: {v} is too large", path.display())))
}

/// Reads a label file in the reference's layout: written by its `export_keypoints.py` (or
/// MultiPoint's), or by us. The reference stores no image size, so `width` and `height` are
/// 0, and no header: the modalities read as `optical`/`thermal` and the config as `null`.
pub fn read_reference_labels(path: impl AsRef<Path>) -> Result<LabelSet> {
    let path = path.as_ref();
    let file = h5::File::open(path).map_err(|e| h5err(path, "/", e))?;
    let header = match header_line(path, &file)? {
        Some(line) => serde_json::from_str::<LabelHeader>(&line).map_err(|e| {
            Error::msg(format!(
                "{}:/@{HEADER_ATTR}: bad header: {e}",
                path.display()
            ))
        })?,
        None => LabelHeader::new(
            ["optical".into(), "thermal".into()],
            serde_json::Value::Null,
        ),
    };
    let names = file.member_names().map_err(|e| h5err(path, "/", e))?;
    let mut pairs = Vec::with_capacity(names.len());
    for name in names {
        let g = file.group(&name).map_err(|e| h5err(path, &name, e))?;
        let read = |key: &str| {
            let member = format!("/{name}/{key}");
            let ds = g.dataset(key).map_err(|e| h5err(path, &member, e))?;
            points(path, &member, &ds)
        };
        let (shared, first, second) = if g.link_exists("keypoints_optical") {
            (
                false,
                read("keypoints_optical")?,
                read("keypoints_thermal")?,
            )
        } else {
            let k = read("keypoints")?;
            (true, k.clone(), k)
        };
        let width = size_attr(path, &g, &name, "width")?;
        let height = size_attr(path, &g, &name, "height")?;
        pairs.push(PairLabels {
            name,
            width,
            height,
            shared,
            first,
            second,
        });
    }
    LabelSet::from_pairs(header, pairs)
}

/// The names of the pairs in a label file we wrote for `header`; an error for a file made
/// with other settings, or not by us (adding to it would mix settings in one file).
pub fn existing_names(path: &Path, header: &LabelHeader) -> Result<BTreeSet<String>> {
    let line = header_text(header)?;
    let file = h5::File::open(path).map_err(|e| h5err(path, "/", e))?;
    match header_line(path, &file)? {
        None => Err(Error::msg(format!(
            "label file {} was not written by `xpoint label` (no {HEADER_ATTR} attribute); \
             write to a new file",
            path.display()
        ))),
        Some(have) if have != line => Err(Error::msg(format!(
            "label file {} was made with other settings or modalities; \
             write to a new file or remove it (its header: {have}; now: {line})",
            path.display()
        ))),
        Some(_) => Ok(file
            .member_names()
            .map_err(|e| h5err(path, "/", e))?
            .into_iter()
            .collect()),
    }
}

fn header_text(header: &LabelHeader) -> Result<String> {
    serde_json::to_string(header)
        .map_err(|e| Error::msg(format!("cannot encode label header: {e}")))
}

/// Writes pairs as groups of a label file in the reference's layout.
#[derive(Debug)]
pub struct ReferenceLabelWriter {
    path: PathBuf,
    file: h5::File,
}

impl ReferenceLabelWriter {
    /// A new file at `path` (replacing any) holding `header`.
    pub fn create(path: impl AsRef<Path>, header: &LabelHeader) -> Result<Self> {
        let path = path.as_ref();
        let file = h5::File::create(path).map_err(|e| h5err(path, "/", e))?;
        let member = format!("/@{HEADER_ATTR}");
        let text: VarLenUnicode = header_text(header)?
            .parse()
            .map_err(|e| Error::msg(format!("{}:{member}: {e}", path.display())))?;
        file.new_attr::<VarLenUnicode>()
            .create(HEADER_ATTR)
            .and_then(|a| a.write_scalar(&text))
            .map_err(|e| h5err(path, &member, e))?;
        Ok(ReferenceLabelWriter {
            path: path.to_path_buf(),
            file,
        })
    }

    /// The existing file at `path`, to add pairs to.
    pub fn append(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let file = h5::File::open_rw(path).map_err(|e| h5err(path, "/", e))?;
        Ok(ReferenceLabelWriter {
            path: path.to_path_buf(),
            file,
        })
    }

    /// True when the file has a group `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.file.link_exists(name)
    }

    /// Adds one pair's group: `keypoints` for a shared set, else `keypoints_optical` and
    /// `keypoints_thermal` (first and second modality), int64 `(N, 2)` rows of `(row, col)`.
    pub fn write(&mut self, labels: &PairLabels) -> Result<()> {
        let (path, name) = (&self.path, &labels.name);
        let g = self
            .file
            .create_group(name)
            .map_err(|e| h5err(path, name, e))?;
        let sets: &[(&str, &[[u32; 2]])] = if labels.shared {
            &[("keypoints", &labels.first)]
        } else {
            &[
                ("keypoints_optical", &labels.first),
                ("keypoints_thermal", &labels.second),
            ]
        };
        for &(key, points) in sets {
            let member = format!("/{name}/{key}");
            let rows: Vec<i64> = points
                .iter()
                .flat_map(|&[x, y]| [i64::from(y), i64::from(x)])
                .collect();
            let ds = g
                .new_dataset::<i64>()
                .shape([points.len(), 2])
                .create(key)
                .map_err(|e| h5err(path, &member, e))?;
            if !rows.is_empty() {
                ds.write_raw(&rows).map_err(|e| h5err(path, &member, e))?;
            }
        }
        for (key, v) in [("width", labels.width), ("height", labels.height)] {
            let member = format!("/{name}/@{key}");
            g.new_attr::<u64>()
                .create(key)
                .and_then(|a| a.write_scalar(&(v as u64)))
                .map_err(|e| h5err(path, &member, e))?;
        }
        Ok(())
    }

    /// Flushes and closes the file.
    pub fn finish(self) -> Result<()> {
        self.file.flush().map_err(|e| h5err(&self.path, "/", e))?;
        self.file.close().map_err(|e| h5err(&self.path, "/", e))
    }
}

/// Writes `set` to `path` in the reference's layout, atomically.
pub fn write_reference_labels(path: impl AsRef<Path>, set: &LabelSet) -> Result<()> {
    xpoint_core::io::write_atomic_to_path(path, |tmp| {
        let mut w = ReferenceLabelWriter::create(tmp, set.header())?;
        for p in set.iter() {
            w.write(p)?;
        }
        w.finish()
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reads_both_layouts() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("labels.hdf5");
        {
            let f = h5::File::create(&p).unwrap();
            let g = f.create_group("a.png").unwrap();
            for (key, rows) in [
                ("keypoints_optical", vec![5i64, 2, 1, 3]),
                ("keypoints_thermal", vec![0, 0]),
            ] {
                let n = rows.len() / 2;
                let ds = g.new_dataset::<i64>().shape([n, 2]).create(key).unwrap();
                ds.write_raw(&rows).unwrap();
            }
            let g = f.create_group("b.png").unwrap();
            let ds = g
                .new_dataset::<i64>()
                .shape([1, 2])
                .create("keypoints")
                .unwrap();
            ds.write_raw(&[7i64, 9]).unwrap();
        }
        let set = read_reference_labels(&p).unwrap();
        let a = set.get("a.png").unwrap();
        assert_eq!(a.first, vec![[3, 1], [2, 5]]);
        assert_eq!(a.second, vec![[0, 0]]);
        let b = set.get("b.png").unwrap();
        assert!(b.shared && b.first == vec![[9, 7]] && b.second == b.first);
    }

    fn sample_set() -> LabelSet {
        let pair =
            |name: &str, shared: bool, first: Vec<[u32; 2]>, second: Vec<[u32; 2]>| PairLabels {
                name: name.into(),
                width: 40,
                height: 30,
                shared,
                first,
                second,
            };
        let header = LabelHeader::new(["vis".into(), "ir".into()], serde_json::json!({"seed": 3}));
        let pts = vec![[1, 0], [35, 2], [4, 29]];
        LabelSet::from_pairs(
            header,
            [
                pair("x.png", true, pts.clone(), pts.clone()),
                pair("y.png", false, pts, vec![]),
            ],
        )
        .unwrap()
    }

    #[test]
    fn written_files_read_back_and_have_the_reference_layout() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("labels.h5");
        let set = sample_set();
        write_reference_labels(&p, &set).unwrap();
        let back = read_reference_labels(&p).unwrap();
        assert_eq!(back.header(), set.header());
        assert_eq!(
            back.iter().collect::<Vec<_>>(),
            set.iter().collect::<Vec<_>>()
        );
        // What h5py and the reference's ImagePairDataset see: int64 (N, 2) rows of (row, col).
        let f = h5::File::open(&p).unwrap();
        assert_eq!(f.member_names().unwrap(), ["x.png", "y.png"]);
        let x = f.group("x.png").unwrap();
        assert_eq!(x.member_names().unwrap(), ["keypoints"]);
        let ds = x.dataset("keypoints").unwrap();
        assert!(ds.dtype().unwrap().is::<i64>());
        assert_eq!(ds.shape(), [3, 2]);
        assert_eq!(ds.read_raw::<i64>().unwrap(), [0, 1, 2, 35, 29, 4]);
        let y = f.group("y.png").unwrap();
        assert_eq!(
            y.member_names().unwrap(),
            ["keypoints_optical", "keypoints_thermal"]
        );
        let empty = y.dataset("keypoints_thermal").unwrap();
        assert!(empty.dtype().unwrap().is::<i64>());
        assert_eq!(empty.shape(), [0, 2]);
    }

    #[test]
    fn existing_names_check_the_header() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("labels.h5");
        let set = sample_set();
        write_reference_labels(&p, &set).unwrap();
        let names = existing_names(&p, set.header()).unwrap();
        assert_eq!(names.into_iter().collect::<Vec<_>>(), ["x.png", "y.png"]);
        let other = LabelHeader::new(["vis".into(), "ir".into()], serde_json::json!({"seed": 4}));
        let e = existing_names(&p, &other).unwrap_err().to_string();
        assert!(
            e.contains("labels.h5") && e.contains("other settings"),
            "{e}"
        );
        // A file of the reference's (no header attribute) is not added to.
        let q = dir.path().join("theirs.h5");
        h5::File::create(&q).unwrap().create_group("a.png").unwrap();
        let e = existing_names(&q, set.header()).unwrap_err().to_string();
        assert!(e.contains("theirs.h5") && e.contains(HEADER_ATTR), "{e}");
    }
}
