//! Label counts per rule on the aligned thermal/optical sample, with RIFT2 and the shipped
//! export settings (10 views). The paper's qualitative comparison orders them proposed window
//! ≥ window ≥ Gaussian product; window ≥ Gaussian holds here, proposed ≥ window cannot with the
//! rules as the reference writes them (fidelity §2.4): per view the binary rule scores 1 wherever
//! the weighted rule scores A·S_B > 0, and A·S_B ≤ 1 almost everywhere, so the binary map
//! dominates the weighted one pixel by pixel and keeps more peaks above the threshold. With the
//! paper's 100 views the proposed rule gives 739/738 labels (python_compat RIFT2), close to the
//! paper's 754/739 for it, while the binary window gives 1004/1022 (the paper: 546/544).

// Tests may panic on failure, helpers included.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::HashMap;
use std::sync::Mutex;

use xpoint_core::registry::{BuildContext, DetectorConfig};
use xpoint_core::{Detector, Features, Image, Result};
use xpoint_detectors as _;
use xpoint_train::config::LabelsConfig;
use xpoint_train::labels::{pair_rng, AdaptationSettings, HomographicAdaptation};

/// Runs the inner detector once per distinct image: the three rules see the same views.
#[derive(Debug)]
struct Cached {
    inner: Box<dyn Detector>,
    seen: Mutex<HashMap<(usize, usize, u64), Features>>,
}

impl Detector for Cached {
    fn detect(&self, image: &Image) -> Result<Features> {
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for v in image.data() {
            h = (h ^ u64::from(v.to_bits())).wrapping_mul(0x0100_0000_01b3);
        }
        let key = (image.width(), image.height(), h);
        if let Some(f) = self.seen.lock().unwrap().get(&key) {
            return Ok(f.clone());
        }
        let f = self.inner.detect(image)?;
        self.seen.lock().unwrap().insert(key, f.clone());
        Ok(f)
    }
}

#[test]
fn label_counts_per_rule_on_the_thermal_optical_sample() {
    let Some(shared) = xpoint_core::testutil::shared_dir("ordering") else {
        return;
    };
    let dir = shared.join("data/samples/thermal-optical-mp");
    let a = Image::load_gray(dir.join("pair1.png")).unwrap();
    let b = Image::load_gray(dir.join("pair2.png")).unwrap();
    let ctx = BuildContext::default();
    let rift2: Box<dyn DetectorConfig> = serde_yaml_ng::from_str("type: rift2").unwrap();
    let detector = std::sync::Arc::new(Cached {
        inner: rift2.build(&ctx).unwrap(),
        seen: Mutex::default(),
    });
    let mut counts = Vec::new();
    for rule in ["gaussian_product", "window", "proposed_window"] {
        let yaml = format!("detector: {{ type: rift2 }}\nacceptance: {{ type: {rule} }}\n");
        let cfg: LabelsConfig = serde_yaml_ng::from_str(&yaml).unwrap();
        let ha = HomographicAdaptation::new(
            Box::new(Shared(detector.clone())),
            cfg.acceptance.build(&ctx).unwrap(),
            AdaptationSettings::from_config(&cfg),
        )
        .unwrap();
        let l = ha
            .label("pair", &a, &b, &mut pair_rng(cfg.seed, "pair1.png"))
            .unwrap();
        eprintln!(
            "{rule}: {} / {} labels (first / second)",
            l.first.len(),
            l.second.len()
        );
        counts.push((l.first.len(), l.second.len()));
    }
    let [g, w, p] = [counts[0], counts[1], counts[2]];
    assert!(g.0 > 0 && p.0 > 0 && p.1 > 0, "{counts:?}");
    assert!(w.0 >= g.0 && w.1 >= g.1, "window < gaussian: {counts:?}");
    // The paper shows proposed ≥ window; the reference's rules as specified (fidelity §2.4) give
    // the opposite here (575/573 vs 698/716): the binary rule turns every positive product,
    // even a bilinear tail of a partner at the window's edge, into a full 1, so its support is
    // a superset of the weighted rule's, whose small products fall under the threshold.
    assert!(
        w.0 >= p.0 && w.1 >= p.1,
        "binary window < proposed: {counts:?}"
    );
}

#[derive(Debug)]
struct Shared(std::sync::Arc<Cached>);

impl Detector for Shared {
    fn detect(&self, image: &Image) -> Result<Features> {
        self.0.detect(image)
    }
}
