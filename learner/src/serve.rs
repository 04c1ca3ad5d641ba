//! `learner serve`: one learner process of a run (SPEC.md §5). It keeps the run's
//! replay buffer, fed straight from the trajectory slabs in shared memory, and
//! answers the evolver's improvement jobs: copy the policy into the actor, run M
//! DDPG updates towards the job's goal, publish the improved policy.
//!
//! The loop, one pass per wake-up (a slab, a job, a control heartbeat) or per
//! heartbeat interval:
//! 1. a signal (SIGINT/SIGTERM) or a RunControl state other than Running: send a
//!    `leaving` heartbeat and stop; the evolver silent too long: stop with an error;
//! 2. take every slab that has arrived (its episode copied out of shared memory:
//!    the slab service drops a slow subscriber's oldest samples);
//! 3. queue the jobs addressed to this learner, dropping job ids already seen;
//! 4. heartbeat when due;
//! 5. run the oldest queued job, or sleep until woken. Before a job, the episodes
//!    taken enter the replay in job order (the order the evolver issued them, not
//!    the order sims finished them), so that with one learner a seed's run is the
//!    same with any number of sims.
//!
//! A job's updates run in chunks of [`UPDATES_PER_CHUNK`]; between chunks the
//! learner takes slabs and heartbeats when due, so a long job neither loses data
//! nor looks dead; what it takes enters the replay before the next job.
//!
//! A learner that attaches to a running run first warms its replay from the run's
//! recordings (RUN_DIR/recording*.mcap, read up to the last complete chunk), then
//! takes the live slabs, skipping those the recording already had. Without a
//! recording (`--no-record`) it starts empty; until the first slab arrives, jobs are
//! answered with the policy unchanged and NaN losses (`replay_size` 0 says why).

use std::collections::{HashMap, HashSet, VecDeque};
use std::path::Path;
use std::time::Instant;

use anyhow::{bail, Context};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use serde::Serialize;
use shared::config::RunConfig;
use shared::env::{ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::messages::{LearnJob, LearnResult, Role};
use shared::services::{send_in_place, wait_for_wake, Endpoint, Pub, Sub, Wake};
use shared::recording::{self, Recording};
use shared::sequence::SequenceGaps;
use shared::slab::{JobKind, SlabHeader, TrajectorySlab};
use shared::transport;
pub use shared::worker_link::Exit;
use shared::worker_link::WorkerLink;
use tch::Device;

use crate::ddpg::{Ddpg, ImproveStats};
use crate::snapshot::Snapshots;

/// Job ids remembered to drop duplicates of re-sent jobs.
const REMEMBERED_JOBS: usize = 4096;
/// DDPG updates between two looks at the wire during a job: ~10 ms on CPU at
/// batch 256 (DEPENDENCIES.md), short next to a heartbeat and to the time 32 sims
/// need to fill a slab buffer.
pub const UPDATES_PER_CHUNK: usize = 10;

/// The learner's DDPG seed: reproducible per (run seed, learner id), different
/// for each learner of a run so that their replay sampling differs.
pub fn learner_seed(run_seed: u64, learner_id: u32) -> u64 {
    // A fixed tag keeps the learner's stream apart from other uses of the run seed.
    splitmix64(run_seed ^ splitmix64(0x6c65_6172_6e65_7200 ^ u64::from(learner_id)))
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// What the slabs of a run have brought: how many, and how many were lost.
#[derive(Clone, Debug, Default)]
pub struct SlabIngest {
    run_id: u64,
    /// Per publishing sim (or replay tool).
    gaps: SequenceGaps<u32>,
    /// Per sim, the sequence number after the last slab the warm-up read from the
    /// run's recording: live slabs below it are already in the replay.
    recorded: HashMap<u32, u64>,
    slabs: u64,
    /// Live slabs skipped because the warm-up had them.
    already_recorded: u64,
    /// Of `slabs`, those a replay tool published (recorded episodes of another run).
    replayed: u64,
    /// Received, not yet in the replay: they enter it in job order before a job.
    pending: Vec<PendingEpisode>,
}

/// An episode copied out of its slab, waiting to enter the replay.
#[derive(Clone, Debug)]
struct PendingEpisode {
    job_id: u64,
    obs: Vec<[f32; OBS_DIM]>,
    act: Vec<[f32; ACT_DIM]>,
}

/// Received episodes held back at most: past this many (a population far larger
/// than the paper's 50, or a learner in a run that sends it no job) they enter the
/// replay at once, in arrival order.
const MAX_PENDING_EPISODES: usize = 512;

impl SlabIngest {
    pub fn new(run_id: u64) -> SlabIngest {
        SlabIngest { run_id, ..SlabIngest::default() }
    }

    /// Slabs of this run received.
    pub fn slabs(&self) -> u64 {
        self.slabs
    }

    /// Slabs known lost: gaps between the slabs seen of a sim. Not those before a
    /// sim's first: a learner attached mid-run never could have had them.
    pub fn lost(&self) -> u64 {
        self.gaps.between()
    }

    fn count(&mut self, sim_id: u32, sequence: u64) {
        self.gaps.see(sim_id, sequence);
        self.slabs += 1;
    }

    /// Live slabs skipped because the warm-up had read them from the recording.
    pub fn already_recorded(&self) -> u64 {
        self.already_recorded
    }

    /// Slabs taken that a replay tool published into the run.
    pub fn replayed(&self) -> u64 {
        self.replayed
    }

    /// Whether a slab is experience for this run's replay: the run's own episodes
    /// and what a replay tool published into it, not benchmark episodes. A slab
    /// claiming more steps than it holds is an error, not something to skip.
    fn accepts(&self, h: &SlabHeader) -> anyhow::Result<bool> {
        if h.run_id != self.run_id || JobKind::from_u32(h.job_kind) == Some(JobKind::Bench) {
            return Ok(false);
        }
        let steps = h.steps as usize;
        if steps > EPISODE_STEPS {
            bail!("slab {} from sim {} claims {steps} steps; a slab holds at most {EPISODE_STEPS}", h.sequence, h.sim_id);
        }
        Ok(true)
    }

    /// Takes every slab that has arrived, copying its episode out of shared memory;
    /// the episodes enter the replay at the next [`SlabIngest::flush`]. Returns the
    /// number of slabs of this run taken.
    pub fn receive(&mut self, slabs: &Sub<TrajectorySlab>, ddpg: &mut Ddpg) -> anyhow::Result<usize> {
        let mut taken = 0;
        while let Some(sample) = slabs.receive().map_err(|e| anyhow::anyhow!("receive slabs: {e:?}"))? {
            let slab = sample.payload();
            let h = &slab.header;
            if !self.accepts(h)? {
                continue;
            }
            let steps = h.steps as usize;
            if self.recorded.get(&h.sim_id).is_some_and(|&next| h.sequence < next) {
                self.already_recorded += 1;
                continue;
            }
            self.count(h.sim_id, h.sequence);
            if JobKind::from_u32(h.job_kind) == Some(JobKind::Replayed) {
                self.replayed += 1;
            }
            self.pending.push(PendingEpisode { job_id: h.job_id, obs: slab.obs[..=steps].to_vec(), act: slab.act[..steps].to_vec() });
            taken += 1;
            if self.pending.len() >= MAX_PENDING_EPISODES {
                self.flush(ddpg)?;
            }
        }
        Ok(taken)
    }

    /// Moves the received episodes into the replay in job order, the order the
    /// evolver issued them in, not the order sims finished them: so a seed's run
    /// fills the replay the same way with any number of sims.
    pub fn flush(&mut self, ddpg: &mut Ddpg) -> anyhow::Result<()> {
        self.pending.sort_by_key(|e| e.job_id);
        for e in self.pending.drain(..) {
            ddpg.push_episode(&e.obs, &e.act)?;
        }
        Ok(())
    }

    /// [`SlabIngest::receive`], then [`SlabIngest::flush`].
    pub fn drain(&mut self, slabs: &Sub<TrajectorySlab>, ddpg: &mut Ddpg) -> anyhow::Result<usize> {
        let taken = self.receive(slabs, ddpg)?;
        self.flush(ddpg)?;
        Ok(taken)
    }

    /// Transitions received and not yet in the replay.
    pub fn pending_transitions(&self) -> usize {
        self.pending.iter().map(|e| e.act.len()).sum()
    }
}

/// What the warm-up read from the run's recordings.
#[derive(Clone, Debug, Default, PartialEq, Serialize)]
pub struct WarmUp {
    pub files: usize,
    pub slabs: u64,
    pub transitions: u64,
}

/// Job ids seen lately, oldest forgotten first.
#[derive(Debug, Default)]
struct RecentIds {
    set: HashSet<u64>,
    order: VecDeque<u64>,
}

impl RecentIds {
    /// False when `id` was seen already.
    fn insert(&mut self, id: u64) -> bool {
        if !self.set.insert(id) {
            return false;
        }
        self.order.push_back(id);
        if self.order.len() > REMEMBERED_JOBS {
            let old = self.order.pop_front().expect("non-empty");
            self.set.remove(&old);
        }
        true
    }
}

/// Sums of per-chunk means, weighted by the chunk's updates.
#[derive(Clone, Copy, Debug, Default)]
struct StatsSum {
    critic_loss: f64,
    actor_loss: f64,
    mean_q: f64,
    updates: usize,
}

impl StatsSum {
    fn add(&mut self, s: &ImproveStats) {
        if s.updates == 0 {
            return; // its means are NaN
        }
        let n = s.updates as f64;
        self.critic_loss += s.critic_loss * n;
        self.actor_loss += s.actor_loss * n;
        self.mean_q += s.mean_q * n;
        self.updates += s.updates;
    }

    fn mean(&self) -> ImproveStats {
        let n = self.updates as f64;
        let mean = |sum: f64| if self.updates == 0 { f64::NAN } else { sum / n };
        ImproveStats { critic_loss: mean(self.critic_loss), actor_loss: mean(self.actor_loss), mean_q: mean(self.mean_q), updates: self.updates }
    }
}

/// Ddpg::improve(policy, goal, steps) run `UPDATES_PER_CHUNK` updates at a time,
/// with `between(ddpg)` called between chunks; the updates are exactly those of
/// one `improve` call as long as `between` adds nothing to the replay. `between`
/// returning false abandons the job (None).
pub fn improve_in_chunks(
    ddpg: &mut Ddpg,
    policy: &[f32],
    goal: [f32; 2],
    steps: usize,
    mut between: impl FnMut(&mut Ddpg) -> anyhow::Result<bool>,
) -> anyhow::Result<Option<(Vec<f32>, ImproveStats)>> {
    // Copy in (actor, target actor, optimiser reset) with no update, then train.
    ddpg.improve(policy, goal, 0)?;
    let mut sum = StatsSum::default();
    let mut done = 0;
    while done < steps {
        if done > 0 && !between(ddpg)? {
            return Ok(None);
        }
        let n = (steps - done).min(UPDATES_PER_CHUNK);
        sum.add(&ddpg.train(goal, n)?);
        done += n;
    }
    Ok(Some((ddpg.actor().to_flat()?, sum.mean())))
}

/// What a learner did, printed as one JSON line when it stops.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub learner_id: u32,
    pub run_id: String,
    /// None when it stopped on an error.
    pub exit: Option<Exit>,
    pub slabs: u64,
    pub lost_slabs: u64,
    /// Transitions ever pushed into the replay.
    pub transitions: u64,
    /// Transitions held at the end.
    pub replay: usize,
    pub jobs_received: u64,
    pub jobs_done: u64,
    pub duplicate_jobs: u64,
    /// Jobs answered unchanged because the replay was empty.
    pub jobs_without_data: u64,
    /// Live slabs skipped because the warm-up had read them from the recording.
    pub already_recorded: u64,
    /// Of `slabs`, those `replay --republish` published into the run.
    pub replayed_slabs: u64,
    /// The generation of the critic snapshot it continued from (a resumed run).
    pub critic_from_generation: Option<u32>,
}

/// The learner's ports; heartbeats, run control and signals go through the link.
struct Wire {
    link: WorkerLink,
    slabs: Sub<TrajectorySlab>,
    jobs: Sub<LearnJob>,
    results: Pub<LearnResult>,
    wake_me: Listener<ipc::Service>,
}

impl Wire {
    fn heartbeat(&mut self, replay_len: usize, lost: u64) -> anyhow::Result<()> {
        self.link.beat.work_units = replay_len as u64;
        self.link.beat.lost_samples = lost;
        self.link.heartbeat()
    }

    fn heartbeat_if_due(&mut self, replay_len: usize, lost: u64) -> anyhow::Result<()> {
        self.link.beat.work_units = replay_len as u64;
        self.link.beat.lost_samples = lost;
        self.link.heartbeat_if_due()
    }
}

pub struct Learner {
    id: u32,
    run_id: u64,
    ddpg: Ddpg,
    ingest: SlabIngest,
    wire: Wire,
    queue: VecDeque<Box<LearnJob>>,
    recent: RecentIds,
    duplicate_jobs: u64,
    jobs_without_data: u64,
    /// Critic snapshots in the run directory (none for a learner made by `new`).
    snapshots: Option<Snapshots>,
    /// The generation of the snapshot this learner continued from.
    restored_from: Option<u32>,
}

impl Learner {
    /// Joins the run in `run_dir`: its config.toml and its iceoryx2 settings
    /// (loaded as this process's global iceoryx2 config).
    pub fn join(run_dir: &Path, learner_id: u32, device: Device) -> anyhow::Result<Learner> {
        let cfg = RunConfig::load(run_dir)?;
        let iox = transport::load_iceoryx_config(run_dir)?;
        let mut learner = Learner::new(&cfg, iox, learner_id, device)?;
        // An evolver resumed from an older periodic checkpoint needs an older snapshot.
        learner.snapshots = Some(Snapshots::new(run_dir, learner_id, cfg.run.checkpoint_every as usize + 1));
        // Before the first heartbeat: the evolver sends no job until we are warm.
        let warm = learner.warm_up(run_dir)?;
        if warm.slabs > 0 {
            eprintln!("learner {learner_id}: warmed the replay from {} recording(s): {} slabs, {} transitions", warm.files, warm.slabs, warm.transitions);
        } else if warm.files > 0 {
            // A fresh run: the recorder made its file before any episode ended.
            eprintln!("learner {learner_id}: the run's recording holds no episode yet; the replay fills from live slabs");
        }
        Ok(learner)
    }

    /// Fills the replay with the episodes the run already produced, from its
    /// recordings (RUN_DIR/recording*.mcap, the newest possibly still being written:
    /// it is read up to its last complete chunk). Our slab subscriber exists already,
    /// so what is published from now on arrives live; live slabs the newest recording
    /// also holds are skipped by (sim, sequence). Older recordings belong to earlier
    /// sessions of a resumed run, whose sims numbered their slabs afresh.
    pub fn warm_up(&mut self, run_dir: &Path) -> anyhow::Result<WarmUp> {
        let paths = recording::run_recordings(run_dir).with_context(|| format!("cannot list {}", run_dir.display()))?;
        let mut warm = WarmUp::default();
        for (i, path) in paths.iter().enumerate() {
            let newest = i + 1 == paths.len();
            let recording = match Recording::open(path) {
                Ok(r) => r,
                Err(e) => {
                    eprintln!("learner {}: skipping {} for the warm-up: {e}", self.id, path.display());
                    continue;
                }
            };
            warm.files += 1;
            for entry in recording.slabs() {
                let recorded = match entry {
                    Ok(r) => r,
                    Err(e) => {
                        eprintln!("learner {}: stopped reading {} at damaged data: {e}", self.id, path.display());
                        break;
                    }
                };
                let h = recorded.slab.header;
                match self.ingest.accepts(&h) {
                    Ok(true) => {}
                    Ok(false) => continue,
                    Err(e) => {
                        eprintln!("learner {}: stopped reading {} at damaged data: {e}", self.id, path.display());
                        break;
                    }
                }
                let steps = h.steps as usize;
                self.ddpg.push_episode(&recorded.slab.obs[..=steps], &recorded.slab.act[..steps])?;
                warm.slabs += 1;
                warm.transitions += steps as u64;
                if newest {
                    let next = self.ingest.recorded.entry(h.sim_id).or_insert(0);
                    *next = (*next).max(h.sequence + 1);
                }
            }
        }
        Ok(warm)
    }

    /// A learner of the run `cfg` describes, on the iceoryx2 settings `iox`.
    pub fn new(cfg: &RunConfig, iox: &Config, learner_id: u32, device: Device) -> anyhow::Result<Learner> {
        let run = cfg.run.run_id()?;
        let name = format!("learner-{learner_id}");
        // Two learners with one id would be one peer to the evolver, which then
        // sends one's jobs to whichever reads first: refuse before joining.
        if let Some(pid) = live_node_named(iox, &name)? {
            bail!("learner id {learner_id} is taken in run {} (process {pid}); pick another --learner-id", run.hex());
        }
        let node = transport::create_node(iox, &name)?;
        let ep = Endpoint::new(node, cfg.transport.clone());
        // Subscribe before the first heartbeat announces us, so nothing addressed
        // to us can precede our subscribers.
        let slabs = ep.subscriber::<TrajectorySlab>()?;
        let jobs = ep.subscriber::<LearnJob>()?;
        let results = ep.publisher::<LearnResult>()?;
        let wake_me = ep.listener(Wake::Learners)?;
        let ddpg = Ddpg::new(cfg.ddpg.clone(), device, learner_seed(cfg.run.seed, learner_id))?;
        let link = WorkerLink::new(ep, run.0, Role::Learner, learner_id)?;
        let wire = Wire { link, slabs, jobs, results, wake_me };
        Ok(Learner {
            id: learner_id,
            run_id: run.0,
            ddpg,
            ingest: SlabIngest::new(run.0),
            wire,
            queue: VecDeque::new(),
            recent: RecentIds::default(),
            duplicate_jobs: 0,
            jobs_without_data: 0,
            snapshots: None,
            restored_from: None,
        })
    }

    pub fn id(&self) -> u32 {
        self.id
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn ddpg(&self) -> &Ddpg {
        &self.ddpg
    }

    pub fn ingest(&self) -> &SlabIngest {
        &self.ingest
    }

    /// Moves every slab that has arrived into the replay.
    pub fn drain_slabs(&mut self) -> anyhow::Result<usize> {
        self.ingest.drain(&self.wire.slabs, &mut self.ddpg)
    }

    /// Transitions in the replay and received for it.
    fn held(&self) -> usize {
        self.ddpg.replay().len() + self.ingest.pending_transitions()
    }

    pub fn summary(&self, exit: Option<Exit>) -> Summary {
        let beat = &self.wire.link.beat;
        Summary {
            learner_id: self.id,
            run_id: format!("{:08x}", self.run_id),
            exit,
            slabs: self.ingest.slabs(),
            lost_slabs: self.ingest.lost(),
            transitions: self.ddpg.replay().seen(),
            replay: self.ddpg.replay().len(),
            jobs_received: beat.jobs_received,
            jobs_done: beat.jobs_done,
            duplicate_jobs: self.duplicate_jobs,
            jobs_without_data: self.jobs_without_data,
            already_recorded: self.ingest.already_recorded(),
            replayed_slabs: self.ingest.replayed(),
            critic_from_generation: self.restored_from,
        }
    }

    /// Serves jobs until the run ends, a signal arrives or the evolver disappears.
    pub fn serve(&mut self) -> anyhow::Result<Exit> {
        let served = self.serve_loop();
        if served.is_err() {
            // Stopping on an error: say so at once rather than let the evolver wait
            // a peer timeout before it re-issues our jobs.
            self.wire.link.beat.leaving = 1;
            let _ = self.heartbeat();
        }
        served
    }

    fn serve_loop(&mut self) -> anyhow::Result<Exit> {
        let heartbeat = self.wire.link.ep.cfg.heartbeat();
        loop {
            if let Some(exit) = self.wire.link.should_leave()? {
                self.leave()?;
                return Ok(exit);
            }
            self.ingest.receive(&self.wire.slabs, &mut self.ddpg)?;
            self.drain_jobs()?;
            self.heartbeat_if_due()?;
            match self.queue.pop_front() {
                Some(job) => {
                    if self.run_job(&job)? {
                        self.wire.link.beat.jobs_done += 1;
                        self.heartbeat()?;
                    }
                }
                None => wait_for_wake(&self.wire.wake_me, heartbeat),
            }
        }
    }

    fn heartbeat(&mut self) -> anyhow::Result<()> {
        self.wire.heartbeat(self.held(), self.ingest.lost())
    }

    fn heartbeat_if_due(&mut self) -> anyhow::Result<()> {
        self.wire.heartbeat_if_due(self.held(), self.ingest.lost())
    }

    /// Queues the jobs addressed to this learner, each job id once.
    fn drain_jobs(&mut self) -> anyhow::Result<()> {
        while let Some(sample) = self.wire.jobs.receive().map_err(|e| anyhow::anyhow!("receive learn jobs: {e:?}"))? {
            let job = sample.payload();
            if job.learner_id != self.id || job.run_id != self.run_id {
                continue;
            }
            self.wire.link.beat.jobs_received += 1;
            if !self.recent.insert(job.job_id) {
                self.duplicate_jobs += 1;
                continue;
            }
            self.queue.push_back(Box::new(*job));
        }
        Ok(())
    }

    /// Improves the job's policy and publishes the result. False when a signal
    /// cut the job short (the evolver re-issues it once we have left).
    fn run_job(&mut self, job: &LearnJob) -> anyhow::Result<bool> {
        let start = Instant::now();
        if let Some(snapshots) = &mut self.snapshots {
            if let Some(g) = snapshots.before_job(&mut self.ddpg, job.generation)? {
                eprintln!("learner {}: continues with the critic it had before generation {g} (Adam moments start afresh)", self.id);
                self.restored_from = Some(g);
            }
        }
        // The freshest replay the job can have.
        self.drain_slabs()?;
        let replay_size = self.ddpg.replay().len() as u64;
        // None: the policy goes back unchanged.
        let (improved, stats) = if replay_size == 0 {
            // DDPG cannot sample from nothing; the evolver still gets an answer,
            // with NaN losses and replay_size 0 saying no update ran.
            self.jobs_without_data += 1;
            eprintln!("learner {}: job {} arrived before any slab: policy {} returned unchanged", self.id, job.job_id, job.policy_id);
            (None, ImproveStats { critic_loss: f64::NAN, actor_loss: f64::NAN, mean_q: f64::NAN, updates: 0 })
        } else {
            let (ingest, wire) = (&mut self.ingest, &mut self.wire);
            let trained = improve_in_chunks(&mut self.ddpg, &job.params, job.goal, job.steps as usize, |ddpg| {
                if wire.link.signalled() {
                    return Ok(false);
                }
                // Taken, not added: the replay stays as the job found it.
                ingest.receive(&wire.slabs, ddpg)?;
                wire.heartbeat_if_due(ddpg.replay().len() + ingest.pending_transitions(), ingest.lost())?;
                Ok(true)
            })
            .with_context(|| format!("learn job {} (policy {})", job.job_id, job.policy_id))?;
            match trained {
                Some((params, stats)) => (Some(params), stats),
                None => return Ok(false),
            }
        };
        let (run_id, learner_id) = (self.run_id, self.id);
        send_in_place(&self.wire.results, |r: &mut LearnResult| {
            r.run_id = run_id;
            r.job_id = job.job_id;
            r.policy_id = job.policy_id;
            r.replay_size = replay_size;
            r.generation = job.generation;
            r.learner_id = learner_id;
            r.critic_loss = stats.critic_loss as f32;
            r.actor_loss = stats.actor_loss as f32;
            r.mean_q = stats.mean_q as f32;
            r.seconds = start.elapsed().as_secs_f32();
            match &improved {
                Some(params) => r.params.copy_from_slice(params),
                None => r.params = job.params,
            }
        })?;
        self.wire.link.wake_evolver();
        Ok(true)
    }

    /// Tells the evolver not to send us more work; queued jobs get re-issued.
    fn leave(&mut self) -> anyhow::Result<()> {
        // Slabs already delivered still count in the summary.
        self.drain_slabs()?;
        self.wire.link.beat.leaving = 1;
        self.heartbeat().context("send leaving heartbeat")
    }
}

/// The process id of a live node of this run named `name`, if there is one.
fn live_node_named(iox: &Config, name: &str) -> anyhow::Result<Option<u32>> {
    let mut found = None;
    Node::<ipc::Service>::list(iox, |state| {
        if let NodeState::Alive(view) = &state {
            if let Some(details) = view.details() {
                if details.name().as_str() == name {
                    found = Some(details.process_id().value() as u32);
                    return CallbackProgression::Stop;
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared::config::{DdpgConfig, Preset};

    use shared::policy::Policy;

    #[test]
    fn sequence_gaps_count_as_losses_per_sim_and_late_joins_and_restarts_do_not() {
        let mut ingest = SlabIngest::new(1);
        // Sim 1 published 0..5 before this learner subscribed.
        for (sim, seq) in [(0, 0), (1, 5), (0, 1), (0, 4), (1, 6), (1, 8), (0, 5)] {
            ingest.count(sim, seq);
        }
        // sim 0 skipped 2 and 3, sim 1 skipped 7.
        assert_eq!((ingest.slabs(), ingest.lost()), (7, 3));
        // sim 0 restarted: its numbers begin again at 0.
        ingest.count(0, 0);
        ingest.count(0, 1);
        assert_eq!((ingest.slabs(), ingest.lost()), (9, 3));
        ingest.count(0, 3);
        assert_eq!(ingest.lost(), 4);
    }

    #[test]
    fn recent_ids_drop_repeats_and_forget_the_oldest() {
        let mut r = RecentIds::default();
        assert!(r.insert(5));
        assert!(!r.insert(5));
        for id in 100..100 + REMEMBERED_JOBS as u64 {
            assert!(r.insert(id));
        }
        // 5 was the oldest and is forgotten; the newest are remembered.
        assert!(r.insert(5));
        assert!(!r.insert(100 + REMEMBERED_JOBS as u64 - 1));
    }

    #[test]
    fn learner_seeds_differ_per_learner_and_per_run() {
        assert_eq!(learner_seed(1, 0), learner_seed(1, 0));
        assert_ne!(learner_seed(1, 0), learner_seed(1, 1));
        assert_ne!(learner_seed(1, 0), learner_seed(2, 0));
    }

    fn filled_ddpg(seed: u64) -> Ddpg {
        tch::set_num_threads(1);
        let mut ddpg = Ddpg::new(DdpgConfig::preset(Preset::Paper), Device::Cpu, seed).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        for _ in 0..4 {
            let obs: Vec<[f32; OBS_DIM]> = (0..=50).map(|_| std::array::from_fn(|_| rng.gen_range(-1.0..1.0))).collect();
            let act: Vec<[f32; ACT_DIM]> = (0..50).map(|_| std::array::from_fn(|_| rng.gen_range(-30.0..30.0))).collect();
            ddpg.push_episode(&obs, &act).unwrap();
        }
        ddpg
    }

    #[test]
    fn chunked_improvement_equals_one_improve_call_bit_for_bit() {
        let policy: Vec<f32> = Policy::random(&mut ChaCha8Rng::seed_from_u64(9)).params().iter().map(|p| p * 0.1).collect();
        let steps = 2 * UPDATES_PER_CHUNK + 3;
        let mut whole = filled_ddpg(3);
        let (expected, expected_stats) = whole.improve(&policy, [1.0, -2.0], steps).unwrap();
        let mut chunked = filled_ddpg(3);
        let mut calls = 0;
        let (got, stats) = improve_in_chunks(&mut chunked, &policy, [1.0, -2.0], steps, |_| {
            calls += 1;
            Ok(true)
        })
        .unwrap()
        .unwrap();
        assert_eq!(calls, 2, "between runs once between each pair of chunks");
        assert!(expected.iter().zip(&got).all(|(a, b)| a.to_bits() == b.to_bits()), "weights differ");
        assert_ne!(got, policy);
        assert_eq!(stats.updates, steps);
        // Means of chunk means agree with the one-call mean up to rounding.
        assert!((stats.critic_loss - expected_stats.critic_loss).abs() <= 1e-5 * expected_stats.critic_loss.abs().max(1.0), "{stats:?} vs {expected_stats:?}");
        assert!((stats.mean_q - expected_stats.mean_q).abs() <= 1e-5 * expected_stats.mean_q.abs().max(1.0), "{stats:?} vs {expected_stats:?}");
    }

    #[test]
    fn chunked_improvement_stops_when_told_and_zero_steps_return_the_policy() {
        let policy: Vec<f32> = Policy::random(&mut ChaCha8Rng::seed_from_u64(1)).params().to_vec();
        let mut ddpg = filled_ddpg(0);
        let out = improve_in_chunks(&mut ddpg, &policy, [0.0, 0.0], 3 * UPDATES_PER_CHUNK, |_| Ok(false)).unwrap();
        assert!(out.is_none());
        let (same, stats) = improve_in_chunks(&mut ddpg, &policy, [0.0, 0.0], 0, |_| unreachable!()).unwrap().unwrap();
        assert_eq!(same, policy);
        assert_eq!(stats.updates, 0);
        assert!(stats.critic_loss.is_nan());
    }
}
