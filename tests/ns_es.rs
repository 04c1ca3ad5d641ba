//! NS-ES end to end through `launch/run.sh` (no learners): each preset runs exactly
//! the episodes its reading of the sources costs (`EsConfig::episodes_in`), fills the
//! archive as its source does, and gives the same archive with 1 and 2 sims; the
//! recording, `replay --report` and `results.sh` take an ns-es run; a run stopped with
//! SIGINT and resumed equals the uninterrupted one; the search spreads out from the
//! start; `--set es.*` on another method's run is refused.

use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::Duration;

use crate::common::*;
use shared::config::{EsConfig, Preset};

const TIMEOUT: Duration = Duration::from_secs(180);
const EXIT_BAD_INPUT: i32 = 2;
/// What run.sh exits with when its evolver stopped on SIGINT.
const EXIT_INTERRUPTED: i32 = 128 + libc::SIGINT;
/// A small NS-ES: 5 mirrored pairs around a parent from 3 members.
const PAIRS: usize = 5;
const META_POPULATION: usize = 3;
const SMALL: [&str; 4] = ["es.pairs=5", "es.meta_population=3", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100"];
const GENERATIONS: u64 = 3;

fn run_args<'a>(preset: &'a str, sims: &'a str, generations: &'a str, seed: &'a str, sets: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec!["ant-maze", "--algo", "ns-es", "--preset", preset, "--sims", sims, "--generations", generations, "--seed", seed];
    args.extend(set_flags(sets));
    args
}

fn assert_same_search(a: &ShRun, b: &ShRun, what: &str) {
    let (ma, mb) = (a.metrics(), b.metrics());
    assert_eq!(ma.len(), mb.len(), "{what}");
    for (g, (x, y)) in ma.iter().zip(&mb).enumerate() {
        assert_eq!(unmeasured(x, &SIM_KEYS), unmeasured(y, &SIM_KEYS), "{what}: metrics of generation {g} differ");
    }
    assert!(a.archive() == b.archive(), "{what}: archive.csv differs:\n{}\n---\n{}", a.archive(), b.archive());
}

/// (x, y, generation, origin) of each archive.csv row.
fn archive_rows_of(archive: &str) -> Vec<([f64; 2], u64, String)> {
    archive
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            ([f[0].parse().unwrap(), f[1].parse().unwrap()], f[2].parse().unwrap(), f[3].to_string())
        })
        .collect()
}

fn numbers(metrics: &[serde_json::Value], key: &str) -> Vec<u64> {
    metrics.iter().map(|m| m[key].as_u64().unwrap_or_else(|| panic!("no {key} in {m}"))).collect()
}

/// `launch/SCRIPT ARGS...` run to its end.
fn script(name: &str, args: &[&Path]) -> Output {
    Command::new(repo_root().join("launch").join(name)).args(args).env("NSRL_SKIP_SETUP", "1").stdin(Stdio::null()).output().unwrap()
}

/// 3 generations of `preset` with 2 sims (recorded) and with 1: the episodes the
/// preset costs, its archive rule, the same search either way; the recording, the
/// report and results.sh read the run.
fn small_run_of(preset: Preset, per_generation: u64, first_extra: u64, archive_per_generation: usize, joining_origin: &str) {
    let _serial = serial();
    let generations = GENERATIONS.to_string();
    let two = ShRun::new();
    let (code, log) = two.run(&run_args(preset.name(), "2", &generations, "5", &SMALL), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    two.assert_gone();
    let metrics = two.metrics();

    // Every episode counted: the hand-computed numbers, and the config's formula.
    let es = two.config().es.expect("an ns-es run has its [es] section");
    assert_eq!((es.pairs, es.meta_population), (PAIRS, META_POPULATION));
    assert_eq!(EsConfig { pairs: PAIRS, meta_population: META_POPULATION, ..EsConfig::for_preset(preset) }, es, "only the two set");
    let expected: Vec<u64> = (1..=GENERATIONS).map(|g| first_extra + g * per_generation).collect();
    assert_eq!(numbers(&metrics, "episodes"), expected, "{preset}");
    assert_eq!((1..=GENERATIONS).map(|g| es.episodes_in(g)).collect::<Vec<_>>(), expected, "{preset}");
    for (g, m) in metrics.iter().enumerate() {
        let ran: u64 = m["sim_episodes"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(ran, per_generation + if g == 0 { first_extra } else { 0 }, "{preset} generation {g}: {m}");
        assert!(m["parent"].as_u64().unwrap() < META_POPULATION as u64, "{m}");
        assert_eq!(m["meta_novelty"].as_array().unwrap().len(), META_POPULATION, "{m}");
        assert!(m["step_norm"].as_f64().unwrap() > 0.0, "the parent did not move: {m}");
    }

    // The archive: the initial members first, then what the preset adds each generation.
    let rows = archive_rows_of(&two.archive());
    assert_eq!(rows.len(), META_POPULATION + GENERATIONS as usize * archive_per_generation, "{preset}: {}", two.archive());
    assert!(rows[..META_POPULATION].iter().all(|r| r.1 == 0 && r.2 == "initial"), "{}", two.archive());
    assert!(rows[META_POPULATION..].iter().all(|r| r.2 == joining_origin), "{}", two.archive());
    for g in 0..GENERATIONS {
        let joined = rows[META_POPULATION..].iter().filter(|r| r.1 == g).count();
        assert_eq!(joined, archive_per_generation, "{preset} generation {g}");
    }

    // One sim: the same search, BC for BC.
    let one = ShRun::new();
    let (code, log) = one.run(&[run_args(preset.name(), "1", &generations, "5", &SMALL), vec!["--no-record"]].concat(), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    one.assert_gone();
    assert_same_search(&two, &one, "1 sim against 2");

    // The recording holds every episode and a meta-population a generation.
    let report = script("replay.sh", &[two.path(), Path::new("--report")]);
    let text = String::from_utf8_lossy(&report.stdout);
    assert!(report.status.success(), "{text}{}", stderr(&report));
    let total = expected.last().unwrap();
    assert!(text.contains(&format!("episodes: {total} recorded ({total} population, 0 improved)")), "{text}");
    assert!(text.contains(&format!("generations: {GENERATIONS} ({GENERATIONS} summaries, {GENERATIONS} populations recorded)")), "{text}");
    assert!(text.contains("an ns-es run has no improvement step"), "{text}");
    // results.sh: the run beside Table 1's NS-ES row.
    let out = script("results.sh", &[two.path(), Path::new("--out"), &two.parent().join("results")]);
    let table = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "{table}{}", stderr(&out));
    assert!(table.contains(&format!("| ant-maze | NS-ES | {} | 1 | 0 | - | - | 69220 (692.2) |", preset.name())), "{table}");
}

#[test]
fn paper_costs_2n_plus_1_plus_m_a_generation_archives_the_parent_and_is_the_same_with_1_and_2_sims() {
    // 10 perturbations, the updated parent, 3 re-evaluations (generation 0's are the
    // initial evaluation); the updated parent's BC joins the archive.
    small_run_of(Preset::Paper, (2 * PAIRS + 1 + META_POPULATION) as u64, 0, 1, "es-update");
}

#[test]
fn authors_code_costs_2n_plus_1_a_generation_archives_the_perturbations_and_is_the_same_with_1_and_2_sims() {
    // 10 perturbations and the updated parent, the 3 initial members once; every
    // perturbation's BC joins the archive.
    small_run_of(Preset::AuthorsCode, (2 * PAIRS + 1) as u64, META_POPULATION as u64, 2 * PAIRS, "es-perturbation");
}

#[test]
fn a_run_stopped_with_sigint_and_resumed_equals_the_uninterrupted_run() {
    let _serial = serial();
    // authors-code: the members' stored BCs choose the first parent after the resume,
    // and two members make a parent picked again go on from its Adam state.
    const GENERATIONS: u64 = 5;
    let sets = ["es.pairs=5", "es.meta_population=2", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100"];
    let generations = GENERATIONS.to_string();
    let args = [run_args("authors-code", "2", &generations, "9", &sets), vec!["--no-record"]].concat();
    let twin = ShRun::new();
    let (code, log) = twin.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "twin: {log}");

    let run = ShRun::new();
    let child = run.spawn(&args, "run.sh.log");
    run.wait_metrics("2 generations", TIMEOUT, |m| m.len() >= 2);
    // A generation takes about a second: the evolver is held while run.sh gets the
    // SIGINT, so it stops in the generation the test saw.
    interrupt_in_this_generation(&child, run.path());
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(EXIT_INTERRUPTED), "{}", run.log("run.sh.log"));
    run.assert_gone();
    let checkpoint: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.path().join("checkpoint.json")).unwrap()).unwrap();
    let stopped_at = checkpoint["generation"].as_u64().unwrap();
    assert!((2..GENERATIONS).contains(&stopped_at), "stopped at generation {stopped_at}: the test interrupted nothing");
    assert_eq!(run.metrics().len() as u64, stopped_at);
    assert_eq!(checkpoint["meta_population"].as_array().map(Vec::len), Some(2), "{checkpoint}");

    let (code, log) = run.run(&["--resume", run.path_str(), "--sims", "2", "--no-record"], "resume.log", TIMEOUT);
    assert_eq!(code, Some(0), "resume: {log}");
    assert!(run.process_log("evolver.log").contains(&format!("resumed at generation {stopped_at}")), "{}", run.process_log("evolver.log"));
    run.assert_gone();
    assert_eq!(generations_in(&run.metrics()), (0..GENERATIONS).collect::<Vec<_>>());
    assert_same_search(&run, &twin, "stopped and resumed against uninterrupted");
    // The resumed part took a parent the checkpoint had seen step (its Adam moments came from it).
    let parents = numbers(&twin.metrics(), "parent");
    let (before, after) = parents.split_at(stopped_at as usize);
    assert!(after.iter().any(|p| before.contains(p)), "no parent after the resume had stepped before it: {parents:?}");
}

/// Mean distance from the start (the origin) of the archive BCs of generations `from..to`.
fn mean_distance_from_start(rows: &[([f64; 2], u64, String)], from: u64, to: u64) -> f64 {
    let d: Vec<f64> = rows.iter().filter(|r| (from..to).contains(&r.1)).map(|r| r.0[0].hypot(r.0[1])).collect();
    assert!(!d.is_empty(), "no archive rows in generations {from}..{to}");
    d.iter().sum::<f64>() / d.len() as f64
}

#[test]
fn the_search_spreads_out_from_the_start() {
    let _serial = serial();
    // One member climbing the novelty of 20 perturbations a generation, each step about
    // as long as a perturbation (authors-code's sigma 0.5, Adam's step lr = 1 per gene).
    // A BC is mostly reset noise at first (one policy's final distance from the start
    // varies from 0.2 to 2.6 between episodes), so the search needs a few steps to show.
    // Measured over seeds 1-10, generations 3-5 lie 1.0 to 2.4 times as far out as
    // generation 0 (9 seeds above SPREAD); with a parent that does not move
    // (es.lr=1e-6) 1.0 to 1.4; this seed gives 2.4, its unmoving parent 1.0.
    const GENERATIONS: u64 = 6;
    const SPREAD: f64 = 1.2;
    let sets = ["es.pairs=10", "es.meta_population=1", "es.lr=1.0", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100"];
    let run = ShRun::new();
    let (code, log) = run.run(&[run_args("authors-code", "2", "6", "2", &sets), vec!["--no-record"]].concat(), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run.assert_gone();
    let rows = archive_rows_of(&run.archive());
    let (start, end) = (mean_distance_from_start(&rows, 0, 1), mean_distance_from_start(&rows, GENERATIONS / 2, GENERATIONS));
    assert!(end > SPREAD * start, "generations 3-5 lie {end:.2} from the start on average, generation 0 {start:.2}: the search did not spread");
}

#[test]
fn es_settings_on_an_ns_ga_run_are_refused() {
    let _serial = serial();
    let run = ShRun::new();
    let out = run.command(&["ant-maze", "--algo", "ns-ga", "--sims", "1", "--set", "es.sigma=0.1"]).stdout(Stdio::piped()).stderr(Stdio::piped()).output().unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("es.sigma") && err.contains("[es] holds settings of ns-es only"), "{err}");
    assert!(!run.path().exists(), "a refused run left a run directory");
}
