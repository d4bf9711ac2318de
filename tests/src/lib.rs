//! The system tests of shakerd run the workspace's real binaries, `shakerd` (package `daemon`)
//! and `cellsim` (package `sim-plant`). Cargo names only a package's own binaries to its
//! tests (`CARGO_BIN_EXE_*`), so this crate builds them with cargo itself (through
//! `escargot`), once per test process, and hands out their paths.
//!
//! The nested build is
//! `cargo build --workspace --bin shakerd --bin cellsim --test binaries --profile test`:
//!
//! - the profile is the tests' own, `test` (opt-level 2, see the workspace's `Cargo.toml`),
//!   or `release` under `cargo test --release`; a dev-profile `shakerd` would be too slow for
//!   the MD plant and trip its 1 s watchdog;
//! - `--workspace` with a test target (the small `binaries` target of this package) makes
//!   cargo unify features over the whole workspace with its dev-dependencies, as
//!   `cargo test --workspace` does, so after that command the binaries are its own
//!   artifacts, up to date, not a second build of their dependencies with other features
//!   (which `-p daemon` alone would be).
//!
//! `cargo test` releases the build lock before it runs the tests, so the nested cargo does
//! not wait for it.
//!
//! - [`shakerd`]: the daemon.
//! - [`cellsim`]: the simulated plant's command line.

#![warn(missing_docs)]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;
use std::time::Instant;

use escargot::format::diagnostic::DiagnosticLevel;
use escargot::format::Message;

/// The cargo profile of the test build this crate is part of.
const PROFILE: &str = if cfg!(debug_assertions) {
    "test"
} else {
    "release"
};

/// The `shakerd` binary (package `daemon`), built on first use.
pub fn shakerd() -> &'static Path {
    &bins().shakerd
}

/// The `cellsim` binary (package `sim-plant`), built on first use.
pub fn cellsim() -> &'static Path {
    &bins().cellsim
}

/// The paths of the binaries under test.
struct Bins {
    shakerd: PathBuf,
    cellsim: PathBuf,
}

fn bins() -> &'static Bins {
    static BINS: OnceLock<Bins> = OnceLock::new();
    BINS.get_or_init(build)
}

/// Runs the nested build (see the crate's doc); panics with the compiler's errors if it fails.
fn build() -> Bins {
    let start = Instant::now();
    let what = format!(
        "cargo build --workspace --bin shakerd --bin cellsim --test binaries --profile {PROFILE}"
    );
    let messages = escargot::CargoBuild::new()
        .manifest_path(concat!(env!("CARGO_MANIFEST_DIR"), "/../Cargo.toml"))
        .arg("--workspace")
        .bin("shakerd")
        .bin("cellsim")
        .test("binaries")
        .profile(PROFILE)
        .exec()
        .unwrap_or_else(|e| panic!("{what}: {e}"));
    let (mut shakerd, mut cellsim) = (None, None);
    let mut errors = String::new();
    for message in messages {
        let message = message.unwrap_or_else(|e| panic!("{what} failed: {e}\n{errors}"));
        match message.decode() {
            Ok(Message::CompilerArtifact(a)) if a.target.kind == ["bin"] && !a.profile.test => {
                let slot = match a.target.name.as_ref() {
                    "shakerd" => &mut shakerd,
                    "cellsim" => &mut cellsim,
                    _ => continue,
                };
                *slot = a.executable.map(|p| p.into_owned());
            }
            Ok(Message::CompilerMessage(m))
                if matches!(
                    m.message.level,
                    DiagnosticLevel::Error | DiagnosticLevel::Ice
                ) =>
            {
                errors.push_str(m.message.rendered.as_deref().unwrap_or(&m.message.message));
            }
            _ => {}
        }
    }
    let bins = Bins {
        shakerd: shakerd.unwrap_or_else(|| panic!("{what} built no shakerd")),
        cellsim: cellsim.unwrap_or_else(|| panic!("{what} built no cellsim")),
    };
    // Captured by the test harness: shown with a failing test's output.
    eprintln!("{what}: {:.1} s", start.elapsed().as_secs_f64());
    bins
}
