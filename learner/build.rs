//! Gives the learner's binaries (and test binaries) an RPATH to libtorch, so they
//! run with no LD_LIBRARY_PATH: torch-sys links libtorch but sets no rpath
//! (its build script emits none). libtorch's own libraries carry RPATHs that find the nvidia
//! runtime libraries installed next to them.
//!
//! It also records, for `learner info` and the CUDA loader in src/device.rs,
//! where libtorch's lib/ is and which tch / libtorch versions the build used.

use std::path::{Path, PathBuf};

fn main() {
    println!("cargo:rerun-if-env-changed=LIBTORCH");
    println!("cargo:rerun-if-changed=build.rs");

    let lib_dir = match std::env::var("LIBTORCH") {
        Ok(dir) if !dir.is_empty() => {
            let lib = Path::new(&dir).join("lib");
            // Cargo's [env] `relative = true` already gives an absolute path;
            // canonicalize anyway so a relative LIBTORCH from a shell still works.
            Some(lib.canonicalize().unwrap_or(lib))
        }
        // Without LIBTORCH torch-sys stops the build with its own message.
        _ => None,
    };
    if let Some(lib) = &lib_dir {
        println!("cargo:rustc-link-arg=-Wl,-rpath,{}", lib.display());
        println!("cargo:rustc-env=LEARNER_LIBTORCH_LIB_DIR={}", lib.display());
        if let Some(version) = libtorch_version(lib) {
            println!("cargo:rustc-env=LEARNER_LIBTORCH_VERSION={version}");
        }
    }

    let lock = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR").expect("cargo sets it")).join("../Cargo.lock");
    println!("cargo:rerun-if-changed={}", lock.display());
    if let Some(version) = locked_version(&lock, "tch") {
        println!("cargo:rustc-env=LEARNER_TCH_VERSION={version}");
    }
}

/// The version a PyTorch wheel's `torch/version.py` states (`__version__ = '2.13.0+cu130'`);
/// a plain libtorch zip has `build-version` instead.
fn libtorch_version(lib: &Path) -> Option<String> {
    let root = lib.parent()?;
    if let Ok(text) = std::fs::read_to_string(root.join("version.py")) {
        let line = text.lines().find(|l| l.starts_with("__version__"))?;
        return Some(line.split(['\'', '"']).nth(1)?.to_string());
    }
    let text = std::fs::read_to_string(root.join("build-version")).ok()?;
    Some(text.trim().to_string())
}

/// The version of `name` in the workspace's Cargo.lock, if it is there once.
fn locked_version(lock: &Path, name: &str) -> Option<String> {
    let text = std::fs::read_to_string(lock).ok()?;
    let mut lines = text.lines();
    let wanted = format!("name = \"{name}\"");
    let mut found = None;
    while let Some(line) = lines.next() {
        if line == wanted {
            let version = lines.next()?.strip_prefix("version = \"")?.strip_suffix('"')?;
            if found.is_some() {
                return None; // two versions locked: do not guess
            }
            found = Some(version.to_string());
        }
    }
    found
}
