//! The `nsrl+` preset (docs/reference.md#nsrl-plus) through `launch/run.sh`: its
//! config holds every ingredient, a tiny run accounts for its episodes exactly
//! (overlapped schedule: N in generation 0, N + k after), every evaluated BC joins
//! the archive once, the learner's diagnostics are finite, and one learner gives the
//! same archive with one sim and with two.

use std::time::Duration;

use crate::common::*;
use shared::config::{Goals, Preset, RunConfig, Schedule};

const TIMEOUT: Duration = Duration::from_secs(300);
const GENERATIONS: u64 = 3;
/// ga.population and rl.k of [`TINY`].
const POPULATION: u64 = 8;
const K: u64 = 3;
const UPDATES: u64 = 20;

fn plus_run(sims: &str) -> ShRun {
    let generations = GENERATIONS.to_string();
    let updates = format!("ddpg.steps_per_improvement={UPDATES}");
    let mut args: Vec<&str> = vec!["ant-maze", "--preset", "nsrl+", "--sims", sims, "--generations", &generations, "--seed", "5", "--no-record"];
    let sets: Vec<&str> = [&steady()[..], &[updates.as_str()]].concat();
    args.extend(set_flags(&sets));
    let run = ShRun::new();
    let (code, log) = run.run(&args, "run.sh.log", TIMEOUT);
    assert_eq!(code, Some(0), "{log}");
    run.assert_gone();
    run
}

#[test]
fn an_nsrl_plus_run_counts_its_episodes_and_gives_the_same_archive_with_two_sims() {
    let _serial = serial();
    let one = plus_run("1");
    let cfg = one.config();
    let expected = RunConfig::from_preset(cfg.run.clone(), Preset::NsrlPlus);
    assert_eq!(cfg.run.preset, "nsrl+");
    assert_eq!((cfg.rl.schedule, cfg.rl.goals), (Schedule::Overlapped, Goals::PerPolicy));
    assert_eq!((cfg.ga.init_std, cfg.ddpg.hindsight, cfg.ddpg.tau), (expected.ga.init_std, expected.ddpg.hindsight, expected.ddpg.tau));
    assert_eq!((cfg.ga.init_position_scale, cfg.ga.lineage_weight), (expected.ga.init_position_scale, expected.ga.lineage_weight));
    assert!(cfg.ga.init_std < 0.3 && cfg.ga.init_position_scale < 1.0 && cfg.ga.lineage_weight > 0.0 && cfg.ddpg.hindsight > 0.0, "nsrl+ differs from the sources: {cfg:?}");

    let metrics = one.metrics();
    assert_eq!(generations_in(&metrics), (0..GENERATIONS).collect::<Vec<_>>());
    assert_eq!(metrics[0]["episodes"], POPULATION, "{}", metrics[0]);
    for (g, m) in metrics.iter().enumerate().skip(1) {
        assert_eq!(m["episodes"], POPULATION + g as u64 * (POPULATION + K), "{m}");
        assert_eq!((m["rl_step"].as_str(), m["updates"].as_u64()), (Some("ran"), Some(K * UPDATES)), "{m}");
        for key in ["critic_loss", "actor_loss", "mean_q", "sim_busy", "learner_busy"] {
            assert!(m[key].as_f64().is_some_and(f64::is_finite), "{key}: {m}");
        }
    }
    let archive = one.archive();
    let episodes = metrics.last().unwrap()["episodes"].as_u64().unwrap();
    assert_eq!(archive_rows(&archive) as u64, episodes, "every evaluated BC joins the archive once");

    let two = plus_run("2");
    assert!(two.archive() == archive, "archive.csv differs with 2 sims:\n{}\n---\n{archive}", two.archive());
    let search = |run: &ShRun| run.metrics().iter().map(|m| unmeasured(m, &SIM_KEYS)).collect::<Vec<_>>();
    assert_eq!(search(&two), search(&one));
}
