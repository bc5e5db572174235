//! Registers two images with the default classical pipeline composed in Rust, with no YAML:
//! RIFT2 keypoints and descriptors, mutual nearest neighbours and MAGSAC++.
//!
//! ```sh
//! cargo run --release -p xpoint-tests --example register_pair -- A.png B.png
//! ```
//! Without arguments it registers the shipped infrared/optical pair.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::{Path, PathBuf};

use anyhow::Context;
use xpoint_core::pipeline::{Pipeline, Registration};
use xpoint_core::registry::{DetectorConfig, MatcherConfig, RejectorConfig};
use xpoint_core::{BuildContext, Image};
use xpoint_detectors::rift2::Rift2Config;
use xpoint_matchers::mnn::MnnConfig;
use xpoint_matchers::ransac::MagsacConfig;

/// Builds the pipeline from typed configs and registers `a` onto `b`.
pub fn register(a: &Path, b: &Path) -> anyhow::Result<Registration> {
    let ctx = BuildContext::default();
    let detector = Rift2Config::default().build(&ctx)?;
    let matcher = MnnConfig::default().build(&ctx)?;
    let rejector = MagsacConfig {
        threshold: 3.0,
        ..MagsacConfig::default()
    }
    .build(&ctx)?;
    let pipeline = Pipeline::new(detector, matcher, rejector);
    let first = Image::load(a).with_context(|| format!("loading {}", a.display()))?;
    let second = Image::load(b).with_context(|| format!("loading {}", b.display()))?;
    Ok(pipeline.register(&first, &second)?)
}

/// The shipped pair, relative to this package.
pub fn shipped_pair() -> (PathBuf, PathBuf) {
    let data = Path::new(env!("CARGO_MANIFEST_DIR")).join("../data/infrared-optical");
    (data.join("infrared.jpg"), data.join("optical.jpg"))
}

#[allow(dead_code)]
fn main() -> anyhow::Result<()> {
    let args: Vec<PathBuf> = std::env::args_os().skip(1).map(PathBuf::from).collect();
    let (a, b) = match args.as_slice() {
        [a, b] => (a.clone(), b.clone()),
        [] => shipped_pair(),
        _ => anyhow::bail!("usage: register_pair [A B]"),
    };
    let reg = register(&a, &b)?;
    println!(
        "keypoints: {} / {}, matches: {}, inliers: {}",
        reg.first.len(),
        reg.second.len(),
        reg.matches.len(),
        reg.estimate.num_inliers()
    );
    match reg.homography() {
        Some(h) => println!("H (A -> B): {:?}", h.to_rows()),
        None => println!(
            "no homography: {}",
            reg.estimate.reason.as_deref().unwrap_or("unknown")
        ),
    }
    Ok(())
}
