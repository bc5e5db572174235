//! `xpoint convert` on the committed PyTorch training checkpoint: the written safetensors file
//! reads back with our names and the same values; bad arguments fail with a message.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use crate::common;

use common::{s, text, xpoint};

use std::path::{Path, PathBuf};

use xpoint_nn::checkpoint::read_checkpoint;

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../tests/fixtures/pth")
        .join(name)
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

#[test]
fn converts_into_the_model_of_a_config() {
    let Some(shared) = xpoint_core::testutil::shared_dir("convert --config") else {
        return;
    };
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let cfg = root.join("configs/xpoint-cnn.yaml");
    let weights = shared.join("fixtures/networks/xpoint_cnn/weights.safetensors");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cnn.safetensors");
    let o = xpoint(&["convert", s(&weights), s(&out), "--config", s(&cfg)]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("missing 0") || text(&o).contains("0 missing"),
        "{}",
        text(&o)
    );
    // Exactly the model's variables, with the reference's values.
    let got = read_checkpoint(&out).unwrap();
    let want = read_checkpoint(&weights).unwrap();
    let want_names: Vec<&String> = want
        .tensors
        .iter()
        .map(|(n, _)| n)
        .filter(|n| !n.ends_with("num_batches_tracked"))
        .collect();
    assert_eq!(
        got.tensors.iter().map(|(n, _)| n).collect::<Vec<_>>(),
        want_names
    );
    let a = got.get("encoder.1.weight").unwrap().flatten_all().unwrap();
    let b = want.get("encoder.1.weight").unwrap().flatten_all().unwrap();
    assert_eq!(a.to_vec1::<f32>().unwrap(), b.to_vec1::<f32>().unwrap());

    // A partial checkpoint names what the model lacks and writes nothing.
    let partial = dir.path().join("partial.safetensors");
    let o = xpoint(&[
        "convert",
        s(&fixture("checkpoint.pth")),
        s(&partial),
        "--config",
        s(&cfg),
    ]);
    assert!(!o.status.success());
    assert!(text(&o).contains("lacks"), "{}", text(&o));
    assert!(!partial.exists());

    // The shared-encoder weights into a model with an encoder per spectrum: the error says
    // which layout the checkpoint has and which key to change.
    let multi = dir.path().join("multi.yaml");
    let yaml = std::fs::read_to_string(&cfg).unwrap();
    let yaml = yaml.replacen("model:\n", "model:\n  multispectral: true\n", 1);
    assert!(yaml.contains("multispectral: true"), "{yaml}");
    std::fs::write(&multi, yaml).unwrap();
    let o = xpoint(&["convert", s(&weights), s(&partial), "--config", s(&multi)]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("lacks") && text(&o).contains("`model.multispectral: false`"),
        "{}",
        text(&o)
    );
    assert!(!partial.exists());
}
