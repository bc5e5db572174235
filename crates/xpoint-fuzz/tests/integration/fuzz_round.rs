//! A short seeded run of the binary: every target fuzzed, nothing found.

use std::process::Command;

#[test]
fn a_short_round_finds_nothing() {
    let artifacts = tempfile::tempdir().unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_xpoint-fuzz"))
        .args(["--seconds", "2", "--seed", "1", "--artifacts"])
        .arg(artifacts.path())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    for t in xpoint_fuzz::targets() {
        let line = err
            .lines()
            .find(|l| l.split_whitespace().next() == Some(t.name))
            .unwrap_or_else(|| panic!("no line for {}:\n{err}", t.name));
        let execs: u64 = line.split_whitespace().nth(1).unwrap().parse().unwrap();
        assert!(execs > 0, "{line}");
    }
}
