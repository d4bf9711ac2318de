//! The binaries under test build and start.
//!
//! Also the test target that the nested build of `src/lib.rs` names, so that cargo resolves
//! features with the dev-dependencies, as `cargo test --workspace` does: keep it small.

use std::process::Command;

/// `BIN --help` succeeds and lists `command`.
fn help_lists(bin: &std::path::Path, command: &str) {
    let out = Command::new(bin).arg("--help").output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{} --help: {out:?}", bin.display());
    assert!(text.contains(command), "{} --help: {text}", bin.display());
}

#[test]
fn shakerd_starts() {
    help_lists(system_tests::shakerd(), "check-config");
}

#[test]
fn cellsim_starts() {
    help_lists(system_tests::cellsim(), "serve");
}
