//! The learner process in a real run: the evolver, sims and a learner over real
//! iceoryx2 shared memory. (Its improvement jobs are tested against a fake evolver
//! in learner/tests/serve.rs.) Also launch/attach-learner.sh's checks.

use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(120);
const EPISODE_STEPS: u64 = 500;

#[test]
fn a_learner_takes_every_episode_of_a_run_and_leaves_when_it_ends() {
    let _serial = serial();
    // Exact counts: no sim may be taken for dead and run a job twice.
    let run = Run::init("ant-maze", 9, 3, &steady());
    let learner = run.learner(0);
    // Subscribed before the first episode is published, it must see every one.
    wait_for_text(&run.learner_log(0), "joined run", TIMEOUT);
    let sims = [run.sim(0), run.sim(1)];
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("learner 0 attached"), "{}", stderr(&out));
    for sim in sims {
        assert!(wait_with_timeout(sim, TIMEOUT).status.success(), "sim did not leave cleanly");
    }
    let learner_out = wait_with_timeout(learner, TIMEOUT);
    let log = std::fs::read_to_string(run.learner_log(0)).unwrap();
    assert!(learner_out.status.success(), "{log}");

    let metrics = run.metrics();
    let last = metrics.last().expect("metrics");
    assert_eq!(last["learners"], 1, "the evolver did not count the learner: {last}");
    let episodes = last["episodes"].as_u64().unwrap();
    assert_eq!(episodes, 3 * 8);
    let stdout = String::from_utf8(learner_out.stdout).unwrap();
    let summary: serde_json::Value = serde_json::from_str(stdout.lines().last().expect("summary line")).unwrap();
    assert_eq!(summary["exit"], "run-over", "{summary}");
    assert_eq!(summary["run_id"], run.id.as_str());
    assert_eq!(summary["slabs"], episodes, "{summary}");
    assert_eq!(summary["lost_slabs"], 0, "{summary}");
    assert_eq!(summary["transitions"], episodes * EPISODE_STEPS, "{summary}");
    assert_eq!(summary["replay"], episodes * EPISODE_STEPS, "{summary}");
    // NS-GA gives learners no jobs.
    assert_eq!(summary["jobs_received"], 0, "{summary}");

    assert!(run.cleanup().status.success());
    assert!(run.shm_files().is_empty(), "{:?}", run.shm_files());
}

#[test]
fn attach_learner_refuses_what_is_not_a_running_run() {
    let _serial = serial();
    let attach = |args: &[&str]| launch("attach-learner.sh").args(args).output().unwrap();

    let out = attach(&["--help"]);
    assert!(out.status.success() && String::from_utf8_lossy(&out.stdout).contains("--learner-id"));

    let empty = tempfile::tempdir().unwrap();
    let dir = empty.path().to_str().unwrap();
    let out = attach(&[dir]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("is not a run directory"), "{}", stderr(&out));
    let out = attach(&[dir, "--device", "gpu"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains("valid choices: auto, cpu, cuda"), "{}", stderr(&out));

    // A run directory whose evolver is not running: nothing is started.
    let run = Run::init("ant-maze", 1, 1, TINY);
    let out = attach(&[run.path().to_str().unwrap(), "--device", "cpu"]);
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("no evolver is running"), "{}", stderr(&out));
    assert!(out.stdout.is_empty());
    assert!(!run.path().join("logs").exists(), "a learner was started");
}
