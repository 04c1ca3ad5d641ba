//! The evolver's search over real processes: NS-GA spreads, runs are reproducible
//! whatever the number of sims, and a resumed run equals an uninterrupted one.

use std::process::Command;
use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(180);

/// Runs a whole initialised run with `sims` sims and returns the evolver's output.
fn run_to_end(run: &Run, sims: u32) -> std::process::Output {
    let children: Vec<_> = (0..sims).map(|i| run.sim(i)).collect();
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    for c in children {
        wait_with_timeout(c, TIMEOUT);
    }
    assert!(run.cleanup().status.success());
    out
}

/// (generation, distance of the BC from the start) for every archive row.
fn distances(archive: &str) -> Vec<(u32, f64)> {
    archive
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            let (x, y): (f64, f64) = (f[0].parse().unwrap(), f[1].parse().unwrap());
            (f[2].parse().unwrap(), x.hypot(y))
        })
        .collect()
}

#[test]
fn ns_ga_spreads_its_archive_over_generations() {
    let _serial = serial();
    let generations = 8;
    let run = Run::init("ant-maze", 1, generations, &["ga.population=10", "ga.elites=2"]);
    let out = run_to_end(&run, 2);
    assert!(out.status.success(), "{}", stderr(&out));
    let d = distances(&run.archive());
    assert_eq!(d.len(), 80);
    let mean = |gens: std::ops::Range<u32>| {
        let v: Vec<f64> = d.iter().filter(|(g, _)| gens.contains(g)).map(|(_, r)| *r).collect();
        v.iter().sum::<f64>() / v.len() as f64
    };
    let (first, later) = (mean(0..1), mean(generations / 2..generations));
    assert!(later > 1.25 * first, "BCs did not spread: generation 0 mean distance {first:.2}, later {later:.2}");
    // Generation 0 is scored against an empty archive.
    let m = run.metrics();
    assert_eq!(m[0]["best_novelty"], 0.0);
    assert!(m[1]["mean_novelty"].as_f64().unwrap() > 0.0);
}

#[test]
fn same_seed_same_archive_with_one_and_two_sims() {
    let _serial = serial();
    let one = Run::init("ant-push", 11, 3, TINY);
    assert!(run_to_end(&one, 1).status.success());
    let two = Run::init("ant-push", 11, 3, TINY);
    assert!(run_to_end(&two, 2).status.success());
    assert_eq!(one.archive(), two.archive());
    let other = Run::init("ant-push", 12, 3, TINY);
    assert!(run_to_end(&other, 2).status.success());
    assert_ne!(one.archive(), other.archive(), "the seed must matter");
}

#[test]
fn resume_gives_the_same_archive_as_an_uninterrupted_run() {
    let _serial = serial();
    let generations = 5;
    let sets = [TINY, &["run.checkpoint_every=2"]].concat();
    let whole = Run::init("ant-maze", 21, generations, &sets);
    assert!(run_to_end(&whole, 2).status.success());

    let cut = Run::init("ant-maze", 21, generations, &sets);
    let sims: Vec<_> = (0..2).map(|i| cut.sim(i)).collect();
    let evolver = cut.evolver();
    cut.wait_generations(3, TIMEOUT);
    kill(&evolver, libc::SIGTERM);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    for s in sims {
        wait_with_timeout(s, TIMEOUT);
    }
    assert!(cut.metrics().len() < generations as usize);

    // A run that has a checkpoint refuses to start over without --resume.
    let again = Command::new(bin("evolver")).args(["run", "--run-dir"]).arg(cut.path()).output().unwrap();
    assert_eq!(again.status.code(), Some(2));
    assert!(stderr(&again).contains("--resume"), "{}", stderr(&again));

    let sims: Vec<_> = (0..2).map(|i| cut.sim(i)).collect();
    let out = wait_with_timeout(cut.resumed_evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    for s in sims {
        wait_with_timeout(s, TIMEOUT);
    }
    assert!(cut.cleanup().status.success());
    assert_eq!(cut.archive(), whole.archive());
    let strip = |m: Vec<serde_json::Value>| -> Vec<(u64, u64, String)> {
        m.iter().map(|l| (l["generation"].as_u64().unwrap(), l["episodes"].as_u64().unwrap(), l["best_goal_distance"].to_string())).collect()
    };
    assert_eq!(strip(cut.metrics()), strip(whole.metrics()));
}

#[test]
fn resume_without_a_checkpoint_is_a_clear_error() {
    let run = Run::init("ant-maze", 1, 2, TINY);
    let out = Command::new(bin("evolver")).args(["run", "--resume", "--run-dir"]).arg(run.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("no checkpoint"), "{}", stderr(&out));
    assert_eq!(stderr(&out).trim_end().lines().count(), 1);
}

#[test]
fn results_tabulates_runs_to_the_goal_beside_the_paper() {
    let _serial = serial();
    // Every episode ends within 100 of the goal: the first generation reaches it.
    let reached = Run::init("ant-maze", 31, 4, &[TINY, &["run.success_threshold=100", "run.stop_at_goal=true"]].concat());
    assert!(run_to_end(&reached, 1).status.success());
    let not_reached = Run::init("ant-maze", 32, 2, TINY);
    assert!(run_to_end(&not_reached, 1).status.success());
    let out_dir = tempfile::tempdir().unwrap();
    let out = Command::new(bin("results")).arg(reached.path()).arg(not_reached.path()).arg("--out").arg(out_dir.path()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8(out.stdout).unwrap();
    // One group (same env, method and preset): 2 runs, 1 reached at generation 0, 8 episodes.
    let group = table.lines().find(|l| l.starts_with("| ant-maze | NS-GA | paper |")).unwrap_or_else(|| panic!("{table}"));
    assert!(group.starts_with("| ant-maze | NS-GA | paper | 2 | 1 | 8 (1.0) |"), "{group}");
    assert!(group.ends_with("| 33290 (665.8) | 20573 |"), "{group}");

    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out_dir.path().join("results.json")).unwrap()).unwrap();
    let runs = json["runs"].as_array().unwrap();
    for (run, metrics) in runs.iter().zip([reached.metrics(), not_reached.metrics()]) {
        let last = metrics.last().unwrap();
        assert_eq!(run["episodes"], last["episodes"]);
        assert_eq!(run["wall_s"], last["wall_s"]);
        assert_eq!(run["reached"], last["reached"]);
        assert_eq!(run["generations"].as_u64().unwrap(), metrics.len() as u64);
    }
    assert_eq!((runs[0]["reached"].as_bool(), runs[1]["reached"].as_bool()), (Some(true), Some(false)));
    assert!(table.contains("| not reached in 2 | 2 | 16 |"), "{table}");
    assert!(out_dir.path().join("episodes_to_goal_ant-maze.png").is_file());
    assert_eq!(std::fs::read_to_string(out_dir.path().join("results.md")).unwrap(), table);
}
