//! The faithful presets stay exactly as they are: a short NS-RL run of each of
//! `paper` and `authors-code`, with a fixed seed, gives the archive recorded in
//! tests/golden/ when the preset was last known faithful (before `nsrl+` and its
//! switches were added). Any change to what these presets compute shows here as a
//! changed archive; a deliberate one must regenerate the file with
//! `NSRL_WRITE_GOLDEN=1` and say why in its commit.
//!
//! The archive is the whole search's output (every BC, in job order, with its origin
//! and generation), so it pins the GA, the novelty, the RL step's choices and the
//! DDPG updates' effect on the improved policies at once. It is exact on one kind of
//! machine: MuJoCo and libtorch give the same floats for the same binaries and CPU.

use std::path::PathBuf;
use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(300);
const SEED: &str = "11";
const GENERATIONS: &str = "3";
/// k = 3 improvements of 20 DDPG steps each generation: the step runs, on CPU quickly.
const RL: &[&str] = &["ddpg.steps_per_improvement=20"];

fn golden(preset: &str) -> PathBuf {
    repo_root().join("tests/golden").join(format!("archive-ns-rl-{preset}.csv"))
}

fn pinned_run(preset: &str) {
    let run = ShRun::new();
    let mut args = vec!["ant-maze", "--algo", "ns-rl", "--preset", preset, "--sims", "2", "--generations", GENERATIONS, "--seed", SEED, "--no-record"];
    args.extend(set_flags(&[&steady()[..], RL].concat()));
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{preset}: {log}");
    for m in run.metrics() {
        assert_eq!(m["rl_step"].as_str(), Some("ran"), "{preset}: every generation must have its RL step: {m}");
    }
    let archive = run.archive();
    let path = golden(preset);
    if std::env::var_os("NSRL_WRITE_GOLDEN").is_some() {
        std::fs::create_dir_all(path.parent().unwrap()).unwrap();
        std::fs::write(&path, &archive).unwrap();
        return;
    }
    let expected = std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(archive == expected, "preset {preset} no longer gives its pinned archive ({}):\n--- expected\n{expected}\n--- got\n{archive}", path.display());
}

#[test]
fn the_paper_preset_gives_its_pinned_archive() {
    let _serial = serial();
    pinned_run("paper");
}

#[test]
fn the_authors_code_preset_gives_its_pinned_archive() {
    let _serial = serial();
    pinned_run("authors-code");
}
