//! Registers two images with the default classical pipeline composed in Rust, with no YAML:
//! RIFT2 keypoints and descriptors, mutual nearest neighbours and MAGSAC++. A program needs
//! the one dependency `xpoint`.

use std::path::{Path, PathBuf};

use anyhow::Context;
use xpoint::detectors::rift2::Rift2Config;
use xpoint::matchers::mnn::MnnConfig;
use xpoint::matchers::ransac::MagsacConfig;
use xpoint::registry::{DetectorConfig, MatcherConfig, RejectorConfig};
use xpoint::{BuildContext, Image, Pipeline, Registration};

/// Builds the pipeline from typed configs and registers `a` onto `b`.
pub fn register(a: &Path, b: &Path) -> anyhow::Result<Registration> {
    let ctx = BuildContext::default();
    let detector = Rift2Config::default().checked_build(&ctx)?;
    let matcher = MnnConfig::default().checked_build(&ctx)?;
    let rejector = MagsacConfig {
        threshold: 3.0,
        ..MagsacConfig::default()
    }
    .checked_build(&ctx)?;
    let pipeline = Pipeline::new(detector, matcher, rejector);
    let first = Image::load(a).with_context(|| format!("loading {}", a.display()))?;
    let second = Image::load(b).with_context(|| format!("loading {}", b.display()))?;
    Ok(pipeline.register(&first, &second)?)
}

/// The shipped infrared/optical pair.
pub fn shipped_pair() -> (PathBuf, PathBuf) {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../data/infrared-optical");
    (data.join("infrared.jpg"), data.join("optical.jpg"))
}
