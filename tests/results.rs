//! `launch/results.sh` end to end on run directories that `launch/run.sh` made: the
//! table, results.json, Fig. 5 and Figs. 6-8 agree with each run's own metrics.jsonl,
//! archive.csv and config.toml, the archive figure shows each group's median run in
//! every panel, and what is not a finished run directory is refused on one line
//! (exit 2) before anything is written.

use std::path::Path;
use std::process::Output;
use std::time::Duration;

use crate::common::*;
use recorder::figures::{archive_grid_panel, archive_grid_size, pixels_of, pixels_of_within, read_png, ARCHIVE_SHARES_PCT, POPULATION};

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

/// (reached, episodes, best goal distance) up to the first generation that reached
/// the goal, from the run's own metrics.jsonl.
fn outcome(run: &ShRun) -> (bool, u64, f64) {
    let metrics = run.metrics();
    let last = metrics.iter().find(|m| m["reached"] == true).unwrap_or_else(|| metrics.last().unwrap());
    (last["reached"] == true, last["episodes"].as_u64().unwrap(), last["best_goal_distance"].as_f64().unwrap())
}

/// The median run of a group as docs/reference.md#median-run defines it: those that
/// reached by episodes, then the rest by best goal distance, ties by seed; the lower
/// middle one.
fn median<'a>(runs: &[&'a ShRun]) -> &'a ShRun {
    let mut ranked: Vec<(&ShRun, (bool, u64, f64), u64)> = runs.iter().map(|r| (*r, outcome(r), r.config().run.seed)).collect();
    ranked.sort_by(|(_, a, sa), (_, b, sb)| {
        let by_outcome = if a.0 != b.0 { b.0.cmp(&a.0) } else if a.0 { a.1.cmp(&b.1) } else { a.2.total_cmp(&b.2) };
        by_outcome.then(sa.cmp(sb))
    });
    ranked[(ranked.len() - 1) / 2].0
}

/// Generations of archive.csv's rows (after the header).
fn archive_generations(run: &ShRun) -> Vec<u64> {
    run.archive().lines().skip(1).map(|l| l.split(',').nth(2).unwrap().parse().unwrap()).collect()
}

/// Exit 2 and one line on stderr that names `path` and says `says`.
fn assert_refused(out: &Output, path: &Path, says: &str) {
    let err = stderr(out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{}: {err}", path.display());
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains(path.to_str().unwrap()) && err.contains(says), "{err}");
}

#[test]
fn results_sh_tables_and_draws_runs_as_their_own_files_say_and_refuses_what_is_not_a_run() {
    let _serial = serial();
    // Two NS-GA runs make a group with a median to pick.
    let runs = [finished_run("ns-ga", "paper", "3", "2"), finished_run("ns-rl", "authors-code", "4", "3"), finished_run("ns-ga", "paper", "5", "2")];
    let out_dir = tempfile::tempdir().unwrap();
    let out_path = out_dir.path().join("results");
    // One run directory named as itself, one by the folder that holds it.
    let out = results_sh(&[runs[0].path(), runs[1].parent(), runs[2].path(), Path::new("--out"), &out_path]);
    assert!(out.status.success(), "{}", stderr(&out));
    let table = String::from_utf8(out.stdout).unwrap();
    assert_eq!(std::fs::read_to_string(out_path.join("results.md")).unwrap(), table);
    let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out_path.join("results.json")).unwrap()).unwrap();
    assert_eq!(json["runs"].as_array().unwrap().len(), 3, "{json}");
    assert_eq!(json["groups"].as_array().unwrap().len(), 2, "one group per method and preset: {json}");

    for (run, (method, algo, preset, seed)) in runs.iter().zip([("NS-GA", "ns-ga", "paper", 3), ("NS-RL", "ns-rl", "authors-code", 4), ("NS-GA", "ns-ga", "paper", 5)]) {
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
    // Fig. 5 and Figs. 6-8, named in results.json and shown in results.md's section of the env.
    let figure = out_path.join("episodes_to_goal_ant-maze.png");
    let archive_figure = out_path.join("archive_ant-maze.png");
    assert_eq!(json["figures"], serde_json::json!([figure.to_str().unwrap(), archive_figure.to_str().unwrap()]), "{json}");
    for f in [&figure, &archive_figure] {
        assert!(std::fs::read(f).unwrap().starts_with(PNG_MAGIC), "{} is not a PNG", f.display());
    }
    assert!(table.contains("\n## ant-maze\n") && table.contains("](episodes_to_goal_ant-maze.png)") && table.contains("](archive_ant-maze.png)"), "{table}");

    // Each group's median run, in Table 1's order (NS-GA, then NS-RL), is named as such
    // and is its row of the archive figure, labelled by method alone (one preset each).
    let medians = [median(&[&runs[0], &runs[2]]), &runs[1]];
    let groups = json["groups"].as_array().unwrap();
    let rows = json["envs"][0]["archive_rows"].as_array().unwrap();
    assert_eq!((groups.len(), rows.len(), json["envs"][0]["archive"].as_str()), (2, 2, archive_figure.to_str()), "{json}");
    for ((group, row), (run, method)) in groups.iter().zip(rows).zip(medians.iter().zip(["NS-GA", "NS-RL"])) {
        assert_eq!((group["median_run"].as_str(), row["run"].as_str()), (Some(run.path_str()), Some(run.path_str())), "{group} {row}");
        let label: Vec<&str> = row["label"].as_array().unwrap().iter().map(|l| l.as_str().unwrap()).collect();
        let seed = format!("seed {}", run.config().run.seed);
        assert_eq!(&label[..2], [method, seed.as_str()], "{row}");
        // Each panel holds the BCs of archive.csv up to its generations, and they grow.
        let (generations, ..) = expected(run);
        assert_eq!(row["generations"].as_u64(), Some(generations), "{row}");
        let rows_of = archive_generations(run);
        let panels = row["panels"].as_array().unwrap();
        for (panel, pct) in panels.iter().zip(ARCHIVE_SHARES_PCT) {
            let shown = (generations * u64::from(pct)).div_ceil(100);
            assert_eq!(panel["generations"].as_u64(), Some(shown), "{row}");
            assert_eq!(panel["bcs"].as_u64(), Some(rows_of.iter().filter(|&&g| g < shown).count() as u64), "{row}");
        }
    }

    // The figure: a row per group, five panels each, and each panel has the BCs' dots
    // (no learner ran, so all of them the population's colour), more as the run goes on.
    let (w, h, px) = read_png(&archive_figure).unwrap();
    assert_eq!((w, h), archive_grid_size(2));
    assert_eq!((w, h), (1322, 610));
    let spec = shared::env::EnvName::AntMaze.spec();
    let mut in_panels = 0;
    for row in 0..2 {
        let dots: Vec<usize> = (0..ARCHIVE_SHARES_PCT.len()).map(|c| pixels_of_within(&px, w, archive_grid_panel(&spec, row, c), POPULATION)).collect();
        assert!(dots.iter().all(|&d| d > 0), "row {row}: an empty panel: {dots:?}");
        assert!(dots.windows(2).all(|p| p[0] <= p[1]) && dots[0] < dots[4], "row {row}: the archive does not grow: {dots:?}");
        in_panels += dots.iter().sum::<usize>();
    }
    // Every dot lies in a panel (the walls keep the ant inside the maze): outside them
    // is only the legend's 10 x 10 swatch.
    assert_eq!(pixels_of(&px, POPULATION) - in_panels, 100);

    // --corridor-at: the furthest along the U (x in the first corridor, y < 4; 16 + y
    // in the second, y < 12; 32 + 16 - x in the last) of the BCs of the generations
    // within each budget, worked out here from archive.csv; "-" past what was run.
    let episodes: Vec<u64> = runs[0].metrics().iter().map(|m| m["episodes"].as_u64().unwrap()).collect();
    let along = |x: f64, y: f64| if y < 4.0 { x } else if y < 12.0 { 16.0 + y } else { 48.0 - x };
    let furthest = |upto: u64| {
        let rows = runs[0].archive().lines().skip(1).map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap_or(0.0)).collect::<Vec<_>>()).collect::<Vec<_>>();
        rows.iter().filter(|r| r[2] as u64 <= upto).map(|r| along(r[0], r[1])).fold(f64::NEG_INFINITY, f64::max)
    };
    let budgets = format!("{},{},{}", episodes[0], episodes[1], episodes[1] + 1);
    let out = results_sh(&[runs[0].path(), Path::new("--corridor-at"), Path::new(&budgets)]);
    assert!(out.status.success(), "{}", stderr(&out));
    let text = String::from_utf8(out.stdout).unwrap();
    let want = format!("| {} | 3 | not reached | 2 | {} | {:.0} | {:.0} | - |", runs[0].path_str(), episodes[1], furthest(0), furthest(1));
    assert_eq!(text.lines().nth(2), Some(want.as_str()), "{text}");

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
