//! The `cmufc` binary and library on the lockstep simulator: the paper's claims, the
//! repair, replay, review, sweeps and the command line. Everything here runs on virtual
//! time (seconds of wall time per flight); the real-time tests are in tests/e2e/.
//!
//! One test binary: one link of the crate instead of seven.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// Runs the `cmufc` binary in the repository with `args`.
fn cmufc(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_cmufc"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(args)
        .output()
        .unwrap()
}

/// A fresh, empty folder `tag` in the test's temporary folder.
fn tempdir(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(tag);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

mod assembly;
mod cli;
mod cli_polish;
mod cluster;
mod interference;
mod paper_scenarios;
mod repair;
mod replay;
mod review;
mod silent;
mod sweep;
