//! NS-LC end to end through `launch/run.sh`: each preset's episodes a generation
//! (generation 0 evaluates the initial population, each later one the offspring),
//! the same archive with 1 and 2 sims, a run stopped with Ctrl-C and resumed equal to
//! the uninterrupted one, the search spreading from the start, the preset reaching
//! the genes, the recorder and `replay --report` on an ns-lc run, and `--set lc.*`
//! refused for another method. Real processes over real shared memory, tiny budgets.

use std::process::Stdio;
use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(180);
const EXIT_BAD_INPUT: i32 = 2;
/// What run.sh exits with after Ctrl-C.
const INTERRUPTED_STATUS: i32 = 128 + libc::SIGINT;
const POPULATION: u64 = 10;
/// The paper preset's runs: offspring as many as parents, as in the paper (50 and 50).
const PAPER_OFFSPRING: u64 = 10;
/// The authors-code run: an odd number, so SBX's last pair gives one child.
const AUTHORS_OFFSPRING: u64 = 7;
/// Enough generations for the search to move and for a stop after the second to
/// leave two to run.
const PAPER_GENERATIONS: u64 = 4;
const AUTHORS_GENERATIONS: u64 = 3;
/// How much farther from the start the final parents stand than the initial
/// population, at least: seeds 5, 6, 7 give 1.9, 1.9, 2.5 after PAPER_GENERATIONS.
const SPREAD: f64 = 1.5;
/// Ctrl-C once this many generations are in metrics.jsonl.
const STOP_AFTER: usize = 2;
/// `lc.variation.gene_bound` of the authors-code preset (ns_lc.py's xl, xu).
const AUTHORS_GENE_BOUND: f32 = 10_000.0;
/// The paper preset's genes start N(0, 0.3^2) and move by 0.05 a mutation: after a
/// few generations still far inside this.
const PAPER_GENE_SCALE: f32 = 5.0;

/// run.sh's arguments for an ns-lc run of POPULATION parents, then `extra`.
fn lc_args(preset: &str, offspring: u64, generations: u64, sims: u32, seed: u64, extra: &[&str]) -> Vec<String> {
    let mut args: Vec<String> = ["ant-maze", "--algo", "ns-lc", "--preset", preset].map(String::from).to_vec();
    args.extend(["--sims".into(), sims.to_string(), "--generations".into(), generations.to_string(), "--seed".into(), seed.to_string()]);
    for s in [format!("lc.population={POPULATION}"), format!("lc.offspring={offspring}")] {
        args.extend(["--set".into(), s]);
    }
    args.extend(extra.iter().map(|a| a.to_string()));
    args
}

fn refs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

/// Generation 0 evaluates the population, each later generation the offspring.
fn expected_episodes(offspring: u64, generations: u64) -> Vec<u64> {
    (0..generations).map(|g| POPULATION + g * offspring).collect()
}

fn episodes_in(metrics: &[serde_json::Value]) -> Vec<u64> {
    metrics.iter().map(|m| m["episodes"].as_u64().unwrap()).collect()
}

/// archive.csv rows as (x, y, generation).
fn archive_points(archive: &str) -> Vec<(f64, f64, u64)> {
    archive
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[0].parse().unwrap(), f[1].parse().unwrap(), f[2].parse().unwrap())
        })
        .collect()
}

/// Mean distance of BCs from the start (every episode starts at the origin).
fn mean_distance_from_start(bcs: &[[f64; 2]]) -> f64 {
    assert!(!bcs.is_empty());
    bcs.iter().map(|b| b[0].hypot(b[1])).sum::<f64>() / bcs.len() as f64
}

/// Mean distance from the start of the BCs generation `g` added to the archive.
fn mean_spread(points: &[(f64, f64, u64)], g: u64) -> f64 {
    mean_distance_from_start(&points.iter().filter(|p| p.2 == g).map(|p| [p.0, p.1]).collect::<Vec<_>>())
}

/// The parents of the run's last checkpoint (its end), as JSON.
fn checkpoint_parents(run: &ShRun) -> Vec<serde_json::Value> {
    let checkpoint: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.path().join("checkpoint.json")).unwrap()).unwrap();
    let parents = checkpoint["parents"].as_array().unwrap_or_else(|| panic!("no parents in the checkpoint: {checkpoint}")).clone();
    assert_eq!(parents.len() as u64, POPULATION);
    parents
}

/// Every gene of the parents the run ended with.
fn checkpoint_genes(run: &ShRun) -> Vec<f32> {
    checkpoint_parents(run).iter().flat_map(|p| p["params"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap() as f32)).collect()
}

/// The checks every NS-LC run passes: its episodes, a whole archive, the method's
/// metrics in range.
fn check_run(run: &ShRun, offspring: u64, generations: u64) -> Vec<serde_json::Value> {
    let metrics = run.metrics();
    assert_eq!(episodes_in(&metrics), expected_episodes(offspring, generations), "{metrics:?}");
    assert!(metrics.iter().all(|m| m["bad_slabs"] == 0 && m["bad_policies"] == 0), "{metrics:?}");
    // Every BC evaluated joins the archive, in the generation that evaluated it.
    let points = archive_points(&run.archive());
    assert_eq!(points.len() as u64, *episodes_in(&metrics).last().unwrap());
    for (g, m) in metrics.iter().enumerate() {
        let evaluated = if g == 0 { POPULATION } else { offspring };
        assert_eq!(points.iter().filter(|p| p.2 == g as u64).count() as u64, evaluated, "generation {g}");
        let (fronts, first, kept) = (m["fronts"].as_u64().unwrap(), m["first_front"].as_u64().unwrap(), m["offspring_survived"].as_u64().unwrap());
        assert!(fronts >= 1 && first >= 1 && first <= POPULATION + evaluated, "{m}");
        assert!(kept <= evaluated.min(POPULATION), "{m}");
    }
    // Generation 0: nothing archived yet, so no novelty; everyone survives the first ranking.
    assert_eq!((metrics[0]["best_novelty"].as_f64(), metrics[0]["offspring_survived"].as_u64()), (Some(0.0), Some(POPULATION)));
    assert!(metrics[1..].iter().all(|m| m["best_novelty"].as_f64().unwrap() > 0.0), "{metrics:?}");
    metrics
}

#[test]
fn paper_preset_repeats_with_any_sims_and_across_a_stop_and_spreads() {
    let _serial = serial();
    let seed = 5;
    let one = ShRun::new();
    let args = lc_args("paper", PAPER_OFFSPRING, PAPER_GENERATIONS, 1, seed, &["--no-record"]);
    let (code, log) = one.run(&refs(&args), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    one.assert_gone();
    let metrics = check_run(&one, PAPER_OFFSPRING, PAPER_GENERATIONS);
    // Generation 0's LC: with k (15) past the population, each of the 10 counts the
    // others less fit than itself, so each pair counts once: 45 over 10.
    let pairs = POPULATION * (POPULATION - 1) / 2;
    assert_eq!(metrics[0]["mean_lc"].as_f64(), Some(pairs as f64 / POPULATION as f64), "{}", metrics[0]);
    // The preset reached the genes: N(0, 0.3^2) plus small additive steps.
    assert!(checkpoint_genes(&one).iter().all(|g| g.abs() < PAPER_GENE_SCALE));

    // The search spreads: the parents it ends with stand farther from the start than
    // the random initial population did.
    let initial = mean_spread(&archive_points(&one.archive()), 0);
    let parents = mean_distance_from_start(&checkpoint_parents(&one).iter().map(|p| [p["bc"][0].as_f64().unwrap(), p["bc"][1].as_f64().unwrap()]).collect::<Vec<_>>());
    assert!(parents > SPREAD * initial, "mean distance from the start: initial population {initial}, final parents {parents}");

    // Two sims: the same search.
    let two = ShRun::new();
    let args = lc_args("paper", PAPER_OFFSPRING, PAPER_GENERATIONS, 2, seed, &["--no-record"]);
    let (code, log) = two.run(&refs(&args), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    two.assert_gone();
    assert!(two.archive() == one.archive(), "archive.csv differs with 2 sims:\n{}\n---\n{}", two.archive(), one.archive());
    assert_eq!(two.metrics().iter().map(|m| unmeasured(m, &SIM_KEYS)).collect::<Vec<_>>(), metrics.iter().map(|m| unmeasured(m, &SIM_KEYS)).collect::<Vec<_>>());
    assert!(two.metrics().iter().all(|m| m["sim_episodes"].as_object().unwrap().len() == 2), "both sims ran episodes: {:?}", two.metrics());

    // Ctrl-C after the second generation, then --resume: the uninterrupted run.
    let stopped = ShRun::new();
    let args = lc_args("paper", PAPER_OFFSPRING, PAPER_GENERATIONS, 1, seed, &["--no-record"]);
    let child = stopped.spawn(&refs(&args), "run.sh.log");
    stopped.wait_metrics("two generations", TIMEOUT, |m| m.len() >= STOP_AFTER);
    interrupt_in_this_generation(&child, stopped.path());
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(INTERRUPTED_STATUS), "{}", stopped.log("run.sh.log"));
    stopped.assert_gone();
    let written = stopped.metrics().len() as u64;
    assert!(written < PAPER_GENERATIONS, "the run ended before Ctrl-C reached it: the test stopped nothing");
    let (code, log) = stopped.run(&["--resume", stopped.path_str(), "--sims", "1", "--no-record"], "resume.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    assert!(stopped.process_log("evolver.log").contains(&format!("resumed at generation {written}")), "{}", stopped.process_log("evolver.log"));
    stopped.assert_gone();
    assert!(stopped.archive() == one.archive(), "archive.csv differs after the stop:\n{}\n---\n{}", stopped.archive(), one.archive());
    assert_eq!(stopped.metrics().iter().map(|m| unmeasured(m, &SIM_KEYS)).collect::<Vec<_>>(), metrics.iter().map(|m| unmeasured(m, &SIM_KEYS)).collect::<Vec<_>>());
}

#[test]
fn authors_code_preset_counts_its_episodes_bounds_its_genes_and_records() {
    let _serial = serial();
    let run = ShRun::new();
    let args = lc_args("authors-code", AUTHORS_OFFSPRING, AUTHORS_GENERATIONS, 2, 6, &[]);
    let (code, log) = run.run(&refs(&args), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run.assert_gone();
    let metrics = check_run(&run, AUTHORS_OFFSPRING, AUTHORS_GENERATIONS);
    // The authors' LC against an empty archive: nothing far from the goal, 1 - 0.
    assert_eq!(metrics[0]["mean_lc"].as_f64(), Some(1.0), "{}", metrics[0]);
    assert!(metrics.iter().all(|m| (0.0..=1.0).contains(&m["best_lc"].as_f64().unwrap())), "{metrics:?}");
    // Genes uniform in the box, and still inside it after SBX and polynomial mutation.
    let genes = checkpoint_genes(&run);
    assert!(genes.iter().all(|g| g.abs() <= AUTHORS_GENE_BOUND));
    assert!(genes.iter().filter(|g| g.abs() > PAPER_GENE_SCALE).count() > genes.len() / 2, "genes are not spread over the box");

    // The recording holds every episode and every generation's evaluated population.
    let out_dir = tempfile::tempdir().unwrap();
    let out = launch("replay.sh")
        .arg(run.path())
        .args(["--report", "--out"])
        .arg(out_dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    let report: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out_dir.path().join("report.json")).unwrap()).unwrap();
    assert_eq!(report["episodes"].as_u64(), episodes_in(&metrics).last().copied(), "{report}");
    assert_eq!((report["generations"].as_u64(), report["populations"].as_u64()), (Some(AUTHORS_GENERATIONS), Some(AUTHORS_GENERATIONS)), "{report}");
    assert_eq!(report["run"]["algo"], "ns-lc", "{report}");
    // The recorder ends with its summary, a JSON line, as a learner does.
    let recorder = learner_summary(&run.process_log("recorder.log")).unwrap_or_else(|| panic!("no summary in {}", run.process_log("recorder.log")));
    assert_eq!((recorder["bad_members"].as_u64(), recorder["populations"].as_u64()), (Some(0), Some(AUTHORS_GENERATIONS)), "{recorder}");
}

#[test]
fn lc_settings_are_refused_for_another_method() {
    let _serial = serial();
    let run = ShRun::new();
    let out = run
        .command(&["ant-maze", "--algo", "ns-ga", "--sims", "1", "--set", "lc.population=12"])
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .output()
        .unwrap();
    let err = stderr(&out);
    assert_eq!(out.status.code(), Some(EXIT_BAD_INPUT), "{err}");
    assert_eq!(err.trim_end().lines().count(), 1, "{err}");
    assert!(err.contains("lc.population") && err.contains("ns-lc"), "{err}");
    assert!(!run.path().exists(), "a refused run left a run directory");
}
