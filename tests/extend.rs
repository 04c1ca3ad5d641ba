//! `launch/run.sh --resume RUN_DIR --generations G`: a run that spent its budget goes on
//! under a larger one and ends as a run started with it would have (archive.csv byte
//! for byte, metrics.jsonl but for the timings), NS-RL `nsrl+` with its overlapped
//! improvement step and one learner; config.toml records the new budget; a budget below
//! what has run, or more generations for a run that stopped at its goal, is refused
//! (exit 2) and changes nothing; the budget it already has leaves config.toml alone,
//! and a run resumed at its goal runs no generation.

use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(240);
const EXIT_BAD_INPUT: i32 = 2;
/// Six episodes a generation (4 + 2 improved) keep the three runs short.
const SMALL: &[&str] = &[
    "--set", "ga.population=4", "--set", "ga.elites=1", "--set", "rl.k=2", "--set", STEADY_PEER_TIMEOUT,
    "--set", "ddpg.steps_per_improvement=20", "--set", "ddpg.batch_size=32",
];

fn args(generations: &'static str, more: &[&'static str]) -> Vec<&'static str> {
    let mut args = vec!["ant-maze", "--preset", "nsrl+", "--sims", "1", "--seed", "5", "--generations", generations];
    args.extend(SMALL);
    args.extend(more);
    args
}

#[test]
fn a_spent_run_given_more_generations_ends_as_one_started_with_them() {
    let _serial = serial();
    let twin = ShRun::new();
    let (code, log) = twin.run(&args("3", &[]), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "twin: {log}");

    let run = ShRun::new();
    let (code, log) = run.run(&args("2", &[]), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "first part: {log}");
    assert_eq!(generations_in(&run.metrics()), [0, 1]);
    let before = std::fs::read_to_string(run.path().join("config.toml")).unwrap();

    // Fewer generations than it has run: refused, nothing changed.
    let (code, log) = run.run(&["--resume", run.path_str(), "--generations", "1", "--sims", "1"], "fewer.log", TIMEOUT);
    assert_eq!(code, Some(EXIT_BAD_INPUT), "{log}");
    assert!(log.contains("--generations 1 is fewer than the 2 generations"), "{log}");
    assert_eq!(std::fs::read_to_string(run.path().join("config.toml")).unwrap(), before);

    let (code, log) = run.run(&["--resume", run.path_str(), "--generations", "3", "--sims", "1"], "more.log", TIMEOUT);
    assert_eq!(code, Some(0), "extended: {log}");
    assert!(run.process_log("evolver.log").contains("resumed at generation 2"), "{}", run.process_log("evolver.log"));
    run.assert_gone();
    assert_eq!(run.config().run.generations, 3, "config.toml records the new budget");
    let mut same = run.config();
    same.run.run_id.clone_from(&twin.config().run.run_id);
    assert!(same == twin.config(), "the extended run's config is not the twin's but for the run id");

    let (got, expected) = (run.metrics(), twin.metrics());
    assert_eq!(generations_in(&got), [0, 1, 2]);
    for (g, (a, b)) in got.iter().zip(&expected).enumerate() {
        assert_eq!(unmeasured(a, &[]), unmeasured(b, &[]), "metrics of generation {g} differ from the run started with 3 generations");
    }
    assert!(run.archive() == twin.archive(), "archive.csv differs from the run started with 3 generations:\n{}\n---\n{}", run.archive(), twin.archive());
}

#[test]
fn more_generations_for_a_run_at_its_goal_are_refused() {
    let _serial = serial();
    // Every end is within 1,000 of the goal: generation 0 reaches it.
    let run = ShRun::new();
    let (code, log) = run.run(&args("5", &["--algo", "ns-ga", "--no-record", "--set", "run.success_threshold=1000"]), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(generations_in(&run.metrics()), [0]);
    let (code, log) = run.run(&["--resume", run.path_str(), "--generations", "9", "--no-record"], "more.log", TIMEOUT);
    assert_eq!(code, Some(EXIT_BAD_INPUT), "{log}");
    assert!(log.contains("reached its goal in generation 0 and stopped there"), "{log}");
    assert_eq!(run.config().run.generations, 5);

    // The budget it has (as a grid passes its --generations to every cell it resumes):
    // config.toml untouched, not even rewritten, and the resumed run, at its goal,
    // runs no generation.
    let config = run.path().join("config.toml");
    let written = std::fs::metadata(&config).unwrap().modified().unwrap();
    let archive = run.archive();
    let (code, log) = run.run(&["--resume", run.path_str(), "--generations", "5", "--no-record"], "same.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    assert_eq!(std::fs::metadata(&config).unwrap().modified().unwrap(), written, "config.toml was rewritten");
    assert_eq!(generations_in(&run.metrics()), [0], "a run resumed at its goal ran on");
    assert!(run.archive() == archive, "archive.csv changed");
}
