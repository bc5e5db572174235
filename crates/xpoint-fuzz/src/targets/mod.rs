//! The targets: each reads its input file with the entry point the `xpoint` binary uses.

mod benchmark;
mod checkpoint;
mod config;
mod image;
mod labels;
mod test_set;

use std::path::Path;

use crate::{Format, Target};

pub use test_set::{ramp, Ramps};

/// For targets whose input refers to no other file.
fn no_setup(_: &Path) -> std::io::Result<()> {
    Ok(())
}

pub(crate) fn all() -> Vec<Target> {
    let mut all = vec![
        Target {
            name: "image",
            about: "PNG, JPEG, TIFF, BMP: Image::dimensions, Image::load_within (refuse and shrink)",
            file_name: "input",
            format: Format::Image,
            native: None,
            setup: no_setup,
            run: image::run,
        },
        Target {
            name: "config",
            about: "experiment YAML: ExperimentConfig::from_file, resolved config read back, pipeline built",
            file_name: "config.yaml",
            format: Format::Text,
            native: None,
            setup: no_setup,
            run: config::run,
        },
        Target {
            name: "checkpoint-pth",
            about: "torch.save zip: read_checkpoint, map_names with every key table, import_into",
            file_name: "input.pth",
            format: Format::Zip,
            native: None,
            setup: no_setup,
            run: checkpoint::run,
        },
        Target {
            name: "checkpoint-safetensors",
            about: "safetensors: read_checkpoint, map_names with every key table, import_into",
            file_name: "input.safetensors",
            format: Format::Safetensors,
            native: None,
            setup: no_setup,
            run: checkpoint::run,
        },
        Target {
            name: "labels-jsonl",
            about: "label file (JSON lines): LabelSet::read, points, check_covers",
            file_name: "labels.jsonl",
            format: Format::Text,
            native: None,
            setup: no_setup,
            run: labels::run_jsonl,
        },
    ];
    #[cfg(feature = "hdf5")]
    all.push(Target {
        name: "labels-hdf5",
        about: "the reference's label HDF5: read_reference_labels",
        file_name: "labels.hdf5",
        format: Format::Binary,
        native: Some("libhdf5"),
        setup: no_setup,
        run: labels::run_hdf5,
    });
    all.extend([
        Target {
            name: "test-set",
            about: "make-test-set output: TestSet::load, every pair materialised from a small dataset",
            file_name: "test_set.json",
            format: Format::Text,
            native: None,
            setup: no_setup,
            run: test_set::run,
        },
        Target {
            name: "benchmark",
            about: "make-benchmark pairs.json: Benchmark::load, evaluate_benchmark with stub components",
            file_name: "pairs.json",
            format: Format::Text,
            native: None,
            setup: benchmark::setup,
            run: benchmark::run,
        },
    ]);
    all
}
