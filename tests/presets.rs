//! The `authors-code` preset end to end, through `launch/run.sh --preset authors-code`
//! (the preset of the 93-generation NS-RL result): config.toml holds the authors'
//! numbers (docs/reference.md#presets), every improved policy replaces its original,
//! the learner runs the authors' DDPG (a FIFO replay of 10,000 transitions), and one
//! learner gives the same archive with one sim and with two.

use std::time::Duration;

use crate::common::*;
use shared::config::{Mutation, ReplayKind, Replacement, RewardBonus};

const TIMEOUT: Duration = Duration::from_secs(300);
const GENERATIONS: u64 = 3;
const POPULATION: u64 = 8;
/// rl.k of [`TINY`].
const K: u64 = 3;
const EPISODE_STEPS: u64 = 500;
/// The authors' replay: a FIFO of the newest 10,000 transitions.
const AUTHORS_REPLAY: u64 = 10_000;

/// A finished authors-code NS-RL run on `sims` sims. Only the GA's size and the
/// transport's timeouts are set: every DDPG number is the preset's.
fn authors_code_run(sims: &str) -> ShRun {
    let run = ShRun::new();
    let generations = GENERATIONS.to_string();
    let mut args = vec!["ant-maze", "--algo", "ns-rl", "--preset", "authors-code", "--sims", sims, "--generations", &generations, "--seed", "5", "--no-record"];
    args.extend(set_flags(TINY));
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{sims} sim(s): {log}");
    run
}

#[test]
fn authors_code_replaces_every_improved_policy_and_gives_the_same_archive_with_one_and_two_sims() {
    let _serial = serial();
    let one = authors_code_run("1");

    // config.toml: the authors' numbers, whatever --set did not name.
    let cfg = one.config();
    assert_eq!(cfg.run.preset, "authors-code");
    assert_eq!((cfg.ga.population, cfg.ga.elites, cfg.rl.k), (POPULATION as usize, 2, K as usize));
    assert_eq!(cfg.ga.mutation_prob, 1.0);
    assert_eq!(cfg.ga.mutation, Mutation::Multiplicative { gene_prob: 0.9, std: 0.1 });
    assert_eq!((cfg.rl.replacement, cfg.rl.select_on_improved_novelty), (Replacement::Always, false));
    let d = &cfg.ddpg;
    assert_eq!((d.tau, d.batch_size, d.steps_per_improvement), (0.05, 32, 100));
    assert_eq!((d.replay_capacity, d.replay_kind), (AUTHORS_REPLAY as usize, ReplayKind::Fifo));
    assert_eq!((d.reward_bonus, d.terminal_at_episode_end, d.target_action_clip, d.reset_actor_optimizer), (RewardBonus::None, false, Some(30.0), false));

    // Every generation improved k policies with the one learner, and all k replaced
    // their originals (the rule itself, against the paper's, is unit-tested in
    // evolver/src/search/ns_rl.rs). Generation 0 scores its population 0 (an empty
    // archive); its improved policies are scored against that population, one at a
    // time (docs/reference.md#novelty), so they score more.
    let metrics = one.metrics();
    assert_eq!(generations_in(&metrics), (0..GENERATIONS).collect::<Vec<_>>());
    for m in &metrics {
        assert_eq!((m["rl_step"].as_str(), m["learner_jobs"]["0"].as_u64()), (Some("ran"), Some(K)), "{m}");
        assert_eq!(m["replaced"], K, "an improved policy did not replace its original: {m}");
        assert!(m["k_weight_change"].as_f64().is_some_and(|c| c > 0.0), "the learners moved no policy: {m}");
        // The k improved policies' own evaluations descend from an improvement.
        assert!(m["rl_descended"].as_f64().unwrap() >= K as f64 / (POPULATION + K) as f64, "{m}");
    }
    // Generation 0's population is the initial one: only the improved are descended.
    assert_eq!(metrics[0]["rl_descended"].as_f64(), Some(K as f64 / (POPULATION + K) as f64), "{}", metrics[0]);
    assert_eq!(metrics[0]["k_novelty_before"].as_f64(), Some(0.0), "{}", metrics[0]);
    assert!(metrics[0]["k_novelty_after"].as_f64().is_some_and(|n| n > 0.0), "{}", metrics[0]);
    let episodes = GENERATIONS * (POPULATION + K);
    assert_eq!(metrics.last().unwrap()["episodes"], episodes);
    let archive = one.archive();
    assert_eq!(archive_rows(&archive) as u64, episodes, "every BC joins the archive");
    assert_eq!(archive.lines().filter(|l| l.contains(",rl-improved,")).count() as u64, GENERATIONS * K);

    // The learner ran the authors' DDPG: its replay filled up to the FIFO's 10,000
    // transitions and stayed there, though it took more.
    let log = one.process_log("learner-0.log");
    assert!(log.contains(&format!("replay capacity {AUTHORS_REPLAY} (Fifo)")), "{log}");
    let summary = learner_summary(&log).unwrap_or_else(|| panic!("no summary in the learner's log: {log}"));
    assert_eq!((summary["exit"].as_str(), summary["jobs_done"].as_u64()), (Some("run-over"), Some(GENERATIONS * K)), "{summary}");
    assert_eq!(summary["replay"], AUTHORS_REPLAY, "{summary}");
    // By its last job it had every episode but the last generation's improved ones.
    let pushed = summary["transitions"].as_u64().unwrap();
    assert!(pushed >= (episodes - K) * EPISODE_STEPS && pushed > AUTHORS_REPLAY, "{summary}");

    let two = authors_code_run("2");
    assert!(two.archive() == archive, "archives differ between 1 and 2 sims:\n{archive}\n---\n{}", two.archive());
    let two_metrics = two.metrics();
    assert!(two_metrics.iter().any(|m| m["sim_episodes"].as_object().unwrap().len() == 2), "the second sim never worked: {two_metrics:?}");
    for (a, b) in metrics.iter().zip(&two_metrics) {
        for key in ["episodes", "env_steps", "replaced", "k_novelty_before", "k_novelty_after", "best_goal_distance"] {
            assert_eq!(a[key], b[key], "{key} differs in generation {}", a["generation"]);
        }
    }
    one.assert_gone();
    two.assert_gone();
}
