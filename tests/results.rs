//! `launch/results.sh` end to end on run directories that `launch/run.sh` made: the
//! table, results.json and Fig. 5 agree with each run's own metrics.jsonl and
//! config.toml, and what is not a finished run directory is refused on one line
//! (exit 2) before anything is written.

mod common;

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use common::*;

const TIMEOUT: Duration = Duration::from_secs(180);
const EXIT_BAD_INPUT: i32 = 2;
const SETS: &[&str] = &["ga.population=4", "ga.elites=1", "rl.k=2", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100"];
const PNG_MAGIC: &[u8] = b"\x89PNG\r\n\x1a\n";

fn results_sh(args: &[&Path]) -> Output {
    launch("results.sh").args(args).output().unwrap()
}

/// A finished run of `generations`, with no learner (an NS-RL one runs as NS-GA).
fn finished_run(algo: &str, preset: &str, seed: &str, generations: &str) -> ShRun {
    let run = ShRun::new();
    let mut args = vec!["ant-maze", "--algo", algo, "--preset", preset, "--seed", seed, "--generations", generations, "--sims", "1", "--learners", "0", "--no-record"];
    args.extend(set_flags(SETS));
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run
}

/// What results.sh must say of a run: (generations, episodes, reached, wall s) up to
/// the first generation that reached the goal, from its own metrics.jsonl.
fn expected(run: &ShRun) -> (u64, u64, bool, f64) {
    let metrics = run.metrics();
    let last = metrics.iter().find(|m| m["reached"] == true).unwrap_or_else(|| metrics.last().unwrap());
    (last["generation"].as_u64().unwrap() + 1, last["episodes"].as_u64().unwrap(), last["reached"] == true, last["wall_s"].as_f64().unwrap())
}

/// Exit 2 and one line on stderr that names `path` and says `says`.
fn assert_refused(out: &Output, path: &Path, says: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{}: {err}", path.display());
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(path.to_str().unwrap()) && err.contains(says), "{err}");
}

#[test]
fn results_sh_tables_two_runs_as_their_metrics_say_and_refuses_what_is_not_a_run() {
    let _serial = serial();
    let runs = [finished_run("ns-ga", "paper", "3", "2"), finished_run("ns-rl", "authors-code", "4", "3")];
    let out_dir = tempfile::tempdir().unwrap();
    let out_path = out_dir.path().join("results");
    // One run directory named as itself, one by the folder that holds it.
    let out = results_sh(&[runs[0].path(), runs[1].parent(), Path::new("--out"), &out_path]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8(out.stdout).unwrap();
    assert_eq!(std::fs::read_to_string(out_path.join("results.md")).unwrap(), table);
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out_path.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["runs"].as_array().unwrap().len(), 2, "{json}");
    assert_eq!(json["groups"].as_array().unwrap().len(), 2, "one group per method and preset: {json}");

    for (run, (method, algo, preset, seed)) in runs.iter().zip([("NS-GA", "ns-ga", "paper", 3), ("NS-RL", "ns-rl", "authors-code", 4)]) {
        let (generations, episodes, reached, wall_s) = expected(run);
        let dir = run.path().to_str().unwrap();
        let row = json["runs"].as_array().unwrap().iter().find(|r| r["dir"] == dir).unwrap_or_else(|| panic!("no row for {dir}: {json}"));
        assert_eq!((row["algo"].as_str(), row["preset"].as_str(), row["seed"].as_u64()), (Some(algo), Some(preset), Some(seed)), "{row}");
        assert_eq!((row["generations"].as_u64(), row["episodes"].as_u64(), row["reached"].as_bool()), (Some(generations), Some(episodes), Some(reached)), "{row}");
        assert_eq!(row["wall_s"].as_f64(), Some(wall_s), "{row}");
        let line = table.lines().find(|l| l.starts_with(&format!("| {dir} |"))).unwrap_or_else(|| panic!("no row for {dir}: {table}"));
        assert!(line.starts_with(&format!("| {dir} | ant-maze | {method} | {preset} | {seed} | ")), "{line}");
        assert!(line.contains(&format!(" | {generations} | {episodes} | ")), "{line}");
        if !reached {
            assert!(line.contains(&format!("not reached in {generations}")), "{line}");
        }
    }
    // Fig. 5, named in results.json.
    let figure = out_path.join("episodes_to_goal_ant-maze.png");
    assert_eq!(json["figures"], serde_json::json!([figure.to_str().unwrap()]), "{json}");
    assert!(std::fs::read(&figure).unwrap().starts_with(PNG_MAGIC), "{} is not a PNG", figure.display());

    // Refused, and nothing written: an empty folder, a folder of no run (a run's
    // logs/), a file, a run directory with no finished generation.
    let refused_out = out_dir.path().join("never");
    let empty = tempfile::tempdir().unwrap();
    let logs = runs[0].path().join("logs");
    let file = runs[0].path().join("metrics.jsonl");
    let unstarted = Run::init("ant-maze", 1, 1, TINY);
    for (path, says) in [(empty.path(), "holds none"), (&logs, "holds none"), (&file, "neither a run directory"), (unstarted.path(), "metrics.jsonl")] {
        assert_refused(&results_sh(&[path, Path::new("--out"), &refused_out]), path, says);
        assert!(!refused_out.exists(), "results.sh wrote {} for {}", refused_out.display(), path.display());
    }
}
