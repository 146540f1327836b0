//! Build script: the git revision for `cmufc --version`.
//!
//! Sets `CMUFC_GIT_REV` to `git rev-parse --short HEAD`, with `-dirty` appended when
//! `git status --porcelain` lists anything, or to `unknown` when git or the repository is
//! absent (a source tarball, a vendored copy). It never fails the build.
//!
//! The script reruns when HEAD moves (a commit, a checkout): it watches `.git/HEAD`, the
//! branch's ref file and `packed-refs`. The `-dirty` mark is the state at the last run:
//! editing a file does not rerun the script.

use std::path::{Path, PathBuf};
use std::process::Command;

/// Output of `git args...` run in `dir`, trimmed; None on any failure.
fn git(dir: &Path, args: &[&str]) -> Option<String> {
    let out = Command::new("git")
        .arg("--no-optional-locks")
        .args(args)
        .current_dir(dir)
        .output()
        .ok()?;
    if !out.status.success() {
        return None;
    }
    Some(String::from_utf8_lossy(&out.stdout).trim().to_string())
}

/// A path inside the git directory (`git rev-parse --git-path`), absolute.
fn git_path(dir: &Path, name: &str) -> Option<PathBuf> {
    let p = PathBuf::from(git(dir, &["rev-parse", "--git-path", name])?);
    Some(if p.is_absolute() { p } else { dir.join(p) })
}

/// The revision, or None when this source tree is not the top of a git work tree (a
/// tarball unpacked inside some other repository must not take that one's revision).
fn revision(dir: &Path) -> Option<String> {
    let top = PathBuf::from(git(dir, &["rev-parse", "--show-toplevel"])?);
    let same = match (top.canonicalize(), dir.canonicalize()) {
        (Ok(a), Ok(b)) => a == b,
        _ => false,
    };
    if !same {
        return None;
    }
    let mut watch = vec![git_path(dir, "HEAD")?, git_path(dir, "packed-refs")?];
    if let Some(r) = git(dir, &["symbolic-ref", "-q", "HEAD"]) {
        watch.extend(git_path(dir, &r));
    }
    for p in watch.iter().filter(|p| p.exists()) {
        println!("cargo:rerun-if-changed={}", p.display());
    }
    let rev = git(dir, &["rev-parse", "--short", "HEAD"])?;
    if rev.is_empty() {
        return None;
    }
    let dirty = git(dir, &["status", "--porcelain"]).is_some_and(|s| !s.is_empty());
    Some(if dirty { format!("{rev}-dirty") } else { rev })
}

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    let dir = PathBuf::from(std::env::var_os("CARGO_MANIFEST_DIR").unwrap_or_else(|| ".".into()));
    let rev = revision(&dir).unwrap_or_else(|| "unknown".into());
    println!("cargo:rustc-env=CMUFC_GIT_REV={rev}");
}
