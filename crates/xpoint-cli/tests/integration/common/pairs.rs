//! Small datasets for the binary's tests: RoadScene pairs copied to a folder, and labels.

use std::path::Path;

/// The first `n` RoadScene training pairs (sorted by name), copied to `dir/data`.
pub fn copy_pairs(shared: &Path, dir: &Path, n: usize) -> Vec<String> {
    let src = shared.join("data/roadscene/train");
    let mut names: Vec<String> = std::fs::read_dir(src.join("vis"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    names.truncate(n);
    for m in ["vis", "ir"] {
        std::fs::create_dir_all(dir.join("data").join(m)).unwrap();
        for name in &names {
            std::fs::copy(src.join(m).join(name), dir.join("data").join(m).join(name)).unwrap();
        }
    }
    names
}

/// Synthetic labels of the pairs in `dir/data` at `dir/labels.jsonl`, as train.rs makes them.
pub fn synthetic_labels(dir: &Path, names: &[String]) {
    let mut out = vec![
        r#"{"format":"xpoint-labels","version":1,"modalities":["vis","ir"],"config":null}"#
            .to_string(),
    ];
    for (k, n) in names.iter().enumerate() {
        let img = image::open(dir.join("data/vis").join(n)).unwrap();
        let (w, h) = (img.width(), img.height());
        let pts: Vec<[u32; 2]> = (0..80u32)
            .map(|i| [(i * 37 + k as u32 * 5) % w, (i * 53 + k as u32 * 3) % h])
            .collect();
        let p = serde_json::to_string(&pts).unwrap();
        out.push(format!(
            r#"{{"name":"{n}","width":{w},"height":{h},"shared":true,"first":{p},"second":{p}}}"#
        ));
    }
    std::fs::write(dir.join("labels.jsonl"), out.join("\n") + "\n").unwrap();
}
