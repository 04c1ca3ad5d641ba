//! An NS-RL run stopped and resumed is the run that never stopped, byte for byte:
//! the learner's snapshot carries its critics and Adam state, its replay comes back
//! from the recording under the job-id rule, and each job's sampling is seeded from
//! the job.

use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(240);
const GENERATIONS: u32 = 4;
const SEED: u64 = 21;
/// k = 3 improvements of 20 DDPG steps at batch 32: quick on CPU. The authors'
/// preset keeps the actor's Adam moments across jobs, so its snapshot holds them too.
const RL: &[&str] = &["ddpg.steps_per_improvement=20", "ddpg.batch_size=32", "ddpg.reset_actor_optimizer=false"];

/// No worker is killed, and the learner must count in every generation: [`steady`].
fn sets() -> Vec<&'static str> {
    [&steady()[..], RL].concat()
}

/// Starts one learner and waits for it to have joined (warm-up done) before the
/// evolver's first generation; returns the learner's summary once the run is over.
fn one_session(run: &Run, resume: bool, stop_after: Option<usize>) -> serde_json::Value {
    let sim = run.sim(0);
    let learner = run.learner(0);
    wait_for_text(&run.learner_log(0), "joined run", TIMEOUT);
    let evolver = if resume { run.resumed_evolver() } else { run.evolver() };
    if let Some(lines) = stop_after {
        run.wait_generations(lines, TIMEOUT);
        kill(&evolver, libc::SIGTERM);
        let out = wait_with_timeout(evolver, TIMEOUT);
        assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    } else {
        let out = wait_with_timeout(evolver, TIMEOUT);
        assert!(out.status.success(), "{}", stderr(&out));
    }
    wait_with_timeout(sim, TIMEOUT);
    let out = wait_with_timeout(learner, TIMEOUT);
    assert!(out.status.success(), "learner: {}", std::fs::read_to_string(run.learner_log(0)).unwrap_or_default());
    last_json_line(&out)
}

/// What must match: the archive, and per generation the episodes, env steps and
/// the improved policies' novelty.
fn outcome(run: &Run) -> (String, Vec<(u64, u64, Option<f64>)>) {
    let metrics = run.metrics().iter().map(|m| (m["episodes"].as_u64().unwrap(), m["env_steps"].as_u64().unwrap(), m["k_novelty_after"].as_f64())).collect();
    (run.archive(), metrics)
}

#[test]
fn a_resumed_ns_rl_run_with_one_learner_equals_the_uninterrupted_one() {
    let _serial = serial();
    let whole = Run::init_algo("ant-maze", "ns-rl", SEED, GENERATIONS, &sets());
    let recorder = whole.recorder();
    one_session(&whole, false, None);
    wait_with_timeout(recorder, TIMEOUT);
    assert!(whole.metrics().iter().all(|m| m["rl_step"] == "ran"), "{:?}", whole.metrics());
    let expected = outcome(&whole);
    assert_eq!(expected.1.len(), GENERATIONS as usize);
    assert!(whole.cleanup().status.success());

    let stopped = Run::init_algo("ant-maze", "ns-rl", SEED, GENERATIONS, &sets());
    let recorder = stopped.recorder();
    let first = one_session(&stopped, false, Some(2));
    // The warm-up needs the whole recording: the recorder has left once it ends.
    wait_with_timeout(recorder, TIMEOUT);
    assert_eq!(first["state_from_job"], serde_json::Value::Null, "{first}");
    let checkpoint: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(stopped.path().join("checkpoint.json")).unwrap()).unwrap();
    let resume_at = checkpoint["generation"].as_u64().unwrap();
    assert!((2..GENERATIONS as u64).contains(&resume_at), "resumed at {resume_at}");
    let first_job = checkpoint["next_learn_job"].as_u64().unwrap();

    let second = one_session(&stopped, true, None);
    assert_eq!(second["state_from_job"].as_u64(), Some(first_job), "{second}");
    // The re-run generation's episodes came twice (recorded and live): taken once.
    assert_eq!((second["bad_slabs"].as_u64(), second["missing_episodes"].as_u64(), second["lost_slabs"].as_u64()), (Some(0), Some(0), Some(0)), "{second}");
    let log = std::fs::read_to_string(stopped.learner_log(0)).unwrap();
    assert!(log.contains("warmed the replay from 1 recording(s)"), "{log}");
    assert!(log.contains(&format!("critic and Adam state it had before learn job {first_job}")), "{log}");

    let got = outcome(&stopped);
    assert_eq!(got.1, expected.1, "metrics differ");
    assert!(got.0 == expected.0, "archive.csv differs:\n{}\n---\n{}", got.0, expected.0);
    assert!(stopped.cleanup().status.success());
}
