//! `learner serve` as a real child process, with this test playing the evolver and
//! the sims over real iceoryx2 shared memory: run control, slabs, learn jobs in;
//! heartbeats and learn results out.

use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::config::{Algo, Preset, RunConfig, RunSection};
use shared::env::{EnvName, ACTION_BOUND, EPISODE_STEPS};
use shared::messages::{Heartbeat, LearnJob, LearnResult, Role, RunControl, RunState};
use shared::policy::{Policy, PARAM_COUNT};
use shared::services::{send, send_in_place, wait_for_wake, wake, Endpoint, Pub, Sub, Wake};
use shared::slab::{JobKind, TrajectorySlab};
use shared::transport::{self, RunId};

const STARTUP: Duration = Duration::from_secs(60);
const HEARTBEAT_MS: u64 = 100;
const PEER_TIMEOUT_MS: u64 = 1000;
const LEARNER: u32 = 7;
/// The run's M: the most DDPG steps a job may ask for.
const MAX_STEPS: u32 = 1500;
/// Heartbeats a learner sends while it trains MAX_STEPS updates: seconds of work
/// on CPU, at a beat every HEARTBEAT_MS.
const MIN_BEATS_IN_LONG_JOB: usize = 3;

/// Each test starts learner processes that load libtorch; on 2 cores, one at a time.
fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// The evolver (and the sims) of a run, in this process.
struct FakeEvolver {
    dir: tempfile::TempDir,
    run: RunId,
    iox: Config,
    ports: Option<Ports>,
    status: RunControl,
    last_control: Instant,
    /// Whether run-control heartbeats go out.
    speaking: bool,
    /// Heartbeats of learner LEARNER, in the order they arrived.
    beats: Vec<Heartbeat>,
    results: Vec<Box<LearnResult>>,
    slab_sequence: u64,
}

struct Ports {
    /// The node every port lives on.
    _ep: Endpoint,
    control: Pub<RunControl>,
    jobs: Pub<LearnJob>,
    slabs: Pub<TrajectorySlab>,
    heartbeats: Sub<Heartbeat>,
    results: Sub<LearnResult>,
    wake_learners: Notifier<ipc::Service>,
    wake_me: Listener<ipc::Service>,
}

impl FakeEvolver {
    fn new() -> FakeEvolver {
        let dir = tempfile::tempdir().unwrap();
        let run = RunId::random();
        let section = RunSection {
            run_id: run.hex(),
            env: EnvName::AntMaze,
            algo: Algo::NsRl,
            preset: String::new(),
            seed: 5,
            generations: 1,
            success_threshold: 5.0,
            stop_at_goal: false,
            checkpoint_every: 1,
        };
        let mut cfg = RunConfig::from_preset(section, Preset::Paper);
        cfg.transport.heartbeat_ms = HEARTBEAT_MS;
        cfg.transport.peer_timeout_ms = PEER_TIMEOUT_MS;
        cfg.ddpg.steps_per_improvement = MAX_STEPS as usize;
        cfg.transport.evolver_grace_ms = PEER_TIMEOUT_MS;
        cfg.save(dir.path()).unwrap();
        transport::write_iceoryx_config(dir.path(), run).unwrap();
        // The learner loads the file; this process builds the same settings in memory.
        let iox = transport::iceoryx_config(run).unwrap();
        let ep = Endpoint::new(transport::create_node(&iox, "evolver").unwrap(), cfg.transport.clone());
        let ports = Ports {
            control: ep.publisher().unwrap(),
            jobs: ep.publisher().unwrap(),
            slabs: ep.publisher().unwrap(),
            heartbeats: ep.subscriber().unwrap(),
            results: ep.subscriber().unwrap(),
            wake_learners: ep.notifier(Wake::Learners).unwrap(),
            wake_me: ep.listener(Wake::Evolver).unwrap(),
            _ep: ep,
        };
        FakeEvolver {
            dir,
            run,
            iox,
            ports: Some(ports),
            status: RunControl { run_id: run.0, state: RunState::Running as u32, ..RunControl::default() },
            last_control: Instant::now() - Duration::from_secs(1),
            speaking: true,
            beats: Vec::new(),
            results: Vec::new(),
            slab_sequence: 0,
        }
    }

    fn ports(&self) -> &Ports {
        self.ports.as_ref().unwrap()
    }

    fn learner(&self, id: u32) -> Child {
        Command::new(env!("CARGO_BIN_EXE_learner"))
            .args(["serve", "--device", "cpu", "--learner-id", &id.to_string(), "--run-dir"])
            .arg(self.dir.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    /// Gives the control heartbeat when due and collects what arrived.
    fn pump(&mut self) {
        if self.speaking && self.last_control.elapsed() >= Duration::from_millis(HEARTBEAT_MS) {
            self.status.sequence += 1;
            send(&self.ports().control, &self.status).unwrap();
            wake(&self.ports().wake_learners);
            self.last_control = Instant::now();
        }
        let ports = self.ports.as_ref().unwrap();
        while let Some(s) = ports.heartbeats.receive().unwrap() {
            let b = *s.payload();
            if b.run_id == self.run.0 && b.role == Role::Learner as u32 && b.worker_id == LEARNER {
                self.beats.push(b);
            }
        }
        while let Some(s) = ports.results.receive().unwrap() {
            self.results.push(Box::new(*s.payload()));
        }
        wait_for_wake(&ports.wake_me, Duration::from_millis(10));
    }

    /// Pumps until `done` holds; panics after `timeout`.
    fn pump_until(&mut self, what: &str, timeout: Duration, mut done: impl FnMut(&FakeEvolver) -> bool) {
        let start = Instant::now();
        while !done(self) {
            assert!(start.elapsed() < timeout, "no {what} within {timeout:?}; heartbeats {:?}", self.beats.last());
            self.pump();
        }
    }

    fn last_beat(&self) -> Heartbeat {
        *self.beats.last().expect("a heartbeat")
    }

    /// A job to train on the episodes of job ids below `through`.
    fn send_job(&self, job_id: u64, learner_id: u32, params: &[f32], steps: u32, through: u64) {
        send_in_place(&self.ports().jobs, |j: &mut LearnJob| {
            j.run_id = self.run.0;
            j.job_id = job_id;
            j.replay_through_job = through;
            j.policy_id = 100 + job_id;
            j.generation = 3;
            j.learner_id = learner_id;
            j.goal = [4.0, -2.0];
            j.steps = steps;
            j.params.copy_from_slice(params);
        })
        .unwrap();
        wake(&self.ports().wake_learners);
    }

    /// A whole episode of plausible numbers from sim 0, of job id = its sequence.
    fn publish_slab(&mut self, rng: &mut ChaCha8Rng) {
        self.publish_slab_with(rng, |_| {});
    }

    /// Like publish_slab, with `spoil` applied last.
    fn publish_slab_with(&mut self, rng: &mut ChaCha8Rng, spoil: impl FnOnce(&mut TrajectorySlab)) {
        let (run_id, sequence) = (self.run.0, self.slab_sequence);
        send_in_place(&self.ports().slabs, |slab: &mut TrajectorySlab| {
            slab.obs.iter_mut().flatten().for_each(|v| *v = rng.gen_range(-1.0..1.0));
            slab.act.iter_mut().flatten().for_each(|v| *v = rng.gen_range(-ACTION_BOUND..ACTION_BOUND));
            slab.header.run_id = run_id;
            slab.header.sequence = sequence;
            slab.header.job_id = sequence;
            slab.header.job_kind = JobKind::Population as u32;
            slab.header.env = 1;
            slab.header.steps = EPISODE_STEPS as u32;
            spoil(slab);
        })
        .unwrap();
        self.slab_sequence += 1;
        wake(&self.ports().wake_learners);
    }

    fn result(&self, job_id: u64) -> Option<&LearnResult> {
        self.results.iter().find(|r| r.job_id == job_id).map(|r| &**r)
    }
}

impl Drop for FakeEvolver {
    fn drop(&mut self) {
        self.ports.take();
        let _ = transport::remove_run_leftovers(&self.iox, self.run);
    }
}

/// Waits for a child's exit, reading its output meanwhile; kills it on timeout.
fn finish(mut child: Child, fake: &mut FakeEvolver, timeout: Duration) -> Output {
    let start = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("learner did not stop within {timeout:?}: {}", String::from_utf8_lossy(&out.stderr));
        }
        fake.pump();
    }
    fake.pump();
    child.wait_with_output().unwrap()
}

fn summary(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().expect("a summary line")).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

fn random_policy(seed: u64) -> Vec<f32> {
    Policy::random(&mut ChaCha8Rng::seed_from_u64(seed)).params().iter().map(|p| p * 0.1).collect()
}

fn bits(v: &[f32]) -> Vec<u32> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn answers_each_job_once_from_a_replay_fed_by_slabs_and_leaves_when_the_run_ends() {
    let _serial = serial();
    let mut fake = FakeEvolver::new();
    let learner = fake.learner(LEARNER);
    fake.pump_until("first heartbeat", STARTUP, |f| !f.beats.is_empty());
    let mut rng = ChaCha8Rng::seed_from_u64(1);

    // Before any slab: answered with the policy unchanged and NaN losses.
    let p1 = random_policy(1);
    fake.send_job(1, LEARNER, &p1, 20, 0);
    fake.pump_until("result of job 1", STARTUP, |f| f.result(1).is_some());
    let r1 = fake.result(1).unwrap();
    assert_eq!(bits(&r1.params), bits(&p1));
    assert_eq!((r1.replay_size, r1.learner_id, r1.policy_id, r1.generation), (0, LEARNER, 101, 3));
    assert!(r1.critic_loss.is_nan() && r1.actor_loss.is_nan() && r1.mean_q.is_nan());
    assert_eq!((r1.updates, r1.train_seconds), (0, 0.0));

    for _ in 0..4 {
        fake.publish_slab(&mut rng);
    }
    let replay = 4 * EPISODE_STEPS as u64;
    fake.pump_until("4 slabs in replay", STARTUP, |f| f.last_beat().work_units == replay);

    // Two jobs at once (a learner queues what it cannot run yet), a re-sent copy
    // of the first, and a job for another learner.
    let (p2, p3) = (random_policy(2), random_policy(3));
    fake.send_job(2, LEARNER, &p2, 30, 4);
    fake.send_job(3, LEARNER, &p3, 0, 4);
    fake.send_job(2, LEARNER, &p2, 30, 4);
    fake.send_job(9, LEARNER + 1, &p2, 30, 4);
    fake.pump_until("results of jobs 2 and 3", STARTUP, |f| f.result(2).is_some() && f.result(3).is_some());
    let r2 = fake.result(2).unwrap();
    assert_eq!(r2.params.len(), PARAM_COUNT);
    assert_ne!(bits(&r2.params), bits(&p2), "30 updates changed nothing");
    assert!(r2.params.iter().all(|v| v.is_finite()));
    assert!(r2.critic_loss.is_finite() && r2.actor_loss.is_finite() && r2.mean_q.is_finite(), "{r2:?}");
    assert_eq!((r2.replay_size, r2.policy_id), (replay, 102));
    assert!(r2.seconds > 0.0);
    assert_eq!(r2.updates, 30);
    assert!(r2.train_seconds > 0.0 && r2.train_seconds <= r2.seconds, "{r2:?}");
    assert_eq!(shared::validate::learn_result(r2, 30), Ok(()), "the evolver takes what a learner sends");
    // Zero updates: the copied-in policy comes back as it was.
    let r3 = fake.result(3).unwrap();
    assert_eq!(bits(&r3.params), bits(&p3));
    assert!(r3.critic_loss.is_nan());
    assert_eq!((r3.updates, r3.train_seconds), (0, 0.0));
    assert_eq!(shared::validate::learn_result(r3, 0), Ok(()));
    let order: Vec<u64> = fake.results.iter().map(|r| r.job_id).collect();
    assert_eq!(order, [1, 2, 3], "jobs are answered in arrival order");

    // A long job: heartbeats keep coming and slabs keep flowing in while it trains.
    let p4 = random_policy(4);
    fake.send_job(4, LEARNER, &p4, MAX_STEPS, 4);
    fake.pump_until("job 4 taken", STARTUP, |f| f.last_beat().jobs_received == 5);
    // The heartbeat after the one that shows job 4 taken comes from inside its
    // training (the learner beats between chunks of updates).
    let taken = fake.beats.len();
    fake.pump_until("a heartbeat from inside job 4", STARTUP, |f| f.beats.len() > taken);
    assert_eq!(fake.last_beat().jobs_done, 3, "job 4 ended within a heartbeat: too quick to show slabs taken mid-job");
    let during = fake.beats.len();
    fake.publish_slab(&mut rng);
    fake.publish_slab(&mut rng);
    fake.pump_until("job 4 done", STARTUP, |f| f.result(4).is_some() && f.beats.iter().any(|b| b.jobs_done == 4));
    let r4 = *fake.result(4).unwrap();
    let in_job: Vec<&Heartbeat> = fake.beats[during..].iter().take_while(|b| b.jobs_done == 3).collect();
    assert!(in_job.iter().any(|b| b.work_units == replay + 2 * EPISODE_STEPS as u64), "no slab taken mid-job: {in_job:?}");
    // Beats all through the job, not only between jobs: more than the one that took it.
    let beats_in_job = fake.beats[taken - 1..].iter().take_while(|b| b.jobs_done == 3).count();
    assert!(beats_in_job >= MIN_BEATS_IN_LONG_JOB, "{beats_in_job} heartbeats while job 4 trained");
    assert_eq!(r4.replay_size, replay, "the job trained from what it had when it began");
    let b = fake.last_beat();
    assert_eq!((b.jobs_received, b.jobs_done, b.lost_samples, b.leaving), (5, 4, 0, 0));
    assert_eq!(b.work_units, 6 * EPISODE_STEPS as u64);
    assert_eq!(b.pid, learner.id());

    fake.status.state = RunState::Finished as u32;
    fake.last_control = Instant::now() - Duration::from_secs(1);
    let out = finish(learner, &mut fake, STARTUP);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(fake.last_beat().leaving, 1, "no leaving heartbeat");
    // All it ever answered: the re-sent job 2 was dropped, job 9 was not ours.
    assert_eq!(fake.results.iter().map(|r| r.job_id).collect::<Vec<_>>(), [1, 2, 3, 4]);
    let s = summary(&out);
    assert_eq!(s["exit"], "run-over", "{s}");
    assert_eq!(s["run_id"], fake.run.hex());
    assert_eq!((s["slabs"].as_u64(), s["lost_slabs"].as_u64(), s["transitions"].as_u64()), (Some(6), Some(0), Some(6 * EPISODE_STEPS as u64)), "{s}");
    assert_eq!((s["jobs_done"].as_u64(), s["duplicate_jobs"].as_u64(), s["jobs_without_data"].as_u64()), (Some(4), Some(1), Some(1)), "{s}");
    assert!(stderr(&out).contains("arrived before any episode"), "{}", stderr(&out));
}

/// Nothing received is trusted: bad slabs and bad jobs are counted and refused,
/// logged once per sender, and the learner goes on; a job whose episodes never come
/// goes on without them after a bounded wait.
#[test]
fn refuses_bad_slabs_and_jobs_and_goes_on_without_episodes_that_never_come() {
    let _serial = serial();
    let mut fake = FakeEvolver::new();
    let learner = fake.learner(LEARNER);
    fake.pump_until("first heartbeat", STARTUP, |f| !f.beats.is_empty());
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    // Jobs 0 and 1: good; 2: claims 501 steps (it used to end every learner); 3: a NaN.
    fake.publish_slab(&mut rng);
    fake.publish_slab(&mut rng);
    fake.publish_slab_with(&mut rng, |s| s.header.steps = EPISODE_STEPS as u32 + 1);
    fake.publish_slab_with(&mut rng, |s| s.obs[7][3] = f32::NAN);
    fake.pump_until("2 slabs held", STARTUP, |f| f.beats.last().is_some_and(|b| b.work_units == 2 * EPISODE_STEPS as u64));

    let mut nan_policy = random_policy(1);
    nan_policy[17] = f32::NAN;
    fake.send_job(1, LEARNER, &nan_policy, 10, 2);
    fake.send_job(2, LEARNER, &random_policy(2), MAX_STEPS + 1, 2);
    // Job ids 2 and 3 were refused: this job waits for them, then goes on with 0 and 1.
    let p = random_policy(3);
    fake.send_job(3, LEARNER, &p, 10, 4);
    fake.pump_until("result of job 3", STARTUP, |f| f.result(3).is_some());
    let r = *fake.result(3).unwrap();
    assert_eq!(r.replay_size, 2 * EPISODE_STEPS as u64);
    assert!(r.params.iter().all(|v| v.is_finite()) && bits(&r.params) != bits(&p));

    fake.status.state = RunState::Finished as u32;
    fake.last_control = Instant::now() - Duration::from_secs(1);
    let out = finish(learner, &mut fake, STARTUP);
    assert!(out.status.success(), "{}", stderr(&out));
    // All it ever answered.
    assert_eq!(fake.results.len(), 1, "a refused job was answered");
    let s = summary(&out);
    assert_eq!((s["bad_slabs"].as_u64(), s["bad_jobs"].as_u64(), s["missing_episodes"].as_u64()), (Some(2), Some(2), Some(2)), "{s}");
    assert_eq!((s["slabs"].as_u64(), s["jobs_done"].as_u64(), s["transitions"].as_u64()), (Some(2), Some(1), Some(2 * EPISODE_STEPS as u64)), "{s}");
    let log = stderr(&out);
    assert_eq!(log.matches("refused a slab from sim 0").count(), 1, "{log}");
    assert_eq!(log.matches("refused a learn job from evolver 0").count(), 1, "{log}");
    assert!(log.contains("goes on without 2 episode(s) of job ids below 4"), "{log}");
}

#[test]
fn leaves_on_sigterm_and_refuses_a_second_learner_with_its_id() {
    let _serial = serial();
    let mut fake = FakeEvolver::new();
    let learner = fake.learner(LEARNER);
    fake.pump_until("first heartbeat", STARTUP, |f| !f.beats.is_empty());

    let twin = fake.learner(LEARNER);
    let out = finish(twin, &mut fake, STARTUP);
    assert_eq!(out.status.code(), Some(2));
    assert!(stderr(&out).contains(&format!("learner id {LEARNER} is taken")), "{}", stderr(&out));

    // SAFETY: plain kill(2) on a child this test started.
    assert_eq!(unsafe { libc::kill(learner.id() as i32, libc::SIGTERM) }, 0);
    let out = finish(learner, &mut fake, STARTUP);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_eq!(fake.last_beat().leaving, 1, "no leaving heartbeat");
    assert_eq!(summary(&out)["exit"], "signal");
}

#[test]
fn stops_with_an_error_when_the_evolver_falls_silent() {
    let _serial = serial();
    let mut fake = FakeEvolver::new();
    let learner = fake.learner(LEARNER);
    fake.pump_until("first heartbeat", STARTUP, |f| !f.beats.is_empty());
    // Control sent before the learner's subscriber connected never reaches it (and its
    // startup grace, not the peer timeout, would apply). The subscriber is there
    // before its first heartbeat, so the next control reaches it; the learner reads
    // control at the top of each pass of its loop, and a pass sends at most one
    // heartbeat, so its second heartbeat after that control comes after the read.
    let next_control = fake.status.sequence + 1;
    fake.pump_until("a control heartbeat", STARTUP, |f| f.status.sequence >= next_control);
    let beats = fake.beats.len();
    fake.pump_until("two learner heartbeats after it", STARTUP, |f| f.beats.len() >= beats + 2);
    fake.speaking = false;
    let silent_since = Instant::now();
    let out = finish(learner, &mut fake, STARTUP);
    let waited = silent_since.elapsed();
    // A runtime failure: exit 1.
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(stderr(&out).contains("the evolver has been silent"), "{}", stderr(&out));
    assert!(waited >= Duration::from_millis(PEER_TIMEOUT_MS), "left after {waited:?}");
    assert_eq!(fake.last_beat().leaving, 1, "no leaving heartbeat on the way out");
    // The summary still goes out, with what the learner saw.
    let s = summary(&out);
    assert_eq!((s["exit"].is_null(), s["lost_slabs"].as_u64()), (true, Some(0)), "{s}");
}
