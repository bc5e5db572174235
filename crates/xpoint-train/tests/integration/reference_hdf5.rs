//! The reference's HDF5 files as h5py writes them (`tests/fixtures/reference-hdf5`, made by its
//! `make_pairs.py` and `make_labels.py`): pair datasets with a missing thermal image and
//! `thermal_raw`, and label files with shared and per-spectrum sets, read and written back.
#![cfg(feature = "hdf5")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::PathBuf;

use hdf5_metno as h5;
use xpoint_core::testutil::project_fixtures;
use xpoint_train::config::DataConfig;
use xpoint_train::data::{open_pairs, open_pairs_with, Hdf5Pairs, ImagePair};
use xpoint_train::labels::{read_labels, write_reference_labels};

fn fixture(name: &str) -> PathBuf {
    project_fixtures().join("reference-hdf5").join(name)
}

fn raw() -> DataConfig {
    DataConfig { raw_thermal: true }
}

#[test]
fn pair_file_reads_as_the_reference_reads_it() {
    let p = fixture("pairs.h5");
    let ds = open_pairs(&p, None).unwrap();
    assert_eq!(ds.names(), ["scene_000", "scene_001", "scene_002"]);
    assert_eq!(ds.modalities(), ["optical", "thermal"]);
    let s0 = ds.load("scene_000").unwrap();
    // 72 rows × 88 columns; the dark bar of scene 0 covers rows 20..26, columns 30..70.
    assert_eq!((s0.first.width(), s0.first.height()), (88, 72));
    assert_eq!(s0.first.get(50, 22, 0), 0.05);
    assert_ne!(s0.first.get(22, 50, 0), 0.05);
    assert_ne!(s0.first.data(), s0.second.data());
    // No thermal image: the optical one in both slots.
    let s1 = ds.load("scene_001").unwrap();
    assert_eq!(s1.first, s1.second);

    // raw_thermal: `thermal_raw` (float64 in scene 0, gzip-compressed float32 in scene 2).
    let raw_ds = open_pairs_with(&p, None, &raw()).unwrap();
    assert_eq!(raw_ds.modalities(), ["optical", "thermal_raw"]);
    for name in ["scene_000", "scene_002"] {
        let (plain, r) = (ds.load(name).unwrap(), raw_ds.load(name).unwrap());
        assert_eq!(r.first, plain.first);
        let want: Vec<f32> = plain
            .second
            .data()
            .iter()
            .map(|&t| (0.8 * f64::from(t) + 0.1) as f32)
            .collect();
        assert_eq!(r.second.data(), want.as_slice(), "{name}");
    }
    let r1 = raw_ds.load("scene_001").unwrap();
    assert_eq!(r1.first, r1.second);
    // The modalities a label file records reopen the same images.
    let again = open_pairs(&p, Some(["optical", "thermal_raw"])).unwrap();
    assert_eq!(
        again.load("scene_000").unwrap(),
        raw_ds.load("scene_000").unwrap()
    );
    let e = open_pairs_with(&p, Some(["optical", "thermal"]), &raw())
        .unwrap_err()
        .to_string();
    assert!(e.contains("raw_thermal"), "{e}");
}

#[test]
fn a_missing_raw_or_plain_thermal_image_is_an_error_naming_the_group() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pairs.h5");
    let img = xpoint_core::Image::filled(4, 3, 0.5).unwrap();
    let pair = ImagePair {
        name: "s".into(),
        first: img.clone(),
        second: img,
    };
    Hdf5Pairs::create(&p, &[pair]).unwrap();
    let e = open_pairs_with(&p, None, &raw()).unwrap_err().to_string();
    assert!(
        e.contains("pairs.h5:/s") && e.contains("thermal_raw"),
        "{e}"
    );
    // And the other way round: only `thermal_raw`.
    let q = dir.path().join("raw_only.h5");
    {
        let f = h5::File::create(&q).unwrap();
        let g = f.create_group("s").unwrap();
        for key in ["optical", "thermal_raw"] {
            let ds = g.new_dataset::<f32>().shape([3, 4]).create(key).unwrap();
            ds.write_raw(&[0.5f32; 12]).unwrap();
        }
    }
    let e = open_pairs(&q, None).unwrap_err().to_string();
    assert!(
        e.contains("raw_only.h5:/s") && e.contains("data.raw_thermal"),
        "{e}"
    );
    assert!(open_pairs_with(&q, None, &raw()).is_ok());
}

#[test]
fn label_file_reads_with_rows_and_columns_in_place() {
    let set = read_labels(fixture("labels.h5")).unwrap();
    assert_eq!(set.header().modalities, ["optical", "thermal"]);
    assert!(set.header().config.is_null());
    let s0 = set.get("scene_000").unwrap();
    assert!(!s0.shared && (s0.width, s0.height) == (0, 0));
    // (row, col) → [x, y], sorted row-major.
    assert_eq!(s0.first, [[0, 0], [80, 5], [3, 10], [40, 40], [87, 71]]);
    assert_eq!(s0.second, [[75, 12], [9, 33], [1, 70]]);
    let s1 = set.get("scene_001").unwrap();
    assert!(s1.shared && s1.first == s1.second);
    assert_eq!(s1.first, [[86, 2], [30, 20], [31, 20], [72, 64]]);
    let s2 = set.get("scene_002").unwrap();
    assert!(s2.first.is_empty());
    assert_eq!(s2.second, [[77, 8], [50, 50]]);
    // Every label lies on the 88 × 72 images of the pair file; transposed, many would not.
    let ds = open_pairs(fixture("pairs.h5"), None).unwrap();
    for p in set.iter() {
        let pair = ds.load(&p.name).unwrap();
        let (w, h) = (pair.first.width() as u32, pair.first.height() as u32);
        assert!(p
            .first
            .iter()
            .chain(&p.second)
            .all(|&[x, y]| x < w && y < h));
    }
}

/// One dataset of a label file: group, name, shape and its rows, sorted.
type Entry = (String, String, Vec<usize>, Vec<[i64; 2]>);

/// Each group's datasets (checked to be int64), with their shapes and rows as a sorted set.
fn layout(path: &std::path::Path) -> Vec<Entry> {
    let f = h5::File::open(path).unwrap();
    let mut out = Vec::new();
    for g in f.member_names().unwrap() {
        let group = f.group(&g).unwrap();
        for d in group.member_names().unwrap() {
            let ds = group.dataset(&d).unwrap();
            assert!(ds.dtype().unwrap().is::<i64>(), "{g}/{d}");
            let mut rows: Vec<[i64; 2]> = ds
                .read_raw::<i64>()
                .unwrap()
                .chunks_exact(2)
                .map(|r| [r[0], r[1]])
                .collect();
            rows.sort();
            out.push((g.clone(), d, ds.shape(), rows));
        }
    }
    out
}

#[test]
fn our_writer_gives_back_the_reference_layout() {
    let src = fixture("labels.h5");
    let set = read_labels(&src).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("copy.h5");
    write_reference_labels(&out, &set).unwrap();
    assert_eq!(layout(&out), layout(&src));
    let back = read_labels(&out).unwrap();
    assert_eq!(back.header(), set.header());
    assert_eq!(
        back.iter().collect::<Vec<_>>(),
        set.iter().collect::<Vec<_>>()
    );
}
