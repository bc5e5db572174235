//! The reference's label HDF5 (fidelity §2.6), read into a [`LabelSet`]: one group per sample with
//! `keypoints_optical` and `keypoints_thermal`, or `keypoints` shared by both, each int64
//! `(N, 2)` rows of `(row, col)`.

use std::path::Path;

use hdf5_metno as h5;
use xpoint_core::{Error, Result};

use super::labelset::{LabelHeader, LabelSet, PairLabels};

fn h5err(path: &Path, member: &str, e: h5::Error) -> Error {
    Error::msg(format!("{}:{member}: {e}", path.display()))
}

/// `(row, col)` rows as `[x, y]`, sorted row-major.
fn points(path: &Path, member: &str, ds: &h5::Dataset) -> Result<Vec<[u32; 2]>> {
    let raw = ds.read_raw::<i64>().map_err(|e| h5err(path, member, e))?;
    if raw.is_empty() {
        return Ok(Vec::new());
    }
    if !matches!(ds.shape().as_slice(), [_, 2]) {
        return Err(Error::msg(format!(
            "{}:{member}: expected (N, 2) keypoints, got shape {:?}",
            path.display(),
            ds.shape()
        )));
    }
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

/// Reads a label file written by the reference's `export_keypoints.py`. The image size is not
/// stored there, so `width` and `height` are 0; the header records the modalities as
/// `optical`/`thermal` and the config as `null`.
pub fn read_reference_labels(path: impl AsRef<Path>) -> Result<LabelSet> {
    let path = path.as_ref();
    let file = h5::File::open(path).map_err(|e| h5err(path, "/", e))?;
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
        pairs.push(PairLabels {
            name,
            width: 0,
            height: 0,
            shared,
            first,
            second,
        });
    }
    let header = LabelHeader::new(
        ["optical".into(), "thermal".into()],
        serde_json::Value::Null,
    );
    LabelSet::from_pairs(header, pairs)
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
}
