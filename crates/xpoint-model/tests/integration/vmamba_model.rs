//! The whole XPoint model on a small VMamba encoder against the reference (fixture
//! `networks/xpoint_vmamba_small`): features, logits, descriptors and probabilities of both
//! spectra, with the reference's weights.
#![allow(clippy::unwrap_used)]

use xpoint_core::BuildContext;
use xpoint_model::{ModelConfig, XPointModel};
use xpoint_nn::Mode;

use crate::common::{load, max_abs, networks};

const MODEL: &str = "
encoder: { type: vmamba, embed_dim: 16, depths: [2, 2, 2, 2] }
heads:
  interest_point: { type: cell65 }
  descriptor: { type: dense }
";

#[test]
fn whole_model_matches_reference_fixture() {
    let Some(dir) = networks("vmamba model parity") else {
        return;
    };
    let dir = dir.join("xpoint_vmamba_small");
    // The `model:` section of an experiment file.
    let cfg: ModelConfig = serde_yaml_ng::from_str(MODEL).unwrap();
    let model = XPointModel::build(&cfg, &BuildContext::default()).unwrap();
    model
        .load_weights(&dir.join("weights.safetensors"))
        .unwrap();
    let io = load(dir.join("io.safetensors"));
    for s in ["optical", "thermal"] {
        let input = format!("input.{s}");
        let x = io[&input].repeat((1, 3, 1, 1)).unwrap();
        let out = model.forward_t(&x, Mode::Eval).unwrap();
        let prob = model.probabilities(&out.logits).unwrap();
        let want_prob = &io[&format!("{s}.prob")];
        for (name, got, want, tol) in [
            (
                "encoder_output",
                &out.features,
                &io[&format!("{s}.encoder_output")],
                1e-4,
            ),
            ("logits", &out.logits, &io[&format!("{s}.logits")], 1e-4),
            ("desc", &out.descriptors, &io[&format!("{s}.desc")], 2e-5),
            (
                "prob",
                &prob.reshape(want_prob.shape()).unwrap(),
                want_prob,
                1e-6,
            ),
        ] {
            let d = max_abs(got, want);
            println!("{s}.{name}: max |Δ| = {d:e}");
            assert!(d <= tol, "{s}.{name}: {d}");
        }
    }
}
