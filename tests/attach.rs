//! A learner attached to a live NS-RL run with `launch/attach-learner.sh`, as a user
//! adds one: it warms its replay from the run's recording, the evolver counts its
//! heartbeats, and it does the run's improvement jobs. Every wait is on the run's
//! files (the recording, metrics.jsonl, the learner's log), with wide margins.

use std::path::Path;
use std::time::{Duration, Instant};

use crate::common::*;
use shared::recording::Recording;

/// Wide: a loaded 2-core machine, and a learner that loads libtorch before it joins.
const TIMEOUT: Duration = Duration::from_secs(300);
const POPULATION: u64 = 4;
const K: u64 = 2;
/// Generations the attached learner must improve before the run is stopped.
const IMPROVED_GENERATIONS: usize = 2;
const SETS: &[&str] = &[
    "ga.population=4", "ga.elites=1", "rl.k=2", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100",
    "ddpg.steps_per_improvement=20", "ddpg.batch_size=32", "run.stop_at_goal=false",
];

/// Slabs in the whole chunks of a recording as far as it is written.
fn recorded_slabs(path: &Path) -> u64 {
    Recording::open(path).map_or(0, |r| r.slabs().take_while(Result::is_ok).count() as u64)
}

fn learner_jobs(m: &serde_json::Value, id: &str) -> u64 {
    m["learner_jobs"].get(id).and_then(serde_json::Value::as_u64).unwrap_or(0)
}

#[test]
fn a_learner_attached_with_the_script_warms_up_from_the_recording_and_does_the_improvement_jobs() {
    let _serial = serial();
    let run = ShRun::new();
    // No learner of its own: until one attaches, NS-RL runs as NS-GA. Stopped below.
    let mut args = vec!["ant-maze", "--algo", "ns-rl", "--learners", "0", "--sims", "1", "--generations", "1000", "--seed", "17"];
    args.extend(set_flags(SETS));
    let child = run.spawn(&args, "run.sh.log");

    // The recording on disk holds a whole generation before the learner attaches.
    let recording = run.path().join("recording.mcap");
    let start = Instant::now();
    let recorded = loop {
        let n = recorded_slabs(&recording);
        if n >= POPULATION {
            break n;
        }
        assert!(start.elapsed() < TIMEOUT, "the recording holds {n} slab(s) after {TIMEOUT:?}: {}", run.log("run.sh.log"));
        std::thread::sleep(Duration::from_millis(100));
    };
    for m in run.metrics() {
        assert!(m["rl_step"].as_str().unwrap().contains("no learner attached"), "{m}");
    }

    let attach = launch("attach-learner.sh").arg(run.path()).args(["--device", "cpu"]).output().unwrap();
    assert!(attach.status.success(), "attach: {}", stderr(&attach));
    // The lowest id without a log: the run has none of its own.
    assert!(stderr(&attach).contains("learner 0 (pid"), "{}", stderr(&attach));
    let pid: i32 = String::from_utf8_lossy(&attach.stdout).trim().parse().expect("attach-learner.sh prints the pid");
    let log_path = run.path().join("logs/learner-0.log");
    wait_for_text(&log_path, "joined run", TIMEOUT);

    // Its heartbeats reach the evolver, then its results do.
    run.wait_metrics("a generation that counts the attached learner", TIMEOUT, |m| m.iter().any(|l| l["learners"] == 1));
    let metrics = run.wait_metrics("generations improved by the attached learner", TIMEOUT, |m| {
        m.iter().filter(|l| learner_jobs(l, "0") == K).count() >= IMPROVED_GENERATIONS
    });
    kill(&child, libc::SIGTERM);
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", run.log("run.sh.log"));
    assert!(run.log("run.sh.log").contains("learner 0 attached"), "{}", run.log("run.sh.log"));

    // Not our child: it leaves with the run, printing its summary.
    let log = wait_for_text(&log_path, "\"jobs_done\"", TIMEOUT);
    let start = Instant::now();
    while process_runs(pid) {
        assert!(start.elapsed() < TIMEOUT, "the attached learner {pid} did not leave with the run");
        std::thread::sleep(Duration::from_millis(50));
    }
    run.assert_gone();

    let warmed = warmed_slabs(&log).unwrap_or_else(|| panic!("no warm-up in {log}"));
    assert!(warmed >= recorded, "warmed from {warmed} slabs; the recording held {recorded} before it attached: {log}");
    let summary = learner_summary(&log).unwrap_or_else(|| panic!("no summary in {log}"));
    assert_eq!(summary["learner_id"], 0, "{summary}");
    assert!(summary["slabs"].as_u64().unwrap() >= POPULATION, "it took no live slabs: {summary}");
    // Every result the metrics credit it with is a job it did (more if the stop cut a
    // generation short).
    let credited: u64 = metrics.iter().map(|m| learner_jobs(m, "0")).sum();
    assert!(credited >= IMPROVED_GENERATIONS as u64 * K, "{metrics:?}");
    assert!(summary["jobs_done"].as_u64().unwrap() >= credited, "{summary} vs {credited} credited");
    let improved_rows = run.archive().lines().filter(|l| l.contains(",rl-improved,")).count() as u64;
    assert!(improved_rows >= credited, "{improved_rows} rl-improved archive rows for {credited} improvement jobs");
}
