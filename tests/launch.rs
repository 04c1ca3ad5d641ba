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

/// A checkout updated under a running run (`git pull` while it goes): run.sh was read
/// whole before it ran, so the run ends as it would have, not with a syntax error at
/// its end. The script runs from a copy of launch/ whose target/ is the real one.
#[test]
fn a_run_sh_rewritten_while_it_runs_ends_as_it_would_have() {
    let _serial = serial();
    let root = tempfile::tempdir().unwrap();
    let launch_dir = root.path().join("launch");
    std::fs::create_dir(&launch_dir).unwrap();
    for entry in std::fs::read_dir(repo_root().join("launch")).unwrap().flatten() {
        std::fs::copy(entry.path(), launch_dir.join(entry.file_name())).unwrap();
    }
    std::os::unix::fs::symlink(repo_root().join("target"), root.path().join("target")).unwrap();
    let run_dir = root.path().join("run");
    let script = launch_dir.join("run.sh");
    let mut cmd = std::process::Command::new(&script);
    cmd.args(["ant-maze", "--algo", "ns-ga", "--sims", "1", "--generations", "3", "--no-record", "--run-dir", run_dir.to_str().unwrap()]);
    for set in steady() {
        cmd.args(["--set", set]);
    }
    let log = root.path().join("run.log");
    let run = cmd.env("NSRL_SKIP_SETUP", "1").stdin(std::process::Stdio::null()).stdout(std::process::Stdio::null()).stderr(std::fs::File::create(&log).unwrap()).start();
    wait_metrics(&run_dir, "generation 0", std::time::Duration::from_secs(120), |m| !m.is_empty());
    // What an edit of the script's top does to the bytes a running bash has yet to read.
    let text = std::fs::read_to_string(&script).unwrap();
    std::fs::write(&script, format!("# {}\n{text}", "an added line ".repeat(40))).unwrap();
    let out = wait_with_timeout(run, std::time::Duration::from_secs(240));
    let said = std::fs::read_to_string(&log).unwrap();
    assert!(out.status.success(), "{said}");
    assert!(!said.contains("syntax error") && !said.contains("command not found"), "{said}");
    assert_eq!(metrics_of(&run_dir).len(), 3);
}
