//! kill -9 of a run's evolver past a checkpoint, then `launch/run.sh --resume`: run.sh
//! stops the rest of the run and leaves nothing behind, the resumed evolver cuts
//! metrics.jsonl and archive.csv back to the checkpoint, and the run ends as its
//! uninterrupted twin: archive.csv byte for byte, metrics.jsonl field for field but
//! for the timings. NS-GA, and NS-RL with one learner (whose state and replay come
//! back from its snapshots and the recording).

use std::path::Path;
use std::time::{Duration, Instant};

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(240);
/// Checkpoints before generations 2 and 4 (and at the end): the kill comes while
/// generation 3 runs, one line past the checkpoint before generation 2 (or two, if
/// it lands between generation 3's line and the next checkpoint).
const GENERATIONS: u64 = 5;
const CHECKPOINT_EVERY: u64 = 2;
/// Four episodes a generation keep the three runs of each test short.
const SMALL: &[&str] = &[
    "ga.population=4", "ga.elites=1", "rl.k=2", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100",
    "ddpg.steps_per_improvement=20", "ddpg.batch_size=32",
];
/// What `wait` in run.sh gives for a process killed by SIGKILL.
const KILLED_STATUS: i32 = 128 + libc::SIGKILL;

fn args(algo: &str, record: bool, extra_sets: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = ["ant-maze", "--algo", algo, "--sims", "1", "--seed", "13", "--generations"].map(String::from).to_vec();
    args.push(GENERATIONS.to_string());
    let every = format!("run.checkpoint_every={CHECKPOINT_EVERY}");
    for s in SMALL.iter().copied().chain([every.as_str()]).chain(extra_sets.iter().copied()) {
        args.extend(["--set".to_string(), s.to_string()]);
    }
    if !record {
        args.push("--no-record".into());
    }
    args
}

fn read_json(path: &Path) -> Option<serde_json::Value> {
    serde_json::from_str(&std::fs::read_to_string(path).ok()?).ok()
}

/// (generation, metrics lines) of the newest checkpoint when it is a periodic one
/// (not the one written at the start) and metrics.jsonl already holds a line past
/// it, before the run's last generation.
fn past_checkpoint(run_dir: &Path) -> Option<(u64, u64)> {
    let checkpoint = read_json(&run_dir.join("checkpoint.json"))?;
    let (generation, lines) = (checkpoint["generation"].as_u64()?, checkpoint["metrics_lines"].as_u64()?);
    let written = metrics_of(run_dir).len() as u64;
    (generation >= CHECKPOINT_EVERY && written > lines && written < GENERATIONS).then_some((generation, lines))
}

/// Waits until metrics.jsonl holds a line past a periodic checkpoint, then kills the
/// evolver with SIGKILL. It is stopped (SIGSTOP) first and the files looked at again,
/// so that the kill never lands just after the next checkpoint. Returns the
/// checkpoint's (generation, metrics lines).
fn kill_evolver_past_a_checkpoint(run_dir: &Path) -> (u64, u64) {
    let start = Instant::now();
    loop {
        assert!(start.elapsed() < TIMEOUT, "no metrics line past a checkpoint within {TIMEOUT:?}: {:?}", metrics_of(run_dir));
        if past_checkpoint(run_dir).is_some() {
            let pid = evolver_pid(run_dir);
            signal(pid, libc::SIGSTOP);
            if let Some(at) = past_checkpoint(run_dir) {
                signal(pid, libc::SIGKILL);
                return at;
            }
            signal(pid, libc::SIGCONT);
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// Runs the twin, then the run killed and resumed; compares them. Returns the killed
/// run and the checkpoint it resumed from, for the algorithm's own checks.
fn kill_and_resume(algo: &str, record: bool, extra_sets: &[&str]) -> (ShRun, serde_json::Value) {
    let args = args(algo, record, extra_sets);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let twin = ShRun::new();
    let (code, log) = twin.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "twin: {log}");

    let run = ShRun::new();
    let child = run.spawn(&args, "run.sh.log");
    let (resume_at, kept_lines) = kill_evolver_past_a_checkpoint(run.path());
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(KILLED_STATUS), "run.sh did not end with its killed evolver: {}", run.log("run.sh.log"));
    run.assert_gone();
    let written = run.metrics().len() as u64;
    assert!(written > kept_lines, "nothing past the checkpoint to cut: {written} line(s), checkpoint at {kept_lines}");
    let checkpoint = read_json(&run.path().join("checkpoint.json")).unwrap();
    assert_eq!(checkpoint["generation"], resume_at, "the killed evolver wrote a checkpoint after the one it was killed past");
    assert!(archive_rows(&run.archive()) as u64 > checkpoint["archive_rows"].as_u64().unwrap(), "archive.csv holds nothing past the checkpoint");

    let mut resume = vec!["--resume", run.path_str(), "--sims", "1"];
    if !record {
        resume.push("--no-record");
    }
    let (code, log) = run.run(&resume, "resume.log", TIMEOUT);
    assert_eq!(code, Some(0), "resume: {log}");
    assert!(run.process_log("evolver.log").contains(&format!("resumed at generation {resume_at}")), "{}", run.process_log("evolver.log"));
    run.assert_gone();

    // Cut back, then continued: every generation once, in order.
    let (got, expected) = (run.metrics(), twin.metrics());
    assert_eq!(generations_in(&got), (0..GENERATIONS).collect::<Vec<_>>(), "metrics.jsonl was not cut back to the checkpoint");
    for (g, (a, b)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(unmeasured(a, &[]), unmeasured(b, &[]), "metrics of generation {g} differ from the uninterrupted run's");
    }
    assert!(run.archive() == twin.archive(), "archive.csv differs from the uninterrupted run's:\n{}\n---\n{}", run.archive(), twin.archive());
    (run, checkpoint)
}

#[test]
fn ns_ga_killed_with_sigkill_and_resumed_by_run_sh_equals_the_uninterrupted_run() {
    let _serial = serial();
    // With lineage scores, state the checkpoint must carry for the resumed selection
    // to be the uninterrupted one's (docs/reference.md#lineage-score).
    let (_, checkpoint) = kill_and_resume("ns-ga", false, &["ga.lineage_weight=0.5"]);
    let population = checkpoint["population"].as_array().unwrap();
    assert!(population.iter().all(|i| i["lineage_score"].as_f64().is_some_and(f64::is_finite)), "{:?}", population.iter().map(|i| &i["lineage_score"]).collect::<Vec<_>>());
}

#[test]
fn ns_rl_killed_with_sigkill_and_resumed_by_run_sh_equals_the_uninterrupted_run() {
    let _serial = serial();
    let (run, checkpoint) = kill_and_resume("ns-rl", true, &[]);
    let first_job = checkpoint["next_learn_job"].as_u64().unwrap();
    let checkpoint_episodes = checkpoint["episodes"].as_u64().unwrap();
    assert!(run.metrics().iter().all(|m| m["rl_step"] == "ran"), "{:?}", run.metrics());
    // The resumed run's learner went on from its state before the checkpoint's first
    // learn job and rebuilt its replay from the killed session's recording.
    let log = run.process_log("learner-0.log");
    assert!(log.contains(&format!("critic and Adam state it had before learn job {first_job}")), "{log}");
    let warmed = warmed_slabs(&log).unwrap_or_else(|| panic!("no warm-up in {log}"));
    assert!(warmed >= checkpoint_episodes, "warmed from {warmed} slabs, the checkpoint had {checkpoint_episodes} episodes: {log}");
    let summary = learner_summary(&log).unwrap_or_else(|| panic!("no summary in {log}"));
    assert_eq!(summary["state_from_job"].as_u64(), Some(first_job), "{summary}");
    assert_eq!((summary["bad_slabs"].as_u64(), summary["missing_episodes"].as_u64()), (Some(0), Some(0)), "{summary}");
}
