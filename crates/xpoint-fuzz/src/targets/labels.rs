//! Label files as `xpoint train`, `show-labels` and a resumed `xpoint label` read them.

use std::path::Path;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use xpoint_core::Image;
use xpoint_train::config::TrainConfig;
use xpoint_train::data::ImagePair;
use xpoint_train::labels::{LabelSet, LabelWriter};
use xpoint_train::train::SampleBuilder;

/// The pairs per file that go on to training samples (each costs a crop and a warp).
const SAMPLED_PAIRS: usize = 4;

pub(super) fn run_jsonl(_: &[u8], path: &Path) -> bool {
    let Ok(set) = LabelSet::read(path) else {
        return false;
    };
    use_labels(&set);
    // A resumed run reopens the file with the header it holds.
    let _ = LabelWriter::open(path, set.header());
    true
}

#[cfg(feature = "hdf5")]
pub(super) fn run_hdf5(_: &[u8], path: &Path) -> bool {
    let read = crate::engine::native_call(|| xpoint_train::labels::read_reference_labels(path));
    let Ok(set) = read else {
        return false;
    };
    use_labels(&set);
    true
}

/// What training does with labels: points per pair, the coverage check, and samples built
/// from a small image pair (the labels' own size is not trusted, as in training).
fn use_labels(set: &LabelSet) {
    for p in set.iter() {
        let _ = (p.first_points(), p.second_points());
    }
    let _ = set.check_covers(["a.png", "b.png"]);
    let cfg = TrainConfig {
        crop: [24, 32],
        ..TrainConfig::default()
    };
    let (Ok(builder), Ok(img)) = (
        SampleBuilder::new(&cfg, 8, true),
        Image::from_gray(40, 30, (0..1200).map(|i| (i % 7) as f32 / 7.0).collect()),
    ) else {
        return;
    };
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for labels in set.iter().take(SAMPLED_PAIRS) {
        let pair = ImagePair {
            name: labels.name.clone(),
            first: img.clone(),
            second: img.clone(),
        };
        let _ = builder.build(&pair, labels, &mut rng);
    }
}
