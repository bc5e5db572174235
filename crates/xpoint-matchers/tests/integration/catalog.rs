//! Every catalog entry of this crate parses, validates and round-trips its example YAML.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use xpoint_core::registry::{catalog, check_example};

#[test]
fn every_example_round_trips() {
    // Referencing the crate links it, and with it its inventory submissions.
    let _ = xpoint_matchers::mnn::MnnConfig::default();
    let ours = ["mnn", "ransac", "magsac"];
    let entries = catalog();
    for name in ours {
        let info = entries
            .iter()
            .find(|c| c.name == name)
            .unwrap_or_else(|| panic!("{name} is not in the catalog"));
        check_example(info).unwrap_or_else(|e| panic!("{name}: {e}"));
    }
    for info in entries {
        check_example(info).unwrap_or_else(|e| panic!("{}: {e}", info.name));
    }
}
