//! NS-RL over real processes: the improvement step with learners that come and go.

use std::time::Duration;

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(240);
/// k = 3 improvements of 20 DDPG steps: enough to exercise the step, quick on CPU.
const RL: &[&str] = &["ddpg.steps_per_improvement=20", "ddpg.batch_size=32"];

fn sets() -> Vec<&'static str> {
    [TINY, RL].concat()
}

/// [`sets`] with [`steady`]'s peer timeout, for runs whose learners must count in
/// every generation.
fn steady_sets() -> Vec<&'static str> {
    [&steady()[..], RL].concat()
}

/// Runs `run` to its end on `sims` sims and learner 0, which joins before the evolver
/// starts so that every generation has its RL step; returns the evolver's output.
fn run_with_one_learner(run: &Run, sims: u32) -> std::process::Output {
    let sims: Vec<_> = (0..sims).map(|i| run.sim(i)).collect();
    let learner = run.learner(0);
    wait_for_text(&run.learner_log(0), "joined run", TIMEOUT);
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    for s in sims {
        wait_with_timeout(s, TIMEOUT);
    }
    wait_with_timeout(learner, TIMEOUT);
    out
}

fn learner_jobs(m: &serde_json::Value, id: &str) -> u64 {
    m["learner_jobs"].get(id).and_then(|v| v.as_u64()).unwrap_or(0)
}

#[test]
fn without_learners_ns_rl_runs_as_ns_ga_and_says_so() {
    let _serial = serial();
    let run = Run::init_algo("ant-maze", "ns-rl", 2, 2, &steady_sets());
    let sim = run.sim(0);
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(sim, TIMEOUT);
    for m in run.metrics() {
        assert!(m["rl_step"].as_str().unwrap().contains("no learner attached"), "{m}");
        for key in ["k_novelty_before", "critic_loss", "mean_q", "replay_size", "updates_per_s", "learner_busy", "learner_busy_run"] {
            assert_eq!(m[key], serde_json::Value::Null, "{key}: {m}");
        }
        assert!(m["sim_busy"].as_f64().is_some_and(|b| b > 0.0), "{m}");
    }
    assert_eq!(run.metrics().last().unwrap()["episodes"], 16);
    assert!(run.cleanup().status.success());
}

#[test]
fn attached_learner_shares_jobs_and_a_killed_one_does_not_hang_the_run() {
    let _serial = serial();
    // Until stopped: how many generations pass while the attached learner starts
    // libtorch is the machine's business.
    let run = Run::init_algo("ant-maze", "ns-rl", 3, UNTIL_STOPPED, &sets());
    let sims = [run.sim(0), run.sim(1)];
    let first = run.learner(0);
    let evolver = run.evolver();
    run.wait_generations(2, TIMEOUT);

    // Attach a second learner with the user's script, to the running run.
    let attach = launch("attach-learner.sh")
        .arg(run.path())
        .args(["--learner-id", "1", "--device", "cpu"])
        .output()
        .unwrap();
    assert!(attach.status.success(), "attach: {}", stderr(&attach));
    let pid: i32 = String::from_utf8_lossy(&attach.stdout).split_whitespace().last().unwrap().parse().expect("attach prints the pid");

    wait_metrics(run.path(), "generation in which both learners did improvement jobs", TIMEOUT, |m| {
        m.iter().any(|m| learner_jobs(m, "0") > 0 && learner_jobs(m, "1") > 0)
    });
    kill(&first, libc::SIGKILL);
    let killed_at = run.metrics().len();
    // The run goes on: a later generation's step ran on the survivor alone.
    let alone = |m: &serde_json::Value| m["rl_step"] == "ran" && learner_jobs(m, "1") == 3 && learner_jobs(m, "0") == 0;
    wait_metrics(run.path(), "generation stepped by the survivor alone", TIMEOUT, |m| m.iter().skip(killed_at).any(alone));
    kill(&evolver, libc::SIGTERM);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    for s in sims {
        wait_with_timeout(s, TIMEOUT);
    }
    wait_with_timeout(first, TIMEOUT);
    // The attached learner leaves on its own when the run ends.
    let deadline = std::time::Instant::now() + TIMEOUT;
    while unsafe { libc::kill(pid, 0) } == 0 {
        assert!(std::time::Instant::now() < deadline, "attached learner {pid} did not leave");
        std::thread::sleep(Duration::from_millis(50));
    }

    let metrics = run.metrics();
    // Every generation: 8 individuals, plus one episode per improved policy.
    let mut episodes = 0;
    for m in &metrics {
        let improved: u64 = m["learner_jobs"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        episodes += 8 + improved;
        assert_eq!(m["episodes"], episodes, "{m}");
        if m["rl_step"] == "ran" {
            assert_eq!(improved, 3, "{m}");
            assert!(m["k_novelty_after"].is_number());
        }
    }
    let rows = archive_rows(&run.archive()) as u64;
    assert_eq!(rows, episodes, "every evaluated BC joins the archive");
    assert!(run.archive().contains(",rl-improved,"));
    assert!(run.cleanup().status.success());
}

#[test]
fn a_learner_attached_mid_run_warms_its_replay_from_the_recording() {
    let _serial = serial();
    let run = Run::init_algo("ant-maze", "ns-rl", 4, UNTIL_STOPPED, &sets());
    let sims = [run.sim(0), run.sim(1)];
    // Chunks end every 0.2 s, so the recording on disk is never far behind the run.
    let recorder = run.recorder();
    let evolver = run.evolver();
    run.wait_generations(2, TIMEOUT);
    // Two whole generations of 8 are in the recording's finished chunks.
    let recorded = wait_recorded_slabs(&run.path().join("recording.mcap"), 16, TIMEOUT);
    let learner = run.learner(3);
    let log = wait_for_text(&run.learner_log(3), "warmed the replay", TIMEOUT);
    let slabs: u64 = log.split("recording(s): ").nth(1).and_then(|t| t.split(' ').next()).and_then(|n| n.parse().ok()).expect("slab count in the log");
    assert!(slabs >= recorded, "{recorded} slabs were recorded before the learner started: {log}");
    wait_metrics(run.path(), "improvement job of the warm learner", TIMEOUT, |m| m.iter().any(|m| learner_jobs(m, "3") > 0));
    kill(&evolver, libc::SIGTERM);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let learner_out = wait_with_timeout(learner, TIMEOUT);
    let summary: serde_json::Value = serde_json::from_slice(&learner_out.stdout).unwrap();
    // What the recording had is not taken twice from the live stream.
    assert_eq!(summary["lost_slabs"], 0, "{summary}");
    // It says how many it could not have seen (published before it subscribed, after
    // the recording's last chunk), in its log and its summary alike.
    let unseen = summary["unseen_slabs"].as_u64().unwrap_or_else(|| panic!("{summary}"));
    let log = std::fs::read_to_string(run.learner_log(3)).unwrap();
    assert!(log.contains(&format!("{unseen} slab(s) of the run were published before it subscribed")), "{log}");
    for s in sims {
        wait_with_timeout(s, TIMEOUT);
    }
    wait_with_timeout(recorder, TIMEOUT);
    // The recorder took every slab of the run (the stopped generation's too); the
    // replay holds each episode once.
    let published = recorded_slabs(&run.path().join("recording.mcap")).expect("a readable recording");
    let replay = summary["replay"].as_u64().unwrap();
    assert!(replay <= published * 500, "replay {replay} holds more than the run's {published} episodes: {summary}");
    assert!(run.cleanup().status.success());
}

#[test]
fn a_resumed_run_s_learner_continues_with_the_critic_it_had() {
    let _serial = serial();
    let generations = 6;
    let run = Run::init_algo("ant-maze", "ns-rl", 4, generations, &sets());
    let sim = run.sim(0);
    let learner = run.learner(0);
    let evolver = run.evolver();
    run.wait_generations(2, TIMEOUT);
    kill(&evolver, libc::SIGTERM);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    wait_with_timeout(sim, TIMEOUT);
    let first = wait_with_timeout(learner, TIMEOUT);
    let first: serde_json::Value = serde_json::from_slice(&first.stdout).unwrap();
    assert_eq!(first["state_from_job"], serde_json::Value::Null, "a fresh run has nothing to continue from: {first}");
    let checkpoint: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(run.path().join("checkpoint.json")).unwrap()).unwrap();
    let resume_at = checkpoint["generation"].as_u64().unwrap();
    assert!(resume_at >= 2 && resume_at < generations as u64, "{resume_at}");
    let first_job = checkpoint["next_learn_job"].as_u64().unwrap();

    // The learner left snapshots of its state, one before each learn job it did.
    let snapshots: Vec<String> = std::fs::read_dir(run.path().join("learners")).unwrap().map(|e| e.unwrap().file_name().into_string().unwrap()).collect();
    assert!(snapshots.iter().any(|n| *n == format!("learner-0.before-job-{first_job}.safetensors")), "{snapshots:?}");

    let sim = run.sim(0);
    let learner = run.learner(0);
    let out = wait_with_timeout(run.resumed_evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(sim, TIMEOUT);
    let out = wait_with_timeout(learner, TIMEOUT);
    let summary: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    // The state before the first learn job of the generation the run resumed at.
    let from = summary["state_from_job"].as_u64().unwrap_or_else(|| panic!("no state restored: {summary}"));
    assert_eq!(from, first_job, "resumed at generation {resume_at} (learn job {first_job}), state from before job {from}");
    let log = std::fs::read_to_string(run.learner_log(0)).unwrap();
    assert!(log.contains(&format!("critic and Adam state it had before learn job {from}")), "{log}");
    assert_eq!(run.metrics().len(), generations as usize);
    assert!(run.cleanup().status.success());
}

/// Every line says how the learner's DDPG went in the generation's jobs and how busy
/// the sim and the learner were, and when it was written; so does the progress line.
#[test]
fn metrics_carry_the_learner_s_diagnostics_and_the_workers_utilisation() {
    let _serial = serial();
    let generations = 3;
    let run = Run::init_algo("ant-maze", "ns-rl", 5, generations, &steady_sets());
    let out = run_with_one_learner(&run, 1);
    let metrics = run.metrics();
    assert_eq!(metrics.len(), generations as usize);
    let (mut replay, mut written) = (0, 0.0);
    for m in &metrics {
        assert_eq!(m["rl_step"], "ran", "{m}");
        for key in ["critic_loss", "actor_loss", "mean_q", "updates_per_s"] {
            assert!(m[key].as_f64().is_some_and(f64::is_finite), "{key}: {m}");
        }
        assert!(m["critic_loss"].as_f64().unwrap() >= 0.0, "{m}");
        assert!(m["updates_per_s"].as_f64().unwrap() > 0.0, "{m}");
        assert_eq!(m["updates"], 3 * 20, "k = 3 jobs of 20 updates: {m}");
        // Each generation's jobs train on every episode before them.
        let size = m["replay_size"].as_u64().unwrap_or_else(|| panic!("{m}"));
        assert!(size > replay, "the replay did not grow from {replay}: {m}");
        replay = size;
        for key in ["sim_busy", "sim_busy_run", "learner_busy", "learner_busy_run"] {
            let share = m[key].as_f64().unwrap_or_else(|| panic!("no {key}: {m}"));
            assert!(share > 0.0 && share <= 1.0, "{key} {share}: {m}");
        }
        let unix_time = m["unix_time"].as_f64().unwrap();
        assert!(unix_time > written, "unix_time {unix_time} after {written}: {m}");
        written = unix_time;
    }
    let log = stderr(&out);
    assert_eq!(log.matches("critic loss").count(), generations as usize, "{log}");
    assert_eq!(log.matches("| busy sims ").count(), generations as usize, "{log}");
    assert_eq!(log.matches(" elapsed, ETA ").count(), generations as usize, "{log}");
    assert!(log.contains(" elapsed, ETA -"), "the last generation has no time left: {log}");
    assert_eq!(log.matches(") learners ").count(), generations as usize, "the learners' share: {log}");
    assert!(run.cleanup().status.success());
}

/// A learner adds each generation's episodes to its replay in job order, whichever
/// sim ran them: with one learner, NS-RL repeats a seed exactly with any number of
/// sims (with more learners, jobs go to whichever is free).
#[test]
fn with_one_learner_a_seed_gives_the_same_archive_with_one_and_two_sims() {
    let _serial = serial();
    let archive = |sims: u32| {
        let run = Run::init_algo("ant-maze", "ns-rl", 9, 3, &steady_sets());
        run_with_one_learner(&run, sims);
        assert!(run.metrics().iter().all(|m| m["rl_step"] == "ran"), "{:?}", run.metrics());
        assert!(run.cleanup().status.success());
        run.archive()
    };
    let one = archive(1);
    assert!(one.contains("rl-improved"));
    assert_eq!(one, archive(2));
}
