//! Pair datasets: the folder layout and the reference's HDF5 files, with their errors.

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::Image;
use xpoint_train::data::{open_pairs, FolderPairs, PairDataset};
#[cfg(feature = "hdf5")]
use xpoint_train::data::{Hdf5Pairs, ImagePair};

fn save(dir: &std::path::Path, rel: &str, w: usize, h: usize, v: f32) {
    let p = dir.join(rel);
    std::fs::create_dir_all(p.parent().unwrap()).unwrap();
    Image::filled(w, h, v).unwrap().save_png(&p).unwrap();
}

#[test]
fn folder_pairs_are_matched_by_name() {
    let dir = tempfile::tempdir().unwrap();
    save(dir.path(), "vis/b.png", 8, 6, 0.2);
    save(dir.path(), "ir/b.png", 8, 6, 0.8);
    save(dir.path(), "vis/a.png", 5, 4, 0.2);
    save(dir.path(), "ir/a.png", 5, 4, 0.8);
    std::fs::write(dir.path().join("vis/notes.txt"), "not an image").unwrap();
    let ds = open_pairs(dir.path(), None).unwrap();
    assert_eq!(ds.names(), ["a.png", "b.png"]);
    assert_eq!(ds.modalities(), ["vis".to_string(), "ir".to_string()]);
    let p = ds.load("b.png").unwrap();
    assert_eq!(
        (p.first.width(), p.first.height(), p.first.channels()),
        (8, 6, 1)
    );
    assert!((p.second.data()[0] - 0.8).abs() < 0.01);
    assert!(ds.load("zzz.png").is_err());
    // Explicit modalities swap the slots.
    let swapped = FolderPairs::open(dir.path(), Some(["ir", "vis"])).unwrap();
    assert!(swapped.load("a.png").unwrap().first.data()[0] > 0.5);
}

#[test]
fn missing_partner_and_size_mismatch_name_both_files() {
    let dir = tempfile::tempdir().unwrap();
    save(dir.path(), "optical/x.png", 8, 6, 0.2);
    save(dir.path(), "thermal/x.png", 8, 6, 0.2);
    save(dir.path(), "optical/only.png", 8, 6, 0.2);
    let e = open_pairs(dir.path(), None).unwrap_err().to_string();
    assert!(
        e.contains("optical/only.png") && e.contains("thermal/only.png"),
        "{e}"
    );
    save(dir.path(), "thermal/only.png", 9, 6, 0.2);
    let e = open_pairs(dir.path(), None).unwrap_err().to_string();
    assert!(
        e.contains("optical/only.png") && e.contains("thermal/only.png") && e.contains("9x6"),
        "{e}"
    );
    let empty = tempfile::tempdir().unwrap();
    assert!(open_pairs(empty.path(), None)
        .unwrap_err()
        .to_string()
        .contains("no modality folders"));
}

/// Without the `hdf5` feature, an HDF5 dataset is a clear error naming the file and the fix.
#[cfg(not(feature = "hdf5"))]
#[test]
fn hdf5_without_the_feature_says_how_to_rebuild() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pairs.h5");
    std::fs::write(&p, b"not read").unwrap();
    let e = open_pairs(&p, None).unwrap_err().to_string();
    assert!(e.contains("pairs.h5") && e.contains("hdf5"), "{e}");
}

#[cfg(feature = "hdf5")]
#[test]
fn hdf5_round_trip_and_checks() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("pairs.hdf5");
    let img = |w, h, v| Image::filled(w, h, v).unwrap();
    let pairs = vec![
        ImagePair {
            name: "s1".into(),
            first: img(6, 4, 0.25),
            second: img(6, 4, 0.75),
        },
        ImagePair {
            name: "s0".into(),
            first: img(3, 5, 0.5),
            second: img(3, 5, 0.5),
        },
    ];
    Hdf5Pairs::create(&p, &pairs).unwrap();
    let ds = open_pairs(&p, None).unwrap();
    assert_eq!(ds.names(), ["s0", "s1"]);
    assert_eq!(ds.load("s1").unwrap(), pairs[0]);
    assert!(open_pairs(&p, Some(["vis", "ir"])).is_err());
    let bad = dir.path().join("bad.h5");
    Hdf5Pairs::create(
        &bad,
        &[ImagePair {
            name: "m".into(),
            first: img(6, 4, 0.1),
            second: img(6, 5, 0.1),
        }],
    )
    .unwrap();
    let e = open_pairs(&bad, None).unwrap_err().to_string();
    assert!(e.contains("/m/optical") && e.contains("/m/thermal"), "{e}");
}
