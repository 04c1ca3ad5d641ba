//! The real `evolver run` process facing misbehaving peers over real iceoryx2 shared
//! memory: this test plays a sim that sends broken slabs and slabs of another run,
//! and a learner that answers with non-finite weights. The evolver must count and
//! refuse them, keep them out of the archive, and finish its run.

use std::path::Path;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FilePath, SemanticString};
use shared::config::RunConfig;
use shared::env::EPISODE_STEPS;
use shared::messages::{EvalJob, LearnJob, LearnResult, Role};
use shared::services::{send_in_place, Endpoint, Pub, Sub};
use shared::slab::TrajectorySlab;
use shared::transport;
use shared::worker_link::WorkerLink;

const TIMEOUT: Duration = Duration::from_secs(120);
const POPULATION: u64 = 8;

fn init(dir: &Path, algo: &str, generations: u32) {
    let out = Command::new(env!("CARGO_BIN_EXE_evolver"))
        .args(["init", "--env", "ant-maze", "--algo", algo, "--no-stop-at-goal", "--generations", &generations.to_string(), "--run-dir"])
        .arg(dir)
        .args(["--set", "ga.population=8", "--set", "ga.elites=2", "--set", "rl.k=3"])
        .args(["--set", "transport.heartbeat_ms=100", "--set", "transport.peer_timeout_ms=1000"])
        .output()
        .unwrap();
    assert!(out.status.success(), "init: {}", String::from_utf8_lossy(&out.stderr));
}

fn iceoryx(dir: &Path) -> Config {
    let path = dir.join(transport::ICEORYX_CONFIG_FILE);
    Config::from_file(&FilePath::new(path.to_string_lossy().as_bytes()).unwrap()).unwrap()
}

/// How the fake sim spoils the slab of a job, if it does.
fn spoil(job_id: u64, slab: &mut TrajectorySlab) {
    match job_id {
        2 => slab.header.final_bc = [f32::NAN, 0.0],
        5 => slab.header.steps = 900,
        11 => slab.header.goal_distance = -1.0,
        _ => {}
    }
}
const SPOILED: u64 = 3;

/// Jobs whose slab the fake sim sends first under another run's id, with a BC no
/// real slab has: the evolver must neither take it for the job's result nor count it
/// in the sim's sequence.
const FOREIGN_BEFORE: [u64; 2] = [3, 9];
const FOREIGN_BC: [f32; 2] = [999.0, -999.0];
const FOREIGN_SEQUENCE: u64 = 1 << 40;

struct FakeSim {
    link: WorkerLink,
    jobs: Sub<EvalJob>,
    slabs: Pub<TrajectorySlab>,
    sequence: u64,
}

impl FakeSim {
    fn new(cfg: &RunConfig, iox: &Config) -> FakeSim {
        let ep = Endpoint::new(transport::create_node(iox, "sim-0").unwrap(), cfg.transport.clone());
        let jobs = ep.subscriber::<EvalJob>().unwrap();
        let slabs = ep.publisher::<TrajectorySlab>().unwrap();
        FakeSim { link: WorkerLink::new(ep, cfg.run.run_id().unwrap().0, Role::Sim, 0).unwrap(), jobs, slabs, sequence: 0 }
    }

    /// Answers every job addressed to sim 0 with a made-up episode; false once the run is over.
    fn serve(&mut self) -> bool {
        if self.link.should_leave().unwrap().is_some() {
            return false;
        }
        while let Some(job) = self.jobs.receive().unwrap() {
            let job = *job.payload();
            if job.sim_id != 0 {
                continue;
            }
            if FOREIGN_BEFORE.contains(&job.job_id) {
                send_in_place(&self.slabs, |slab: &mut TrajectorySlab| {
                    let h = &mut slab.header;
                    h.run_id = job.run_id ^ 1;
                    h.job_id = job.job_id;
                    h.sequence = FOREIGN_SEQUENCE;
                    h.job_kind = job.job_kind;
                    h.env = job.env;
                    h.steps = EPISODE_STEPS as u32;
                    h.final_bc = FOREIGN_BC;
                    h.goal_distance = 1.0;
                })
                .unwrap();
            }
            let sequence = self.sequence;
            send_in_place(&self.slabs, |slab: &mut TrajectorySlab| {
                let h = &mut slab.header;
                h.run_id = job.run_id;
                h.job_id = job.job_id;
                h.policy_id = job.policy_id;
                h.episode_seed = job.episode_seed;
                h.sequence = sequence;
                h.generation = job.generation;
                h.job_kind = job.job_kind;
                h.env = job.env;
                h.steps = EPISODE_STEPS as u32;
                // Every BC apart, so each one's novelty differs.
                h.final_bc = [job.job_id as f32, 0.5 * job.job_id as f32];
                h.goal_distance = 10.0;
                h.final_torso_z = 0.5;
                spoil(job.job_id, slab);
            })
            .unwrap();
            self.sequence += 1;
            self.link.beat.jobs_done += 1;
        }
        self.link.heartbeat_if_due().unwrap();
        self.link.wake_evolver();
        true
    }
}

/// A learner that answers every job with non-finite weights.
struct NanLearner {
    link: WorkerLink,
    jobs: Sub<LearnJob>,
    results: Pub<LearnResult>,
    answered: u64,
}

impl NanLearner {
    fn new(cfg: &RunConfig, iox: &Config) -> NanLearner {
        let ep = Endpoint::new(transport::create_node(iox, "learner-0").unwrap(), cfg.transport.clone());
        let jobs = ep.subscriber::<LearnJob>().unwrap();
        let results = ep.publisher::<LearnResult>().unwrap();
        NanLearner { link: WorkerLink::new(ep, cfg.run.run_id().unwrap().0, Role::Learner, 0).unwrap(), jobs, results, answered: 0 }
    }

    fn serve(&mut self) -> bool {
        if self.link.should_leave().unwrap().is_some() {
            return false;
        }
        while let Some(job) = self.jobs.receive().unwrap() {
            let job = *job.payload();
            if job.learner_id != 0 {
                continue;
            }
            send_in_place(&self.results, |r: &mut LearnResult| {
                r.run_id = job.run_id;
                r.job_id = job.job_id;
                r.policy_id = job.policy_id;
                r.generation = job.generation;
                r.learner_id = 0;
                r.params = job.params;
                r.params[17] = f32::NAN;
            })
            .unwrap();
            self.answered += 1;
        }
        self.link.heartbeat_if_due().unwrap();
        self.link.wake_evolver();
        true
    }
}

fn metrics(dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(dir.join("metrics.jsonl")).unwrap().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

#[test]
fn broken_slabs_and_non_finite_learner_results_are_counted_and_kept_out() {
    let dir = tempfile::tempdir().unwrap();
    let generations = 2;
    init(dir.path(), "ns-rl", generations);
    let cfg = RunConfig::load(dir.path()).unwrap();
    let iox = iceoryx(dir.path());
    let mut sim = FakeSim::new(&cfg, &iox);
    let mut learner = NanLearner::new(&cfg, &iox);
    let evolver = Command::new(env!("CARGO_BIN_EXE_evolver"))
        .args(["run", "--expect-learners", "1", "--run-dir"])
        .arg(dir.path())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let (mut sim_on, mut learner_on) = (true, true);
    while sim_on || learner_on {
        assert!(start.elapsed() < TIMEOUT, "the run did not end within {TIMEOUT:?}");
        sim_on = sim_on && sim.serve();
        learner_on = learner_on && learner.serve();
        std::thread::sleep(Duration::from_millis(5));
    }
    let out = evolver.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");

    let m = metrics(dir.path());
    assert_eq!(m.len(), generations as usize);
    let last = &m[generations as usize - 1];
    let k = 3;
    // Every population job's episode ran once and counts, the spoiled ones too; the
    // improved policies were all refused, so none of them ran.
    assert_eq!(last["episodes"], generations as u64 * POPULATION);
    assert_eq!(last["bad_slabs"], SPOILED, "{last}");
    assert_eq!(last["bad_results"], generations as u64 * k, "{last}");
    assert_eq!(learner.answered, generations as u64 * k);
    assert!(m.iter().all(|g| g["replaced"] == 0 && g["rl_step"].as_str().unwrap().contains("refused")), "{m:?}");
    assert_eq!(last["reissued_jobs"], 0);
    assert_eq!(last["lost_slabs"], 0, "a foreign slab's sequence counted as the sim's: {last}");
    // Archive: every valid population BC, none of the spoiled.
    let archive = std::fs::read_to_string(dir.path().join("archive.csv")).unwrap();
    let rows: Vec<&str> = archive.lines().skip(1).collect();
    assert_eq!(rows.len() as u64, generations as u64 * POPULATION - SPOILED, "{archive}");
    assert!(rows.iter().all(|r| !r.contains("NaN") && !r.contains("inf")), "{archive}");
    // The jobs answered under another run's id first have their own slab's BC.
    let foreign_row = format!("{},{},", FOREIGN_BC[0], FOREIGN_BC[1]);
    assert!(!rows.iter().any(|r| r.starts_with(&foreign_row)), "a slab of another run was taken for a result: {archive}");
    for job in FOREIGN_BEFORE {
        assert!(rows.iter().any(|r| r.starts_with(&format!("{},{},", job as f32, 0.5 * job as f32))), "no BC of job {job}: {archive}");
    }
    // Seen and counted, said once (the evolver's metrics do not carry the count yet).
    assert_eq!(log.matches("slabs of another run are counted (foreign_slabs) and ignored").count(), 1, "{log}");
    // One line per misbehaving sender, not one per message.
    assert_eq!(log.matches("refused a slab from sim 0").count(), 1, "{log}");
    assert_eq!(log.matches("refused a learn result from learner 0").count(), 1, "{log}");
}
