//! The crate layout's promise, checked on the dependency graph Cargo resolves: only
//! sim-pool links MuJoCo, only the learner links libtorch; shared, the evolver and
//! the recorder link neither (so they build fast and stay light).

use std::process::Command;

const MUJOCO: &str = "mujoco-rs";
const LIBTORCH: [&str; 2] = ["tch", "torch-sys"];

/// The names of every crate `package` links (normal dependencies, the build's own
/// target), as `cargo tree` resolves them from Cargo.lock.
fn linked(package: &str) -> Vec<String> {
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".to_string());
    let out = Command::new(cargo)
        .args(["tree", "--offline", "--locked", "-p", package, "-e", "normal", "--prefix", "none", "--format", "{p}"])
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run cargo tree");
    assert!(out.status.success(), "cargo tree -p {package}: {}", String::from_utf8_lossy(&out.stderr));
    let text = String::from_utf8(out.stdout).unwrap();
    text.lines().filter_map(|l| l.split_whitespace().next()).map(str::to_string).collect()
}

fn links(package: &str, krate: &str) -> bool {
    linked(package).iter().any(|c| c == krate)
}

#[test]
fn only_sim_pool_links_mujoco_and_only_the_learner_libtorch() {
    assert!(links("sim-pool", MUJOCO), "the check must see what it looks for");
    assert!(LIBTORCH.iter().all(|c| links("learner", c)));
    for light in ["nsrl-shared", "evolver", "recorder"] {
        let deps = linked(light);
        assert!(deps.len() > 5, "{light}: {deps:?}");
        for heavy in LIBTORCH.iter().chain([&MUJOCO]) {
            assert!(!deps.iter().any(|c| c == heavy), "{light} links {heavy}");
        }
    }
    assert!(!LIBTORCH.iter().any(|c| links("sim-pool", c)), "sim-pool links libtorch");
    assert!(!links("learner", MUJOCO), "the learner links MuJoCo");
}
