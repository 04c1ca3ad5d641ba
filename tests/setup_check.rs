//! launch/setup.sh checks the prerequisites before anything else (README, What you
//! need): each one missing or too old is named with what to install, in one line,
//! exit code 2. `--check` runs the checks alone, so these tests download nothing; a
//! failed download is blamed on the network only when pip could not reach the index.
//! The tools are hidden or faked through the variables set-up reads (RUSTC, CXX,
//! PYTHON) and a PATH with fakes in front.

use std::os::unix::fs::PermissionsExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use crate::common::{repo_root, stderr};

/// Exit code of a missing prerequisite (bad input).
const MISSING: i32 = 2;
/// Exit code of a failure while setting up (a download that failed).
const FAILED: i32 = 1;

fn setup(args: &[&str], fakes: Option<&Path>, vars: &[(&str, &str)]) -> Output {
    let mut cmd = Command::new(repo_root().join("launch/setup.sh"));
    cmd.args(args);
    if let Some(dir) = fakes {
        let path = std::env::var("PATH").unwrap_or_default();
        cmd.env("PATH", format!("{}:{path}", dir.display()));
    }
    for (k, v) in vars {
        cmd.env(k, v);
    }
    cmd.output().unwrap()
}

/// An executable shell script `name` in `dir`.
fn fake(dir: &Path, name: &str, body: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, format!("#!/bin/sh\n{body}\n")).unwrap();
    std::fs::set_permissions(&path, std::fs::Permissions::from_mode(0o755)).unwrap();
    path
}

/// The real python3 a fake hands on to.
fn real_python() -> String {
    let out = Command::new("sh").args(["-c", "command -v python3"]).output().unwrap();
    String::from_utf8(out.stdout).unwrap().trim().to_string()
}

/// Asserts a refusal: exit 2 and one line saying what is wrong and what to install.
fn assert_refused(out: &Output, says: &[&str]) -> String {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(MISSING), "{err}");
    let lines: Vec<&str> = err.lines().collect();
    assert_eq!(lines.len(), 1, "not one line: {err}");
    assert!(lines[0].starts_with("setup: error: "), "{err}");
    for s in says {
        assert!(lines[0].contains(s), "no {s:?} in: {err}");
    }
    lines[0].to_string()
}

/// The minimum the workspace declares (root Cargo.toml `rust-version`).
const RUST_MIN: &str = env!("CARGO_PKG_RUST_VERSION");

#[test]
fn this_machine_has_the_prerequisites() {
    let out = setup(&["--check"], None, &[]);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("prerequisites found"), "{}", stderr(&out));
}

#[test]
fn an_old_or_missing_rust_is_refused_naming_the_version_needed() {
    let fakes = tempfile::tempdir().unwrap();
    fake(fakes.path(), "rustc", "echo 'rustc 1.85.0 (4d91de4e4 2025-02-17)'");
    let line = assert_refused(&setup(&["--check"], Some(fakes.path()), &[]), &["Rust 1.85.0", RUST_MIN, "mujoco-rs", "rustup"]);
    assert!(!line.contains("network"), "{line}");
    // The same check comes first in a whole set-up: nothing is fetched or built before it.
    assert_refused(&setup(&[], Some(fakes.path()), &[]), &["Rust 1.85.0"]);

    let missing = fakes.path().join("no-such-rustc");
    assert_refused(&setup(&["--check"], None, &[("RUSTC", missing.to_str().unwrap())]), &["not found", &format!("Rust >= {RUST_MIN}"), "rustup.rs"]);

    // Versions compare as numbers: the minimum itself and a later 1.100 pass.
    for ok in [format!("{RUST_MIN}.0"), "1.100.0".to_string()] {
        fake(fakes.path(), "rustc", &format!("echo 'rustc {ok} (4d91de4e4 2026-01-01)'"));
        let out = setup(&["--check"], Some(fakes.path()), &[]);
        assert!(out.status.success(), "rustc {ok}: {}", stderr(&out));
    }
}

#[test]
fn a_missing_or_broken_cxx_compiler_is_refused_naming_gpp() {
    let fakes = tempfile::tempdir().unwrap();
    let missing = fakes.path().join("no-such-c++");
    assert_refused(&setup(&["--check"], None, &[("CXX", missing.to_str().unwrap())]), &["no C++ compiler", "torch-sys", "g++"]);

    // One without the C++ standard library's headers (clang alone, say).
    let broken = fake(fakes.path(), "c++", "echo '<stdin>:1:10: fatal error: vector: No such file or directory' >&2; exit 1");
    assert_refused(&setup(&["--check"], None, &[("CXX", broken.to_str().unwrap())]), &["cannot build", "vector: No such file", "g++"]);
}

#[test]
fn a_python_without_torch_wheels_or_without_pip_is_refused() {
    let fakes = tempfile::tempdir().unwrap();
    for old_or_new in ["3.9.18", "3.10.14", "3.15.0"] {
        let python = fake(fakes.path(), "python", &format!("echo 'Python {old_or_new}'"));
        let line = assert_refused(&setup(&["--check"], None, &[("PYTHON", python.to_str().unwrap())]), &[old_or_new, "3.11 to 3.14", "torch"]);
        assert!(!line.contains("network"), "{line}");
    }
    assert_refused(&setup(&["--check"], None, &[("PYTHON", "no-such-python3")]), &["no-such-python3 not found", "pip"]);

    let real = real_python();
    let no_pip = fake(fakes.path(), "python-without-pip", &format!("[ \"$1 $2\" = '-m pip' ] && {{ echo 'No module named pip' >&2; exit 1; }}; exec {real} \"$@\""));
    assert_refused(&setup(&["--check"], None, &[("PYTHON", no_pip.to_str().unwrap())]), &["pip not found", "python3-pip"]);

    let no_venv =
        fake(fakes.path(), "python-without-venv", &format!("case \"$*\" in *ensurepip*) echo \"No module named 'ensurepip'\" >&2; exit 1 ;; esac; exec {real} \"$@\""));
    assert_refused(&setup(&["--check"], None, &[("PYTHON", no_venv.to_str().unwrap())]), &["virtual environments", "python3-venv"]);
}

/// A fetch that fails: into a scratch .deps (NSRL_DEPS), from a local index.
fn fetch_from(index: &str, deps: &Path) -> Output {
    let mut cmd = Command::new(repo_root().join("launch/setup.sh"));
    cmd.env("NSRL_DEPS", deps).env("NSRL_SKIP_BUILD", "1").env("PIP_INDEX_URL", index).env("PIP_RETRIES", "0").env("PIP_TIMEOUT", "5");
    // Nothing but the index above may answer.
    cmd.env_remove("PIP_FIND_LINKS").env_remove("PIP_EXTRA_INDEX_URL").env("PIP_CONFIG_FILE", "/dev/null");
    cmd.output().unwrap()
}

#[test]
fn a_download_failure_blames_the_network_only_when_the_index_cannot_be_reached() {
    let scratch = tempfile::tempdir().unwrap();
    // Nothing listens on the discard port of the loopback address: the connection is refused.
    let out = fetch_from("http://127.0.0.1:9/simple", &scratch.path().join("deps"));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(FAILED), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.contains("could not reach the package index") && last.contains("mujoco=="), "{err}");

    // An index that answers but has no such wheel: said as that, not as the network.
    let empty = scratch.path().join("index");
    std::fs::create_dir_all(&empty).unwrap();
    let out = fetch_from(&format!("file://{}", empty.display()), &scratch.path().join("deps2"));
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(FAILED), "{err}");
    let last = err.lines().last().unwrap_or_default();
    assert!(last.contains("has no wheel of mujoco==") && last.contains("CPython"), "{err}");
    assert!(!last.contains("reach") && !last.contains("network"), "{err}");
}
