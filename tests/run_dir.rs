//! A run directory never becomes unresumable and is never shared: Ctrl-C in the first
//! generation, a truncated checkpoint, a second evolver, a planted symlink in the
//! iceoryx2 user root. Real processes over real shared memory, tiny budgets.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(120);

/// `launch/run.sh` with the binaries already built, its stderr piped.
fn run_sh(args: &[&str], run_dir: &Path) -> Started {
    let mut cmd = launch("run.sh");
    cmd.args(args);
    if !args.contains(&"--resume") {
        cmd.arg("--run-dir").arg(run_dir);
    }
    cmd.stdout(Stdio::null()).stderr(Stdio::piped()).start()
}

/// A tiny NS-GA run of `generations` on one sim, not recorded.
fn tiny_run_args(generations: &str) -> Vec<&str> {
    vec!["ant-maze", "--algo", "ns-ga", "--sims", "1", "--generations", generations, "--set", "ga.population=8", "--set", "ga.elites=2", "--set", "rl.k=3", "--no-record"]
}

fn metrics_lines(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

fn generations_of(metrics: &[serde_json::Value]) -> Vec<u64> {
    metrics.iter().map(|m| m["generation"].as_u64().unwrap()).collect()
}

/// The user root a run directory's iceoryx2.toml names (the parent of its root path).
fn user_root_of(run_dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(run_dir.join("iceoryx2.toml")).unwrap();
    let root = text.lines().find_map(|l| l.strip_prefix("root-path = ")).unwrap().trim_matches('"').trim_end_matches('/').to_string();
    Path::new(&root).parent().unwrap().to_path_buf()
}

/// Ctrl-C while generation 0 is still running once left `best_goal_distance = +inf`
/// in the checkpoint as JSON `null`: the run could neither resume nor start over.
#[test]
fn ctrl_c_in_generation_0_then_resume_completes() {
    let _serial = serial();
    let dirs = tempfile::tempdir().unwrap();
    let run_dir = dirs.path().join("run");
    let child = run_sh(&tiny_run_args("2"), &run_dir);
    // The evolver's first line: it has joined the run and its signal handling is in place.
    wait_for_text(&run_dir.join("logs/evolver.log"), "ns-ga", TIMEOUT);
    // Held while run.sh takes the SIGINT: generation 0 (a second or two) cannot end first.
    interrupt_in_this_generation(&child, &run_dir);
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    assert!(metrics_lines(&run_dir).is_empty(), "generation 0 finished before the interrupt: the test interrupted nothing");
    let checkpoint = std::fs::read_to_string(run_dir.join("checkpoint.json")).unwrap();
    assert!(!checkpoint.contains("null"), "a float reached the checkpoint as null");

    let resumed = run_sh(&["--resume", run_dir.to_str().unwrap(), "--sims", "1", "--no-record"], &run_dir);
    let out = wait_with_timeout(resumed, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(generations_of(&metrics_lines(&run_dir)), vec![0, 1]);
}

/// A second evolver on a live run (a second `run.sh --resume`) is refused, naming the
/// owner; a lock left by an evolver killed with -9 never blocks the resume.
#[test]
fn a_second_evolver_on_a_live_run_is_refused() {
    let _serial = serial();
    let run = Run::init("ant-maze", 3, 4, TINY);
    let sim = run.sim(0);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    // Stopped, it is still the run's live owner, and the run stays where it is.
    kill(&evolver, libc::SIGSTOP);
    // run.sh refuses before it starts sims that would join the live run.
    let again = wait_with_timeout(run_sh(&["--resume", run.path().to_str().unwrap(), "--sims", "1", "--no-record"], run.path()), TIMEOUT);
    assert_eq!(again.status.code(), Some(2), "{}", stderr(&again));
    assert!(stderr(&again).contains(&format!("pid {}", evolver.id())), "{}", stderr(&again));
    assert!(!run.path().join("logs").exists(), "run.sh started processes for a live run");
    for flags in [&["--resume"][..], &[]] {
        let second = Command::new(bin("evolver")).arg("run").args(flags).arg("--run-dir").arg(run.path()).output().unwrap();
        assert_eq!(second.status.code(), Some(2), "{}", stderr(&second));
        assert!(stderr(&second).contains(&format!("pid {}", evolver.id())), "{}", stderr(&second));
        assert_eq!(stderr(&second).trim_end().lines().count(), 1, "{}", stderr(&second));
    }
    kill(&evolver, libc::SIGKILL);
    kill(&sim, libc::SIGKILL);
    let _ = wait_with_timeout(evolver, TIMEOUT);
    let _ = wait_with_timeout(sim, TIMEOUT);

    let sim = run.sim(0);
    let out = wait_with_timeout(run.resumed_evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(sim, TIMEOUT);
    // One writer throughout: every generation once, in order.
    assert_eq!(generations_of(&run.metrics()), vec![0, 1, 2, 3]);
    assert!(run.cleanup().status.success());
}

/// A resume whose newest checkpoint is truncated goes on from the previous one, cuts
/// metrics.jsonl and archive.csv back to it, and ends with the archive of a run that
/// never stopped.
#[test]
fn a_truncated_checkpoint_resumes_from_the_previous_one() {
    let _serial = serial();
    let generations = 5;
    let sets = [TINY, &["run.checkpoint_every=2"]].concat();
    let run_all = |run: &Run, resume: bool| {
        let sim = run.sim(0);
        let out = wait_with_timeout(if resume { run.resumed_evolver() } else { run.evolver() }, TIMEOUT);
        wait_with_timeout(sim, TIMEOUT);
        out
    };
    let whole = Run::init("ant-maze", 41, generations, &sets);
    assert!(run_all(&whole, false).status.success());

    let cut = Run::init("ant-maze", 41, generations, &sets);
    let sim = cut.sim(0);
    let evolver = cut.evolver();
    cut.wait_generations(3, TIMEOUT);
    kill(&evolver, libc::SIGTERM);
    assert_eq!(wait_with_timeout(evolver, TIMEOUT).status.code(), Some(130));
    wait_with_timeout(sim, TIMEOUT);
    let newest = cut.path().join("checkpoint.json");
    let previous: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(cut.path().join("checkpoint.prev.json")).unwrap()).unwrap();
    let bytes = std::fs::read(&newest).unwrap();
    std::fs::write(&newest, &bytes[..bytes.len() / 2]).unwrap();

    let out = run_all(&cut, true);
    assert!(out.status.success(), "{}", stderr(&out));
    let err = stderr(&out);
    assert!(err.contains(" WARN ") && err.contains("checkpoint.prev.json"), "{err}");
    assert!(err.contains(&format!("resumed at generation {}", previous["generation"])), "{err}");
    assert_eq!(cut.archive(), whole.archive());
    assert_eq!(generations_of(&cut.metrics()), (0..u64::from(generations)).collect::<Vec<_>>());
    assert!(cut.cleanup().status.success());
}

/// The start-up sweep of stale runs (`run.sh` runs it every time) removes a symlink
/// planted in the iceoryx2 user root, never what it points at.
#[test]
fn a_planted_symlink_in_the_user_root_leaves_its_target_intact() {
    let _serial = serial();
    let probe = Run::init("ant-maze", 1, 1, TINY);
    let user_root = user_root_of(probe.path());
    let victim = tempfile::tempdir().unwrap();
    std::fs::write(victim.path().join("precious"), b"keep me").unwrap();
    // Named like a crashed run's root path, so the sweep takes it for one.
    let planted = user_root.join("5ca1ab1e");
    let _ = std::fs::remove_file(&planted);
    std::os::unix::fs::symlink(victim.path(), &planted).unwrap();

    let dirs = tempfile::tempdir().unwrap();
    let out = wait_with_timeout(run_sh(&tiny_run_args("1"), &dirs.path().join("run")), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(std::fs::read(victim.path().join("precious")).unwrap(), b"keep me");
    assert!(std::fs::symlink_metadata(&planted).is_err(), "the planted link is still there");
}
