//! Every seed and every regression input through its target (a panic fails the test), and
//! the seeds checked to be files the entry points accept, so that fuzzing starts deep.

use std::time::{Duration, Instant};

use xpoint_fuzz::engine::Scratch;
use xpoint_fuzz::{crate_dir, inputs_in, targets};

/// Runs every input of `folder`, each within the fuzzer's time limit; returns how many.
fn replay(folder: &str) -> usize {
    let mut n = 0;
    for target in targets() {
        let scratch = Scratch::temporary(&target).unwrap();
        for (path, bytes) in inputs_in(&crate_dir().join(folder), target.name).unwrap() {
            eprintln!("{}: {}", target.name, path.display());
            let t0 = Instant::now();
            scratch.run(&target, &bytes).unwrap();
            let took = t0.elapsed();
            assert!(
                took < Duration::from_secs(10),
                "{}: {took:?}",
                path.display()
            );
            n += 1;
        }
    }
    n
}

#[test]
fn regressions_do_not_panic() {
    replay("regressions");
}

#[test]
fn seeds_do_not_panic() {
    assert!(replay("corpus") > 20);
}

#[test]
fn every_target_has_seeds_its_reader_accepts() {
    let corpus = crate_dir().join("corpus");
    for target in targets() {
        let seeds = inputs_in(&corpus, target.name).unwrap();
        assert!(!seeds.is_empty(), "{}: no seeds", target.name);
        let scratch = Scratch::temporary(&target).unwrap();
        for (path, bytes) in seeds {
            let accepted = scratch.run(&target, &bytes).unwrap();
            assert!(accepted, "{}: {} is refused", target.name, path.display());
        }
    }
}

#[test]
fn seeds_are_small() {
    let mut total = 0;
    for target in targets() {
        for (path, bytes) in inputs_in(&crate_dir().join("corpus"), target.name).unwrap() {
            assert!(
                bytes.len() <= 10 << 10,
                "{}: {} bytes",
                path.display(),
                bytes.len()
            );
            total += bytes.len();
        }
    }
    assert!(total < 256 << 10, "{total} bytes of seeds");
}
