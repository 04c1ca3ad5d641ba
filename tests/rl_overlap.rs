//! NS-RL's overlapped schedule (`rl.schedule = "overlapped"`, docs/reference.md#rl-overlap)
//! through `launch/run.sh`: its episodes add up (N in generation 0, N + k after), every
//! evaluated BC joins the archive once, one learner gives the same archive with one
//! sim and with two, a Ctrl-C and `--resume` give the run that never stopped, and the
//! presets' default stays the sequential schedule.

use std::time::Duration;

use crate::common::*;
use shared::config::Schedule;

const TIMEOUT: Duration = Duration::from_secs(300);
const GENERATIONS: u64 = 4;
/// ga.population and rl.k of [`TINY`].
const POPULATION: u64 = 8;
const K: u64 = 3;
/// 20 DDPG updates at the authors' batch of 32: quick on CPU.
const SMALL_RL: &[&str] = &["ddpg.steps_per_improvement=20"];
const OVERLAPPED: &str = "rl.schedule=overlapped";
const INTERRUPTED_STATUS: i32 = 128 + libc::SIGINT;

/// run.sh's arguments for an authors-code NS-RL run of [`GENERATIONS`] on `sims`
/// sims and one learner, recorded (a resumed learner warms its replay from it).
fn args(sims: &str, seed: &str, sets: &[&str]) -> Vec<String> {
    let generations = GENERATIONS.to_string();
    let mut args: Vec<&str> = vec!["ant-maze", "--algo", "ns-rl", "--preset", "authors-code", "--sims", sims, "--generations", &generations, "--seed", seed];
    let sets: Vec<&str> = [&steady()[..], SMALL_RL, sets].concat();
    args.extend(set_flags(&sets));
    args.into_iter().map(String::from).collect()
}

fn refs(args: &[String]) -> Vec<&str> {
    args.iter().map(String::as_str).collect()
}

fn finished_run(args: &[String]) -> ShRun {
    let run = ShRun::new();
    let (code, log) = run.run(&refs(args), "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run.assert_gone();
    run
}

/// The metrics two runs of one search share: all but the timings and which sim ran what.
fn search_of(run: &ShRun) -> Vec<serde_json::Value> {
    run.metrics().iter().map(|m| unmeasured(m, &SIM_KEYS)).collect()
}

#[test]
fn overlapped_episodes_add_up_and_the_archive_is_the_same_with_two_sims_and_across_a_resume() {
    let _serial = serial();
    let one = finished_run(&args("1", "7", &[OVERLAPPED]));
    assert_eq!(one.config().rl.schedule, Schedule::Overlapped);
    let metrics = one.metrics();
    assert_eq!(generations_in(&metrics), (0..GENERATIONS).collect::<Vec<_>>());

    // Generation 0 evaluates its population and asks for k improvements; each later
    // one evaluates its population and the k policies improved meanwhile.
    assert!(metrics[0]["rl_step"].as_str().unwrap().contains("generation 0"), "{}", metrics[0]);
    assert_eq!(metrics[0]["episodes"], POPULATION);
    assert_eq!((metrics[0]["rl_descended"].as_f64(), metrics[0]["closest_rl_improvements"].as_u64()), (Some(0.0), Some(0)), "{}", metrics[0]);
    for (g, m) in metrics.iter().enumerate().skip(1) {
        // From generation 1 on, the k improved policies' evaluations are in the batch.
        assert!(m["rl_descended"].as_f64().unwrap() >= K as f64 / (POPULATION + K) as f64, "{m}");
        assert_eq!((m["rl_step"].as_str(), m["learner_jobs"]["0"].as_u64()), (Some("ran"), Some(K)), "{m}");
        assert_eq!(m["episodes"], POPULATION + g as u64 * (POPULATION + K), "{m}");
        assert_eq!(m["updates"], K * 20, "{m}");
        assert!(m["k_novelty_before"].is_number() && m["k_novelty_after"].is_number(), "{m}");
        assert!(m["k_weight_change"].as_f64().is_some_and(|c| c > 0.0), "the learners moved no policy: {m}");
        assert!(m["replaced"].as_u64().unwrap() <= K, "{m}");
    }
    let episodes = POPULATION + (GENERATIONS - 1) * (POPULATION + K);
    let archive = one.archive();
    assert_eq!(archive_rows(&archive) as u64, episodes, "every evaluated BC joins the archive once");
    assert_eq!(archive.lines().filter(|l| l.contains(",rl-improved,")).count() as u64, (GENERATIONS - 1) * K);
    let summary = learner_summary(&one.process_log("learner-0.log")).expect("the learner's summary");
    assert_eq!(summary["jobs_done"].as_u64(), Some((GENERATIONS - 1) * K), "{summary}");

    // Two sims: the same search.
    let two = finished_run(&args("2", "7", &[OVERLAPPED]));
    assert!(two.archive() == archive, "archive.csv differs with 2 sims:\n{}\n---\n{archive}", two.archive());
    assert_eq!(search_of(&two), search_of(&one));
    assert!(two.metrics().iter().any(|m| m["sim_episodes"].as_object().unwrap().len() == 2), "the second sim never worked: {:?}", two.metrics());

    // Ctrl-C after two generations, then --resume: the run that never stopped.
    let stopped = ShRun::new();
    let child = stopped.spawn(&refs(&args("1", "7", &[OVERLAPPED])), "run.sh.log");
    stopped.wait_metrics("two generations", TIMEOUT, |m| m.len() >= 2);
    interrupt_in_this_generation(&child, stopped.path());
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(INTERRUPTED_STATUS), "{}", stopped.log("run.sh.log"));
    stopped.assert_gone();
    let written = stopped.metrics().len() as u64;
    assert!(written < GENERATIONS, "the run ended before Ctrl-C reached it: the test stopped nothing");
    let checkpoint: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(stopped.path().join("checkpoint.json")).unwrap()).unwrap();
    assert_eq!(checkpoint["pending_learn"].as_array().map(Vec::len), Some(K as usize), "the requests for the next generation are checkpointed");
    let (code, log) = stopped.run(&["--resume", stopped.path_str(), "--sims", "1"], "resume.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    stopped.assert_gone();
    assert!(stopped.process_log("evolver.log").contains(&format!("resumed at generation {written}")), "{}", stopped.process_log("evolver.log"));
    assert!(stopped.archive() == archive, "archive.csv differs after the stop:\n{}\n---\n{archive}", stopped.archive());
    assert_eq!(search_of(&stopped), search_of(&one));
}

#[test]
fn the_presets_run_sequentially_unless_told_otherwise() {
    let _serial = serial();
    let paper = |sets: &[&str]| {
        let generations = "2";
        let mut args: Vec<&str> = vec!["ant-maze", "--algo", "ns-rl", "--sims", "1", "--generations", generations, "--seed", "3", "--no-record"];
        let sets: Vec<&str> = [&steady()[..], SMALL_RL, &["ddpg.batch_size=32"], sets].concat();
        args.extend(set_flags(&sets));
        finished_run(&args.into_iter().map(String::from).collect::<Vec<_>>())
    };
    let default = paper(&[]);
    assert_eq!(default.config().rl.schedule, Schedule::Sequential);
    let explicit = paper(&["rl.schedule=sequential"]);
    assert!(explicit.archive() == default.archive(), "archive.csv differs:\n{}\n---\n{}", explicit.archive(), default.archive());
    assert_eq!(search_of(&explicit), search_of(&default));
    // Algorithm 1's accounting: N + k episodes in every generation, generation 0 too.
    for (g, m) in default.metrics().iter().enumerate() {
        assert_eq!((m["rl_step"].as_str(), m["episodes"].as_u64()), (Some("ran"), Some((g as u64 + 1) * (POPULATION + K))), "{m}");
    }

    let bad = ShRun::new();
    let (code, log) = bad.run(&["ant-maze", "--algo", "ns-rl", "--set", "rl.schedule=parallel"], "bad.log", TIMEOUT);
    assert_eq!(code, Some(2), "{log}");
    assert!(log.contains("rl.schedule=parallel") && log.contains("overlapped"), "{log}");
}
