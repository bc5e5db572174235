//! `xpoint convert` on the committed PyTorch training checkpoint: the written safetensors file
//! reads back with our names and the same values; bad arguments fail with a message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use xpoint_core::checkpoint::read_checkpoint;

fn xpoint(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_xpoint"))
        .args(args)
        .output()
        .expect("run xpoint")
}

fn text(o: &Output) -> String {
    format!(
        "{}{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../tests/fixtures/pth")
        .join(name)
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn converts_a_training_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sub/model.safetensors");
    let input = fixture("checkpoint.pth");
    let o = xpoint(&["convert", s(&input), s(&out), "--table", "xpoint"]);
    let t = text(&o);
    assert!(o.status.success(), "{t}");
    assert!(
        t.contains("model_state_dict") && t.contains("6 loaded"),
        "{t}"
    );
    assert!(t.contains("skipped: encoder.3.num_batches_tracked"), "{t}");

    let back = read_checkpoint(&out).unwrap();
    let src = read_checkpoint(&input).unwrap();
    assert_eq!(back.tensors.len(), 6);
    assert!(back.skipped.is_empty());
    for (name, t) in &src.tensors {
        let got = back.get(name).unwrap();
        assert_eq!(got.dims(), t.dims(), "{name}");
        let a = got.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(
            a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()),
            "{name}"
        );
    }
    let leftovers = std::fs::read_dir(out.parent().unwrap()).unwrap().count();
    assert_eq!(leftovers, 1, "temporary file left behind");

    // The DataParallel state dict loses its `module.` prefixes.
    let out2 = dir.path().join("sd.safetensors");
    let o = xpoint(&["convert", s(&fixture("state_dict.pth")), s(&out2)]);
    assert!(o.status.success(), "{}", text(&o));
    let back = read_checkpoint(&out2).unwrap();
    assert!(back.get("encoder.1.weight").is_some());
    assert!(back.tensors.iter().all(|(n, _)| !n.starts_with("module.")));
}

#[test]
fn bad_arguments_fail_with_a_message() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.safetensors");
    let input = fixture("checkpoint.pth");
    let o = xpoint(&["convert", s(&input), s(&out), "--table", "resnet"]);
    assert!(
        !o.status.success() && text(&o).contains("xpoint"),
        "{}",
        text(&o)
    );
    let o = xpoint(&["convert", s(&input), s(&dir.path().join("o.pth"))]);
    assert!(
        !o.status.success() && text(&o).contains("safetensors"),
        "{}",
        text(&o)
    );
    let missing = dir.path().join("absent.pth");
    let o = xpoint(&["convert", s(&missing), s(&out)]);
    assert!(
        !o.status.success() && text(&o).contains("absent.pth"),
        "{}",
        text(&o)
    );
    assert!(!out.exists());
}
