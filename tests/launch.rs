//! Runs started the way a user starts them: through `launch/run.sh`.

use std::path::Path;
use std::process::Output;

use crate::common::*;

/// `launch/run.sh ARGS...` with the release binaries already built, to its end.
fn run_sh(args: &[&str]) -> Output {
    launch("run.sh").args(args).output().unwrap()
}

fn read(dir: &Path, file: &str) -> String {
    std::fs::read_to_string(dir.join(file)).unwrap_or_else(|e| panic!("{}: {e}", dir.join(file).display()))
}

/// The README's promise, through the user's own command with the default population:
/// NS-RL with one learner gives the same archive with one sim and with two. (It did
/// not while the learner could join after the sims had started and miss the first
/// population slabs.)
#[test]
fn ns_rl_with_one_learner_gives_the_same_archive_with_one_and_two_sims() {
    let _serial = serial();
    let dirs = [tempfile::tempdir().unwrap(), tempfile::tempdir().unwrap()];
    for (dir, sims) in dirs.iter().zip(["1", "2"]) {
        let run_dir = dir.path().join("run");
        let mut args = vec![
            "ant-maze", "--algo", "ns-rl", "--sims", sims, "--generations", "3", "--seed", "7",
            "--run-dir", run_dir.to_str().unwrap(),
            // Exact counts: no sim may be taken for dead and run a job twice.
            "--set", STEADY_PEER_TIMEOUT,
            // Small: every process and the RL step in each generation, quick on 2 cores.
            "--set", "ga.population=8", "--set", "ga.elites=2", "--set", "rl.k=3",
            "--set", "ddpg.steps_per_improvement=20", "--set", "ddpg.batch_size=32",
        ];
        // The two-sim run has a recorder too, so every kind of process leaves a log.
        if sims == "1" {
            args.push("--no-record");
        }
        let out = run_sh(&args);
        assert!(out.status.success(), "{sims} sim(s): {}", stderr(&out));
    }
    assert_logs_are_timestamped(&dirs[1].path().join("run"), &["evolver", "sim-0", "sim-1", "learner-0", "recorder"]);
    let runs: Vec<_> = dirs.iter().map(|d| d.path().join("run")).collect();
    let metrics: Vec<Vec<serde_json::Value>> =
        runs.iter().map(|r| read(r, "metrics.jsonl").lines().map(|l| serde_json::from_str(l).unwrap()).collect()).collect();
    for m in &metrics {
        assert_eq!(m.len(), 3);
        // The RL step ran in every generation, with the one learner.
        assert!(m.iter().all(|g| g["rl_step"] == "ran" && g["learner_jobs"]["0"] == 3), "{m:?}");
        assert_eq!(m[2]["episodes"], 3 * (8 + 3));
        assert_eq!(m[2]["lost_slabs"], 0);
    }
    assert_eq!(read(&runs[0], "archive.csv"), read(&runs[1], "archive.csv"), "archives differ between 1 and 2 sims");
    for key in ["episodes", "env_steps", "best_goal_distance", "k_novelty_after", "replaced"] {
        assert_eq!(metrics[0][2][key], metrics[1][2][key], "{key}");
    }
    // The learner saw every slab of the run from its first.
    for r in &runs {
        let summary = read(r, "logs/learner-0.log");
        assert!(summary.contains("\"slabs\":33,") && summary.contains("\"lost_slabs\":0"), "{summary}");
    }
}

/// Every line a process logged in RUN_DIR/logs is a tracing line, "<UTC RFC 3339
/// time> <LEVEL> <message>", apart from run.sh's own "== run.sh" markers and the JSON
/// lines a process prints as its result on stdout (which run.sh keeps in the same file).
fn assert_logs_are_timestamped(run_dir: &Path, processes: &[&str]) {
    for process in processes {
        let text = read(run_dir, &format!("logs/{process}.log"));
        let mut logged = 0;
        for line in text.lines().filter(|l| !l.is_empty() && !l.starts_with("== run.sh") && !l.starts_with('{')) {
            let (time, rest) = line.split_once(' ').unwrap_or_else(|| panic!("{process}: {line:?}"));
            let b = time.as_bytes();
            let shaped = b.len() >= 20 && b[4] == b'-' && b[7] == b'-' && b[10] == b'T' && b[13] == b':' && b[16] == b':' && time.ends_with('Z');
            assert!(shaped && time[..4].parse::<u32>().is_ok_and(|y| y >= 2024), "{process}: no timestamp: {line:?}");
            let level = rest.trim_start().split(' ').next().unwrap();
            assert!(["ERROR", "WARN", "INFO", "DEBUG", "TRACE"].contains(&level), "{process}: no level: {line:?}");
            logged += 1;
        }
        assert!(logged > 0, "{process} logged nothing: {text}");
    }
}

/// Generations of each chaos run: enough for sim kills every 5 s between the
/// one-off faults at a quarter, a half and three quarters of the run.
const CHAOS_GENERATIONS: u64 = 16;

/// `launch/chaos.sh`, short: NS-GA and NS-RL runs under sim kills (half restarted
/// under the same id), a learner kill, an evolver SIGSTOP past the peer timeout and an
/// evolver kill -9 with a resume, each equal to its undisturbed twin at the end.
#[test]
fn a_short_chaos_soak_leaves_each_run_equal_to_its_undisturbed_twin() {
    let _serial = serial();
    let out_dir = tempfile::tempdir().unwrap();
    let out = launch("chaos.sh")
        .args(["--fault-every", "5", "--generations", &CHAOS_GENERATIONS.to_string(), "--out"])
        .arg(out_dir.path().join("soak"))
        .args(["--set", "ga.population=8", "--set", "ga.elites=2", "--set", "rl.k=3"])
        .args(["--set", "ddpg.steps_per_improvement=20", "--set", "ddpg.batch_size=32", "--set", "transport.heartbeat_ms=100"])
        // A dead sim's jobs come back within 1.5 s, and the resume after the evolver's
        // kill repeats at most two generations: the faults, not the waits, fill the soak.
        .args(["--set", "transport.peer_timeout_ms=1500", "--set", "run.checkpoint_every=3"])
        .output()
        .unwrap();
    let log = stderr(&out);
    let verdict: serde_json::Value = serde_json::from_str(String::from_utf8_lossy(&out.stdout).lines().last().unwrap_or("{}")).unwrap();
    assert!(out.status.success(), "{verdict}\n{log}");
    assert_eq!(verdict["verdict"], "pass", "{log}");
    // Every kind of fault was injected in each pair.
    assert!(verdict["sim_kills"].as_u64().unwrap() >= 4, "{verdict}");
    for kind in ["learner_kills", "evolver_stops"] {
        assert!(verdict[kind].as_u64().unwrap() >= 1, "{kind}: {verdict}");
    }
    assert_eq!(verdict["evolver_kills"], 2, "{verdict}");
    for run in verdict["runs"].as_array().unwrap() {
        assert_eq!((run["equal"].as_bool(), run["leftovers"].as_u64(), run["generations"].as_u64()), (Some(true), Some(0), Some(CHAOS_GENERATIONS)), "{run}");
    }
}
