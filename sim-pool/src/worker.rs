//! `sim-pool serve`: one simulator process of a run. It takes the jobs addressed to
//! it, runs each episode straight into a loaned slab in shared memory, and publishes
//! the slab. No copy of the episode is made between the physics and shared memory.

use std::collections::{HashSet, VecDeque};
use std::path::Path;
use std::time::Instant;

use shared::config::RunConfig;
use shared::env::EnvName;
use shared::messages::{EvalJob, Role};
use shared::policy::Policy;
use shared::env::EPISODE_STEPS;
use shared::services::{send_in_place, wait_for_wake, wake, Endpoint, Pub, Sub, Wake};
use shared::slab::{env_code, SlabHeader, TrajectorySlab};
use shared::transport;
use shared::validate::{self, Refusals};
pub use shared::worker_link::Exit;
use shared::worker_link::WorkerLink;

use crate::env::{Action, AntEnv, Observation};

/// Job ids remembered to drop duplicates of re-issued jobs.
const REMEMBERED_JOBS: usize = 4096;
/// Env steps between looks at the heartbeat clock during an episode (~20 ms of physics).
const HEARTBEAT_CHECK_STEPS: usize = 50;

/// One job taken off the wire.
struct QueuedJob {
    job: EvalJobHeader,
    policy: Policy,
}

/// The scalar part of an [`EvalJob`].
#[derive(Clone, Copy)]
struct EvalJobHeader {
    job_id: u64,
    policy_id: u64,
    episode_seed: u64,
    generation: u32,
    job_kind: u32,
}

pub struct SimWorker {
    sim_id: u32,
    run_id: u64,
    env_name: EnvName,
    env: AntEnv,
    link: WorkerLink,
    jobs: Sub<EvalJob>,
    slabs: Pub<TrajectorySlab>,
    wake_me: iceoryx2::port::listener::Listener<iceoryx2::prelude::ipc::Service>,
    /// The other readers of slabs (the evolver is woken by the link).
    wake_consumers: Vec<iceoryx2::port::notifier::Notifier<iceoryx2::prelude::ipc::Service>>,
    queue: VecDeque<QueuedJob>,
    seen: HashSet<u64>,
    seen_order: VecDeque<u64>,
    slab_sequence: u64,
    /// Jobs refused at the door (another env's, non-finite weights): never run.
    refused_jobs: Refusals,
}

impl SimWorker {
    pub fn join(run_dir: &Path, sim_id: u32) -> anyhow::Result<SimWorker> {
        let cfg = RunConfig::load(run_dir)?;
        let iox = transport::load_iceoryx_config(run_dir)?;
        let node = transport::create_node(iox, &format!("sim-{sim_id}"))?;
        let ep = Endpoint::new(node, cfg.transport.clone());
        let env = AntEnv::new(cfg.run.env_spec())?;
        // Subscribe before announcing ourselves, so no job addressed to us can precede our subscriber.
        let jobs = ep.subscriber::<EvalJob>()?;
        let slabs = ep.publisher::<TrajectorySlab>()?;
        let wake_me = ep.listener(Wake::Sims)?;
        let wake_consumers = [Wake::Learners, Wake::Recorder].into_iter().map(|w| ep.notifier(w)).collect::<anyhow::Result<Vec<_>>>()?;
        let run_id = cfg.run.run_id()?.0;
        let link = WorkerLink::new(ep, run_id, Role::Sim, sim_id)?;
        // Scripts that start sims (launch/attach-sim.sh) wait for this line.
        tracing::info!("sim {sim_id}: joined run {run_id:08x} (process {}, incarnation {:016x})", std::process::id(), link.beat.incarnation);
        Ok(SimWorker {
            sim_id,
            run_id,
            env_name: cfg.run.env,
            env,
            link,
            jobs,
            slabs,
            wake_me,
            wake_consumers,
            queue: VecDeque::new(),
            seen: HashSet::new(),
            seen_order: VecDeque::new(),
            slab_sequence: 0,
            refused_jobs: Refusals::default(),
        })
    }

    /// Serves jobs until the run ends, a signal arrives or the evolver disappears.
    pub fn serve(&mut self) -> anyhow::Result<Exit> {
        let served = self.serve_loop();
        // Leaving on an error too: the evolver re-issues our jobs at once.
        let _ = self.link.leave();
        served
    }

    fn serve_loop(&mut self) -> anyhow::Result<Exit> {
        let heartbeat = self.link.ep.cfg.heartbeat();
        loop {
            if let Some(exit) = self.link.should_leave()? {
                return Ok(exit);
            }
            self.drain_jobs()?;
            self.link.heartbeat_if_due()?;
            match self.queue.pop_front() {
                Some(job) => {
                    self.run_job(&job)?;
                    self.link.beat.jobs_done += 1;
                    self.link.heartbeat()?;
                }
                None => wait_for_wake(&self.wake_me, heartbeat),
            }
        }
    }

    fn drain_jobs(&mut self) -> anyhow::Result<()> {
        while let Some(sample) = self.jobs.receive().map_err(|e| anyhow::anyhow!("receive jobs: {e:?}"))? {
            let job = sample.payload();
            if job.sim_id != self.sim_id || job.run_id != self.run_id {
                continue;
            }
            self.link.beat.jobs_received += 1;
            if !self.seen.insert(job.job_id) {
                continue;
            }
            self.seen_order.push_back(job.job_id);
            if self.seen_order.len() > REMEMBERED_JOBS {
                let old = self.seen_order.pop_front().expect("non-empty");
                self.seen.remove(&old);
            }
            if let Err(why) = validate::eval_job(job, env_code(self.env_name)) {
                // Not ours to run; the evolver re-issues a job that gets no slab.
                let why = validate::Invalid(format!("job {} {why}", job.job_id));
                self.refused_jobs.refuse(&format!("sim {}", self.sim_id), "job", (Role::Evolver, 0), &why);
                continue;
            }
            let header = EvalJobHeader {
                job_id: job.job_id,
                policy_id: job.policy_id,
                episode_seed: job.episode_seed,
                generation: job.generation,
                job_kind: job.job_kind,
            };
            self.queue.push_back(QueuedJob { job: header, policy: Policy::from_params(job.params.to_vec())? });
        }
        Ok(())
    }

    /// Jobs refused since the sim started.
    pub fn refused_jobs(&self) -> u64 {
        self.refused_jobs.count()
    }

    /// Runs the episode straight into a loaned slab and publishes it.
    fn run_job(&mut self, queued: &QueuedJob) -> anyhow::Result<()> {
        let (env, link, env_name, sim_id, run_id, sequence) = (&mut self.env, &mut self.link, self.env_name, self.sim_id, self.run_id, self.slab_sequence);
        let mut beat_failed = None;
        send_in_place(&self.slabs, |slab: &mut TrajectorySlab| {
            let start = Instant::now();
            let policy = &queued.policy;
            let j = queued.job;
            let mut step = 0;
            let mut controller = |o: &Observation, a: &mut Action| {
                policy.act(o, a);
                // Beat during the episode too: on a crowded machine one episode can
                // outlast the evolver's peer timeout, and a live sim must not look dead.
                step += 1;
                if step % HEARTBEAT_CHECK_STEPS == 0 && beat_failed.is_none() {
                    beat_failed = link.heartbeat_if_due().err();
                }
            };
            let end = env.run_episode(j.episode_seed, &mut controller, &mut slab.obs, &mut slab.act);
            slab.header = SlabHeader {
                run_id,
                job_id: j.job_id,
                policy_id: j.policy_id,
                episode_seed: j.episode_seed,
                sequence,
                generation: j.generation,
                job_kind: j.job_kind,
                env: env_code(env_name),
                steps: EPISODE_STEPS as u32,
                sim_id,
                success: end.success as u32,
                final_bc: [end.torso[0] as f32, end.torso[1] as f32],
                final_torso_z: end.torso[2] as f32,
                goal_distance: end.goal_distance as f32,
                sim_seconds: start.elapsed().as_secs_f32(),
                reserved: 0,
            };
        })?;
        if let Some(e) = beat_failed {
            return Err(e);
        }
        self.slab_sequence += 1;
        self.link.beat.work_units += EPISODE_STEPS as u64;
        self.link.wake_evolver();
        self.wake_consumers.iter().for_each(wake);
        Ok(())
    }
}
