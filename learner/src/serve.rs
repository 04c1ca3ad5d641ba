//! `learner serve`: one learner process of a run (docs/reference.md#rl-step). It keeps the run's
//! replay buffer, fed straight from the trajectory slabs in shared memory, and
//! answers the evolver's improvement jobs: copy the policy into the actor, run M
//! DDPG updates towards the job's goal, publish the improved policy.
//!
//! The loop, one pass per wake-up (a slab, a job, a control heartbeat) or per
//! heartbeat interval:
//! 1. a signal (SIGINT/SIGTERM) or a RunControl state other than Running: save the
//!    learner state (see `snapshot`), send a `leaving` heartbeat and stop; the
//!    evolver silent too long: stop with an error;
//! 2. take every slab that has arrived (its episode copied out of shared memory:
//!    the slab service drops a slow subscriber's oldest samples);
//! 3. queue the jobs addressed to this learner that pass their check, dropping job
//!    ids already seen;
//! 4. heartbeat when due;
//! 5. run the oldest queued job, or sleep until woken.
//!
//! The replay a job trains on is fixed by the job (`LearnJob::replay_through_job`,
//! R): before it, the replay holds exactly the run's evaluation episodes
//! (population and improved) of job ids below R, each job id once, in job-id
//! order, whatever order and however often they arrived. Episodes of ids not yet
//! arrived are waited for (at most [`MISSING_EPISODE_WAIT`], taking slabs and
//! heartbeating meanwhile), then counted missing; episodes of ids >= R wait for a
//! later job; a second copy of a job id (a re-issued job, a resumed run's re-run
//! generation, the warm-up's recorded copy) is dropped. Slabs `replay --republish`
//! publishes (`JobKind::Replayed`, another run's episodes) enter before the next
//! job in arrival order. Each job's replay sampling is seeded from (run seed, job
//! id), so with one learner (or a job re-issued to a learner restored from the same
//! snapshot) a seed's run is the same with any number of sims and across a resume.
//!
//! A job's updates run in chunks of [`UPDATES_PER_CHUNK`]; between chunks the
//! learner takes slabs and heartbeats when due, so a long job neither loses data
//! nor looks dead; what it takes waits for a later job.
//!
//! Nothing received is trusted: each slab is checked with `validate::slab`, each
//! job with `validate::learn_job`; refused ones are counted (`bad_slabs`,
//! `bad_jobs`), logged once per sender, and never reach the replay or the critic.
//! A job whose training turns a weight non-finite is undone (the state from before
//! it comes back) and answered with the policy unchanged and NaN losses.
//!
//! A learner that attaches to a running run first warms its replay from the run's
//! recordings (RUN_DIR/recording*.mcap, read up to the last complete chunk) under
//! the same rule, then takes the live slabs. Without a recording (`--no-record`) it
//! starts empty; until the first episode is in, jobs are answered with the policy
//! unchanged and NaN losses (`replay_size` 0 says why).

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::config::Config;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::*;
use serde::Serialize;
use shared::cli::OrBadInput;
use shared::config::RunConfig;
use shared::env::{ACT_DIM, OBS_DIM};
use shared::messages::{LearnJob, LearnResult, Role};
use shared::services::{send_in_place, wait_for_wake, Endpoint, Pub, Sub, Wake};
use shared::recording::{self, Recording};
use shared::sequence::SequenceGaps;
use shared::slab::{JobKind, TrajectorySlab, REPLAY_STREAM_BASE};
use shared::transport;
use shared::validate::{self, Invalid, Refusals};
pub use shared::worker_link::Exit;
use shared::worker_link::WorkerLink;
use tch::Device;

use crate::ddpg::{Ddpg, ImproveStats};
use crate::snapshot::Snapshots;

/// Job ids remembered to drop duplicates of re-sent jobs.
const REMEMBERED_JOBS: usize = 4096;
/// DDPG updates between two looks at the wire during a job: ~10 ms on CPU at
/// batch 256 (`learner bench`), short next to a heartbeat and to the time 32 sims
/// need to fill a slab buffer.
pub const UPDATES_PER_CHUNK: usize = 10;
/// How long a job waits for episodes below its `replay_through_job` that have not
/// arrived. Every such slab was published before the evolver had its result, so it
/// is normally in our queue already; one that is not was lost (or published before
/// this learner subscribed and never recorded).
pub const MISSING_EPISODE_WAIT: Duration = Duration::from_secs(2);
/// Episodes still missing after that were published before this learner subscribed
/// (a learner restarted mid-run) or lost on the way: the recorder has them, and ends
/// its open chunk within `max_chunk_age`, so the newest recording is read again for
/// them for up to three chunk ages, every [`CATCH_UP_EVERY`].
pub const CATCH_UP_WAIT: Duration = Duration::from_secs(15);
pub const CATCH_UP_EVERY: Duration = Duration::from_millis(2500);
/// Received episodes held back at most (~76 KB each): past this many (a learner in
/// a run that sends it no job, e.g. NS-GA) the lowest job ids enter the replay
/// early. A normal run holds about one generation; a warm-up, the episodes since
/// the checkpoint the run resumes from.
const MAX_PENDING_EPISODES: usize = 2048;
/// A job's `replay_through_job` may lie at most this far beyond the newest job id
/// seen (its own slabs may still be on the way, or be lost); further is a broken
/// sender, whose bound would make every later episode look like a copy.
const MAX_REPLAY_LEAD: u64 = MAX_PENDING_EPISODES as u64;

/// The learner's critic-initialisation seed: reproducible per (run seed, learner
/// id), different for each learner of a run.
pub fn learner_seed(run_seed: u64, learner_id: u32) -> u64 {
    // A fixed tag keeps the learner's stream apart from other uses of the run seed.
    splitmix64(run_seed ^ splitmix64(0x6c65_6172_6e65_7200 ^ u64::from(learner_id)))
}

/// The replay's reservoir seed: the run's, so every learner of a run (and a
/// resumed one) keeps the same transitions of the same episodes.
pub fn replay_seed(run_seed: u64) -> u64 {
    splitmix64(run_seed ^ splitmix64(0x7265_706c_6179_0000))
}

/// A learn job's sampling seed: depends on the job only, not on the learner.
pub fn job_seed(run_seed: u64, job_id: u64) -> u64 {
    splitmix64(run_seed ^ splitmix64(0x6a6f_6273_0000_0000 ^ job_id))
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Where a slab came from.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Source {
    /// The slab service.
    Live,
    /// A recording; `newest`: the current session's (its sims' sequence numbers
    /// are those the live slabs continue).
    Recorded { newest: bool },
}

/// What [`SlabIngest::offer`] did with a slab.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Offered {
    /// Another run's, or a benchmark episode.
    NotOurs,
    /// Failed its check.
    Refused,
    /// A copy of a job id already taken.
    Duplicate,
    /// Waiting to enter the replay.
    Held,
}

/// The run's episodes on their way into the replay, under the job-id rule (see the
/// module's doc), and what the slabs of a run have brought.
#[derive(Debug)]
pub struct SlabIngest {
    run_id: u64,
    /// "learner N", for the log.
    me: String,
    /// Per publishing sim (or replay tool), over the live slabs.
    gaps: SequenceGaps<u32>,
    /// Per publisher of the newest recording, the sequence after the last it held.
    recorded_next: HashMap<u32, u64>,
    /// Per live publisher, the first sequence seen.
    first_live: HashMap<u32, u64>,
    slabs: u64,
    /// Live slabs the newest recording already held (by publisher and sequence).
    already_recorded: u64,
    duplicates: u64,
    /// Of `slabs`, those a replay tool published (recorded episodes of another run).
    replayed: u64,
    refused: Refusals,
    /// The run's episodes of job ids >= `next_job`, by job id.
    pending: BTreeMap<u64, PendingEpisode>,
    /// Replayed episodes, in arrival order.
    pending_replayed: Vec<PendingEpisode>,
    /// Replayed episodes seen, by (stream, sequence): each enters once.
    replayed_seen: HashSet<(u32, u64)>,
    /// Job ids below this are in the replay or were given up on.
    next_job: u64,
    /// The newest job id of the run's own episodes seen.
    newest_job: Option<u64>,
    /// Job ids a job went on without.
    missing: u64,
    /// Episodes entered ahead of their job because too many were held.
    early: u64,
}

/// An episode copied out of its slab, waiting to enter the replay.
#[derive(Clone, Debug)]
struct PendingEpisode {
    obs: Vec<[f32; OBS_DIM]>,
    act: Vec<[f32; ACT_DIM]>,
}

impl SlabIngest {
    pub fn new(run_id: u64, learner_id: u32) -> SlabIngest {
        SlabIngest {
            run_id,
            me: format!("learner {learner_id}"),
            gaps: SequenceGaps::default(),
            recorded_next: HashMap::new(),
            first_live: HashMap::new(),
            slabs: 0,
            already_recorded: 0,
            duplicates: 0,
            replayed: 0,
            refused: Refusals::default(),
            pending: BTreeMap::new(),
            pending_replayed: Vec::new(),
            replayed_seen: HashSet::new(),
            next_job: 0,
            newest_job: None,
            missing: 0,
            early: 0,
        }
    }

    /// Live slabs of this run received (copies of a job id included).
    pub fn slabs(&self) -> u64 {
        self.slabs
    }

    /// Slabs known lost: gaps between the live slabs seen of a publisher. Not those
    /// before its first: a learner attached mid-run never could have had them.
    pub fn lost(&self) -> u64 {
        self.gaps.between()
    }

    /// Live slabs the newest recording already held.
    pub fn already_recorded(&self) -> u64 {
        self.already_recorded
    }

    /// Copies of a job id (or of a replayed slab) already taken, dropped.
    pub fn duplicates(&self) -> u64 {
        self.duplicates
    }

    /// Live slabs taken that a replay tool published into the run.
    pub fn replayed(&self) -> u64 {
        self.replayed
    }

    /// Slabs refused by `validate::slab`.
    pub fn refused(&self) -> u64 {
        self.refused.count()
    }

    /// Job ids a job went on without (lost, or never seen).
    pub fn missing(&self) -> u64 {
        self.missing
    }

    /// Episodes entered ahead of their job because too many were held.
    pub fn early(&self) -> u64 {
        self.early
    }

    /// Job ids below this are in the replay (or given up on).
    pub fn next_job(&self) -> u64 {
        self.next_job
    }

    /// Slabs published before this learner subscribed that the recording did not
    /// hold: per live publisher, the sequence numbers between the newest
    /// recording's last and the first live one.
    pub fn unseen(&self) -> u64 {
        self.first_live.iter().map(|(sim, &first)| first.saturating_sub(self.recorded_next.get(sim).copied().unwrap_or(0))).sum()
    }

    /// Takes one slab: checks it, and holds its episode for the replay unless it is
    /// not this run's experience or a copy of one taken already.
    pub fn offer(&mut self, slab: &TrajectorySlab, source: Source) -> Offered {
        let h = &slab.header;
        if h.run_id != self.run_id {
            return Offered::NotOurs;
        }
        if let Err(why) = validate::slab(slab) {
            let sender = if h.sim_id >= REPLAY_STREAM_BASE { Role::Tool } else { Role::Sim };
            let what = if source == Source::Live { "slab" } else { "recorded slab" };
            self.refused.refuse(&self.me, what, (sender, h.sim_id), &why);
            return Offered::Refused;
        }
        let kind = JobKind::from_u32(h.job_kind).expect("validated");
        if kind == JobKind::Bench {
            return Offered::NotOurs;
        }
        match source {
            Source::Live => {
                self.gaps.see(h.sim_id, h.sequence);
                self.slabs += 1;
                self.first_live.entry(h.sim_id).or_insert(h.sequence);
                if self.recorded_next.get(&h.sim_id).is_some_and(|&next| h.sequence < next) {
                    self.already_recorded += 1;
                }
                if kind == JobKind::Replayed {
                    self.replayed += 1;
                }
            }
            Source::Recorded { newest: true } => {
                let next = self.recorded_next.entry(h.sim_id).or_insert(0);
                *next = (*next).max(h.sequence + 1);
            }
            Source::Recorded { newest: false } => {}
        }
        let steps = h.steps as usize;
        let episode = || PendingEpisode { obs: slab.obs[..=steps].to_vec(), act: slab.act[..steps].to_vec() };
        if kind == JobKind::Replayed {
            // Another run's episodes: no job-id rule, each (stream, sequence) once
            // (only the current session's recording shares the live numbering).
            let fresh = source == Source::Recorded { newest: false } || self.replayed_seen.insert((h.sim_id, h.sequence));
            if !fresh {
                self.duplicates += 1;
                return Offered::Duplicate;
            }
            self.pending_replayed.push(episode());
            return Offered::Held;
        }
        self.newest_job = Some(self.newest_job.map_or(h.job_id, |n| n.max(h.job_id)));
        if h.job_id < self.next_job || self.pending.contains_key(&h.job_id) {
            self.duplicates += 1;
            return Offered::Duplicate;
        }
        self.pending.insert(h.job_id, episode());
        Offered::Held
    }

    /// Takes every slab that has arrived (its episode copied out of shared memory:
    /// the slab service drops a slow subscriber's oldest samples). Returns the
    /// number held for the replay.
    pub fn receive(&mut self, slabs: &Sub<TrajectorySlab>) -> anyhow::Result<usize> {
        let mut held = 0;
        while let Some(sample) = slabs.receive().map_err(|e| anyhow::anyhow!("receive slabs: {e:?}"))? {
            if self.offer(sample.payload(), Source::Live) == Offered::Held {
                held += 1;
            }
        }
        Ok(held)
    }

    /// Whether a job's `replay_through_job` is believable: not far beyond every
    /// episode seen. Before any episode there is nothing to judge it by (a learner
    /// attached to a run without a recording, between two generations' slabs).
    pub fn check_through(&self, through: u64) -> Result<(), Invalid> {
        let Some(newest) = self.newest_job else { return Ok(()) };
        let reach = (newest + 1).saturating_add(MAX_REPLAY_LEAD);
        if through > reach {
            return Err(Invalid(format!("asks for the replay through job {through}; the run's episodes seen reach job {:?}", self.newest_job)));
        }
        Ok(())
    }

    /// Whether every job id below `through` not yet in the replay is held.
    pub fn ready(&self, through: u64) -> bool {
        self.missing_below(through) == 0
    }

    /// Whether the replay still waits for the episode of `job_id` (below `through`).
    pub fn wants(&self, job_id: u64, through: u64) -> bool {
        job_id >= self.next_job && job_id < through && !self.pending.contains_key(&job_id)
    }

    /// Job ids below `through`, not yet in the replay, not held.
    pub fn missing_below(&self, through: u64) -> u64 {
        let wanted = through.saturating_sub(self.next_job);
        wanted - self.pending.range(self.next_job..through.max(self.next_job)).count() as u64
    }

    /// Puts the held episodes of job ids below `through` into the replay in job-id
    /// order (those not held are counted missing), then the replayed ones.
    pub fn enter(&mut self, ddpg: &mut Ddpg, through: u64) -> anyhow::Result<()> {
        self.missing += self.missing_below(through);
        self.push_through(ddpg, through)
    }

    /// Puts the held episodes of job ids below `through` into the replay in job-id
    /// order, then the replayed ones; counts nothing missing.
    fn push_through(&mut self, ddpg: &mut Ddpg, through: u64) -> anyhow::Result<()> {
        if through > self.next_job {
            let rest = self.pending.split_off(&through);
            for (_, e) in std::mem::replace(&mut self.pending, rest) {
                ddpg.push_episode(&e.obs, &e.act)?;
            }
            self.next_job = through;
        }
        for e in self.pending_replayed.drain(..) {
            ddpg.push_episode(&e.obs, &e.act)?;
        }
        Ok(())
    }

    /// Everything held enters the replay (a learner leaving, so its summary counts
    /// all it took). The gaps between are jobs no job of ours waited for (still in
    /// flight when the run stopped): not missing.
    pub fn enter_all(&mut self, ddpg: &mut Ddpg) -> anyhow::Result<()> {
        let through = self.pending.keys().next_back().map_or(self.next_job, |last| last + 1);
        self.push_through(ddpg, through)
    }

    /// Past [`MAX_PENDING_EPISODES`] held, the lowest job ids enter now (call
    /// between jobs only: the replay must not change under a job).
    pub fn admit_overflow(&mut self, ddpg: &mut Ddpg) -> anyhow::Result<()> {
        while self.pending.len() + self.pending_replayed.len() > MAX_PENDING_EPISODES {
            if !self.pending_replayed.is_empty() {
                for e in self.pending_replayed.drain(..) {
                    ddpg.push_episode(&e.obs, &e.act)?;
                }
                continue;
            }
            let (&lowest, _) = self.pending.first_key_value().expect("over the limit");
            if self.early == 0 {
                tracing::warn!("{}: more than {MAX_PENDING_EPISODES} episodes wait for a job: the oldest enter the replay ahead of it", self.me);
            }
            self.early += 1;
            self.enter(ddpg, lowest + 1)?;
        }
        Ok(())
    }

    /// Transitions held, not yet in the replay.
    pub fn pending_transitions(&self) -> usize {
        self.pending.values().chain(&self.pending_replayed).map(|e| e.act.len()).sum()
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
    seconds: f64,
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
        self.seconds += s.seconds;
    }

    fn mean(&self) -> ImproveStats {
        let n = self.updates as f64;
        let mean = |sum: f64| if self.updates == 0 { f64::NAN } else { sum / n };
        ImproveStats { critic_loss: mean(self.critic_loss), actor_loss: mean(self.actor_loss), mean_q: mean(self.mean_q), updates: self.updates, seconds: self.seconds }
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

/// How a job's training ended.
#[derive(Clone, Debug, PartialEq)]
pub enum JobOutcome {
    /// The improved policy, all finite.
    Improved(Vec<f32>, ImproveStats),
    /// Training turned a weight non-finite: the learner's state was put back as it
    /// was before the job; the policy goes back unchanged.
    Diverged,
    /// `between` said stop: the state was put back as it was before the job.
    Abandoned,
}

/// One learn job on `ddpg` (whose replay is the job's): sampling seeded from the
/// job alone, the updates in chunks with `between` called between them, and the
/// learner's state restored when the job does not finish or goes non-finite.
pub fn train_job(
    ddpg: &mut Ddpg,
    job: &LearnJob,
    run_seed: u64,
    between: impl FnMut(&mut Ddpg) -> anyhow::Result<bool>,
) -> anyhow::Result<JobOutcome> {
    let before = ddpg.state()?;
    ddpg.reseed_sampling(job_seed(run_seed, job.job_id));
    let outcome = match improve_in_chunks(ddpg, &job.params, job.goal, job.steps as usize, between)? {
        None => JobOutcome::Abandoned,
        Some((params, _)) if !(params.iter().all(|p| p.is_finite()) && ddpg.is_finite()) => JobOutcome::Diverged,
        Some((params, stats)) => return Ok(JobOutcome::Improved(params, stats)),
    };
    ddpg.restore(&before)?;
    Ok(outcome)
}

/// NaN losses: no update counts.
const NO_UPDATE: ImproveStats = ImproveStats { critic_loss: f64::NAN, actor_loss: f64::NAN, mean_q: f64::NAN, updates: 0, seconds: 0.0 };

/// What a learner did, printed as one JSON line when it stops.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct Summary {
    pub learner_id: u32,
    pub run_id: String,
    /// None when it stopped on an error.
    pub exit: Option<Exit>,
    /// Live slabs of the run received (copies included, refused ones not).
    pub slabs: u64,
    pub lost_slabs: u64,
    /// Slabs published before it subscribed that the recording did not hold.
    pub unseen_slabs: u64,
    /// Slabs refused by their check (never in the replay).
    pub bad_slabs: u64,
    /// Copies of a job id already taken (re-issued jobs, re-run generations,
    /// live copies of recorded episodes), dropped.
    pub duplicate_slabs: u64,
    /// Job ids a job went on without after waiting (lost or unseen).
    pub missing_episodes: u64,
    /// Episodes entered ahead of their job because too many waited.
    pub early_episodes: u64,
    /// Transitions ever pushed into the replay.
    pub transitions: u64,
    /// Transitions held at the end.
    pub replay: usize,
    pub jobs_received: u64,
    pub jobs_done: u64,
    pub duplicate_jobs: u64,
    /// Jobs refused by their check (never run).
    pub bad_jobs: u64,
    /// Jobs whose training went non-finite: undone, answered unchanged.
    pub diverged_jobs: u64,
    /// Jobs answered unchanged because the replay was empty.
    pub jobs_without_data: u64,
    /// Live slabs the newest recording already held.
    pub already_recorded: u64,
    /// Of `slabs`, those `replay --republish` published into the run.
    pub replayed_slabs: u64,
    /// The learn job before which the snapshot it last continued from was taken
    /// (a restarted learner or a resumed run).
    pub state_from_job: Option<u64>,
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
    run_seed: u64,
    /// The most DDPG steps a job may ask for (the run's M).
    max_steps: u32,
    ddpg: Ddpg,
    ingest: SlabIngest,
    wire: Wire,
    queue: VecDeque<Box<LearnJob>>,
    recent: RecentIds,
    duplicate_jobs: u64,
    bad_jobs: Refusals,
    diverged_jobs: u64,
    jobs_without_data: u64,
    /// Snapshots in the run directory (none for a learner made by `new`).
    snapshots: Option<Snapshots>,
    /// The run directory, whose recordings hold what live slabs did not bring.
    run_dir: Option<std::path::PathBuf>,
    /// The learn job before which the snapshot it last continued from was taken.
    restored_from: Option<u64>,
    /// What the warm-up read; said once, with the unseen slabs, at the first job.
    warm: WarmUp,
    told_unseen: bool,
}

impl Learner {
    /// Joins the run in `run_dir`: its config.toml and its iceoryx2 settings
    /// (loaded as this process's global iceoryx2 config).
    pub fn join(run_dir: &Path, learner_id: u32, device: Device) -> anyhow::Result<Learner> {
        // A --run-dir that holds no run (or a broken config.toml) is bad input: exit 2.
        let cfg = RunConfig::load(run_dir).or_bad_input()?;
        let iox = transport::load_iceoryx_config(run_dir)?;
        let mut learner = Learner::new(&cfg, iox, learner_id, device)?;
        // An evolver resumed from an older periodic checkpoint needs an older snapshot.
        // Back to the oldest checkpoint a resume can start from: a generation's k jobs
        // for each generation since, and the state before them.
        let keep = (cfg.run.checkpoint_every as usize + 1) * cfg.rl.k + 1;
        learner.snapshots = Some(Snapshots::new(run_dir, learner_id, keep));
        learner.run_dir = Some(run_dir.to_path_buf());
        // Before the first heartbeat: the evolver sends no job until we are warm.
        let warm = learner.warm_up(run_dir)?;
        if warm.slabs > 0 {
            tracing::info!("learner {learner_id}: warmed the replay from {} recording(s): {} slabs, {} transitions", warm.files, warm.slabs, warm.transitions);
        } else if warm.files > 0 {
            // A fresh run: the recorder made its file before any episode ended.
            tracing::info!("learner {learner_id}: the run's recording holds no episode yet; the replay fills from live slabs");
        }
        learner.warm = warm;
        Ok(learner)
    }

    /// Takes the episodes the run already produced from its recordings
    /// (RUN_DIR/recording*.mcap, the newest possibly still being written: it is read
    /// up to its last complete chunk), under the same job-id rule as live slabs, so
    /// a resumed learner rebuilds the replay an uninterrupted one had. Our slab
    /// subscriber exists already, so what is published from now on arrives live.
    pub fn warm_up(&mut self, run_dir: &Path) -> anyhow::Result<WarmUp> {
        let paths = recording::run_recordings(run_dir).with_context(|| format!("cannot list {}", run_dir.display()))?;
        let mut warm = WarmUp::default();
        for (i, path) in paths.iter().enumerate() {
            let newest = i + 1 == paths.len();
            let recording = match Recording::open(path) {
                Ok(r) => r,
                Err(e) => {
                    tracing::warn!("learner {}: skipping {} for the warm-up: {e}", self.id, path.display());
                    continue;
                }
            };
            warm.files += 1;
            for entry in recording.slabs() {
                let recorded = match entry {
                    Ok(r) => r,
                    Err(e) => {
                        tracing::warn!("learner {}: stopped reading {} at damaged data: {e}", self.id, path.display());
                        break;
                    }
                };
                if self.ingest.offer(&recorded.slab, Source::Recorded { newest }) == Offered::Held {
                    warm.slabs += 1;
                    warm.transitions += u64::from(recorded.slab.header.steps);
                    self.ingest.admit_overflow(&mut self.ddpg)?;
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
        if let Some(pid) = shared::worker_link::live_node_named(iox, &name)? {
            // The user's --learner-id: bad input (exit 2), not a runtime failure.
            return Err(shared::cli::bad_input(format!("learner id {learner_id} is taken in run {} (process {pid}); pick another --learner-id", run.hex())));
        }
        let node = transport::create_node(iox, &name)?;
        let ep = Endpoint::new(node, cfg.transport.clone());
        // Subscribe before the first heartbeat announces us, so nothing addressed
        // to us can precede our subscribers.
        let slabs = ep.subscriber::<TrajectorySlab>()?;
        let jobs = ep.subscriber::<LearnJob>()?;
        let results = ep.publisher::<LearnResult>()?;
        let wake_me = ep.listener(Wake::Learners)?;
        let ddpg = Ddpg::with_seeds(cfg.ddpg.clone(), device, learner_seed(cfg.run.seed, learner_id), replay_seed(cfg.run.seed))?;
        let link = WorkerLink::new(ep, run.0, Role::Learner, learner_id)?;
        let wire = Wire { link, slabs, jobs, results, wake_me };
        Ok(Learner {
            id: learner_id,
            run_id: run.0,
            run_seed: cfg.run.seed,
            max_steps: u32::try_from(cfg.ddpg.steps_per_improvement).unwrap_or(u32::MAX),
            ddpg,
            ingest: SlabIngest::new(run.0, learner_id),
            wire,
            queue: VecDeque::new(),
            recent: RecentIds::default(),
            duplicate_jobs: 0,
            bad_jobs: Refusals::default(),
            diverged_jobs: 0,
            jobs_without_data: 0,
            snapshots: None,
            run_dir: None,
            restored_from: None,
            warm: WarmUp::default(),
            told_unseen: false,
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

    /// Takes every slab that has arrived and puts every episode held into the
    /// replay (no job waits for them); returns the number of slabs held.
    pub fn drain_slabs(&mut self) -> anyhow::Result<usize> {
        let held = self.ingest.receive(&self.wire.slabs)?;
        self.ingest.enter_all(&mut self.ddpg)?;
        Ok(held)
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
            unseen_slabs: self.ingest.unseen(),
            bad_slabs: self.ingest.refused(),
            duplicate_slabs: self.ingest.duplicates(),
            missing_episodes: self.ingest.missing(),
            early_episodes: self.ingest.early(),
            transitions: self.ddpg.replay().seen(),
            replay: self.ddpg.replay().len(),
            jobs_received: beat.jobs_received,
            jobs_done: beat.jobs_done,
            duplicate_jobs: self.duplicate_jobs,
            bad_jobs: self.bad_jobs.count(),
            diverged_jobs: self.diverged_jobs,
            jobs_without_data: self.jobs_without_data,
            already_recorded: self.ingest.already_recorded(),
            replayed_slabs: self.ingest.replayed(),
            state_from_job: self.restored_from,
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
            self.ingest.receive(&self.wire.slabs)?;
            self.ingest.admit_overflow(&mut self.ddpg)?;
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

    /// Queues the jobs addressed to this learner that pass their check, each job id once.
    fn drain_jobs(&mut self) -> anyhow::Result<()> {
        let me = format!("learner {}", self.id);
        while let Some(sample) = self.wire.jobs.receive().map_err(|e| anyhow::anyhow!("receive learn jobs: {e:?}"))? {
            let job = sample.payload();
            if job.learner_id != self.id || job.run_id != self.run_id {
                continue;
            }
            self.wire.link.beat.jobs_received += 1;
            if let Err(why) = validate::learn_job(job, self.max_steps).and_then(|()| self.ingest.check_through(job.replay_through_job)) {
                self.bad_jobs.refuse(&me, "learn job", (Role::Evolver, 0), &why);
                continue;
            }
            if !self.recent.insert(job.job_id) {
                self.duplicate_jobs += 1;
                continue;
            }
            self.queue.push_back(Box::new(*job));
        }
        Ok(())
    }

    /// Brings the replay to exactly the run's episodes of job ids below the job's
    /// `replay_through_job`, waiting a while for those not arrived. False when a
    /// signal came meanwhile.
    fn replay_for(&mut self, job: &LearnJob) -> anyhow::Result<bool> {
        let through = job.replay_through_job;
        let deadline = Instant::now() + MISSING_EPISODE_WAIT;
        let heartbeat = self.wire.link.ep.cfg.heartbeat();
        loop {
            self.ingest.receive(&self.wire.slabs)?;
            if self.ingest.ready(through) {
                break;
            }
            if self.wire.link.signalled() {
                return Ok(false);
            }
            let now = Instant::now();
            if now >= deadline {
                if self.catch_up(job, through)? {
                    break;
                }
                if self.wire.link.signalled() {
                    return Ok(false);
                }
                tracing::warn!(
                    "learner {}: job {} goes on without {} episode(s) of job ids below {through} that neither arrived within {MISSING_EPISODE_WAIT:?} nor reached the recording within {CATCH_UP_WAIT:?} (counted in missing_episodes)",
                    self.id,
                    job.job_id,
                    self.ingest.missing_below(through)
                );
                break;
            }
            self.heartbeat_if_due()?;
            wait_for_wake(&self.wire.wake_me, (deadline - now).min(heartbeat));
        }
        if through < self.ingest.next_job() {
            tracing::warn!(
                "learner {}: job {} asks for the replay through job {through}, which already holds episodes through job {}: it trains on what it holds",
                self.id,
                job.job_id,
                self.ingest.next_job()
            );
        }
        self.ingest.enter(&mut self.ddpg, through)?;
        self.tell_unseen();
        Ok(true)
    }

    /// Reads the episodes a job still waits for from the run's newest recording, again
    /// every [`CATCH_UP_EVERY`] for up to [`CATCH_UP_WAIT`] (the recorder writes them
    /// within a chunk age), taking live slabs and heartbeating meanwhile. True once
    /// none is missing.
    fn catch_up(&mut self, job: &LearnJob, through: u64) -> anyhow::Result<bool> {
        let Some(newest) = self.run_dir.as_deref().map(recording::run_recordings).transpose()?.and_then(|paths| paths.last().cloned()) else {
            return Ok(false);
        };
        let missing = self.ingest.missing_below(through);
        tracing::info!("learner {}: job {} waits for {missing} episode(s) below job {through} that live slabs did not bring; reading them from {}", self.id, job.job_id, newest.display());
        let until = Instant::now() + CATCH_UP_WAIT;
        loop {
            if let Ok(recording) = Recording::open(&newest) {
                for entry in recording.slabs() {
                    let Ok(recorded) = entry else { break };
                    let h = &recorded.slab.header;
                    // Replayed slabs follow their own rule; the rest only where missing.
                    if JobKind::from_u32(h.job_kind) == Some(JobKind::Replayed) || !self.ingest.wants(h.job_id, through) {
                        continue;
                    }
                    self.ingest.offer(&recorded.slab, Source::Recorded { newest: false });
                }
            }
            self.ingest.receive(&self.wire.slabs)?;
            if self.ingest.ready(through) {
                tracing::info!("learner {}: job {} found the {missing} episode(s) it waited for", self.id, job.job_id);
                return Ok(true);
            }
            if self.wire.link.signalled() || Instant::now() >= until {
                return Ok(false);
            }
            let pause = Instant::now() + CATCH_UP_EVERY;
            while Instant::now() < pause {
                self.heartbeat_if_due()?;
                wait_for_wake(&self.wire.wake_me, self.wire.link.ep.cfg.heartbeat());
                self.ingest.receive(&self.wire.slabs)?;
            }
        }
    }

    /// Once, for a learner that came to a run already going (by its first job, when
    /// every live sim has been heard): the slabs it could not have seen.
    fn tell_unseen(&mut self) {
        if self.told_unseen {
            return;
        }
        self.told_unseen = true;
        let unseen = self.ingest.unseen();
        if self.warm.slabs > 0 || unseen > 0 {
            tracing::warn!("learner {}: {unseen} slab(s) of the run were published before it subscribed and are not in the recording (unseen_slabs)", self.id);
        }
    }

    /// Improves the job's policy and publishes the result. False when a signal
    /// cut the job short (the evolver re-issues it once we have left).
    fn run_job(&mut self, job: &LearnJob) -> anyhow::Result<bool> {
        let start = Instant::now();
        if let Some(snapshots) = &mut self.snapshots {
            if let Some(j) = snapshots.before_job(&mut self.ddpg, job.job_id)? {
                tracing::info!("learner {}: continues with the critic and Adam state it had before learn job {j} (job {} of generation {} in hand)", self.id, job.job_id, job.generation);
                self.restored_from = Some(j);
            }
        }
        if !self.replay_for(job)? {
            return Ok(false);
        }
        let replay_size = self.ddpg.replay().len() as u64;
        // None: the policy goes back unchanged.
        let (improved, stats) = if replay_size == 0 {
            // DDPG cannot sample from nothing; the evolver still gets an answer,
            // with NaN losses and replay_size 0 saying no update ran.
            self.jobs_without_data += 1;
            tracing::warn!("learner {}: job {} arrived before any episode: policy {} returned unchanged", self.id, job.job_id, job.policy_id);
            (None, NO_UPDATE)
        } else {
            let (ingest, wire) = (&mut self.ingest, &mut self.wire);
            let outcome = train_job(&mut self.ddpg, job, self.run_seed, |ddpg| {
                if wire.link.signalled() {
                    return Ok(false);
                }
                // Taken, not added: the replay stays as the job found it.
                ingest.receive(&wire.slabs)?;
                wire.heartbeat_if_due(ddpg.replay().len() + ingest.pending_transitions(), ingest.lost())?;
                Ok(true)
            })
            .with_context(|| format!("learn job {} (policy {})", job.job_id, job.policy_id))?;
            match outcome {
                JobOutcome::Improved(params, stats) => (Some(params), stats),
                JobOutcome::Diverged => {
                    self.diverged_jobs += 1;
                    tracing::warn!(
                        "learner {}: job {} (policy {}) turned a weight non-finite: its updates are undone and the policy goes back unchanged with NaN losses",
                        self.id, job.job_id, job.policy_id
                    );
                    (None, NO_UPDATE)
                }
                JobOutcome::Abandoned => return Ok(false),
            }
        };
        // Saved before the result goes out: the evolver moves on only with a job whose
        // after-state a successor can find.
        if let Some(snapshots) = &mut self.snapshots {
            snapshots.after_job(&self.ddpg, job.job_id)?;
        }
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
            r.updates = u32::try_from(stats.updates).expect("a job's updates are its u32 steps");
            // Read after the updates: train_seconds never exceeds seconds.
            r.seconds = start.elapsed().as_secs_f32();
            r.train_seconds = stats.seconds as f32;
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
        self.ingest.receive(&self.wire.slabs)?;
        self.ingest.enter_all(&mut self.ddpg)?;
        self.tell_unseen();
        self.wire.link.beat.leaving = 1;
        self.heartbeat().context("send leaving heartbeat")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared::config::{DdpgConfig, Preset};

    use shared::policy::Policy;

    /// A valid slab of run 1: `steps` steps whose obs[0][0] is `tag` (to tell
    /// episodes apart in the replay), the rest small seeded noise.
    fn slab(sim: u32, sequence: u64, job_id: u64, kind: JobKind, tag: f32) -> Box<TrajectorySlab> {
        let mut s: Box<TrajectorySlab> = bytemuck::zeroed_box();
        // An episode is its job's, whichever sim ran it.
        let mut rng = ChaCha8Rng::seed_from_u64(job_id);
        s.obs.iter_mut().flatten().for_each(|v| *v = rng.gen_range(-1.0..1.0));
        s.act.iter_mut().flatten().for_each(|v| *v = rng.gen_range(-1.0..1.0));
        s.obs[0][0] = tag;
        s.header.run_id = 1;
        s.header.sim_id = sim;
        s.header.sequence = sequence;
        s.header.job_id = job_id;
        s.header.job_kind = kind as u32;
        s.header.env = 1;
        s.header.steps = 5;
        s
    }

    fn own(sim: u32, sequence: u64, job_id: u64) -> Box<TrajectorySlab> {
        slab(sim, sequence, job_id, JobKind::Population, job_id as f32)
    }

    /// The tags (obs[0][0] of each episode's first transition) in replay order.
    fn replay_tags(ddpg: &Ddpg) -> Vec<f32> {
        ddpg.replay().iter().step_by(5).map(|t| t.obs[0]).collect()
    }

    fn empty_ddpg() -> Ddpg {
        Ddpg::new(DdpgConfig::preset(Preset::Paper), Device::Cpu, 0).unwrap()
    }

    #[test]
    fn sequence_gaps_count_as_losses_per_sim_and_late_joins_and_restarts_do_not() {
        let mut ingest = SlabIngest::new(1, 0);
        // Sim 1 published 0..5 before this learner subscribed.
        for (job, (sim, seq)) in [(0, 0), (1, 5), (0, 1), (0, 4), (1, 6), (1, 8), (0, 5)].into_iter().enumerate() {
            ingest.offer(&own(sim, seq, job as u64), Source::Live);
        }
        // sim 0 skipped 2 and 3, sim 1 skipped 7.
        assert_eq!((ingest.slabs(), ingest.lost()), (7, 3));
        // sim 0 restarted: its numbers begin again at 0.
        ingest.offer(&own(0, 0, 10), Source::Live);
        ingest.offer(&own(0, 1, 11), Source::Live);
        assert_eq!((ingest.slabs(), ingest.lost()), (9, 3));
        ingest.offer(&own(0, 3, 12), Source::Live);
        assert_eq!(ingest.lost(), 4);
        // Nothing recorded: sim 1's first five are unseen, sim 0's none.
        assert_eq!(ingest.unseen(), 5);
    }

    #[test]
    fn the_replay_holds_each_job_id_below_the_job_s_bound_once_in_job_id_order() {
        let mut ddpg = empty_ddpg();
        let mut ingest = SlabIngest::new(1, 0);
        // Two sims finish out of order; a re-issued job's second copy; job 5 (the
        // next generation's) arrives early; job 3 is late.
        for (sim, seq, job) in [(1, 0, 2), (0, 0, 0), (1, 1, 5), (0, 1, 1), (1, 2, 2), (0, 2, 4)] {
            ingest.offer(&own(sim, seq, job), Source::Live);
        }
        assert!(!ingest.ready(5));
        assert_eq!(ingest.missing_below(5), 1);
        assert!(ingest.ready(3));
        ingest.enter(&mut ddpg, 3).unwrap();
        assert_eq!(replay_tags(&ddpg), [0.0, 1.0, 2.0]);
        // The late one comes; a copy of job 1 after it entered is dropped.
        assert_eq!(ingest.offer(&own(0, 3, 3), Source::Live), Offered::Held);
        assert_eq!(ingest.offer(&own(1, 3, 1), Source::Live), Offered::Duplicate);
        assert!(ingest.ready(5));
        ingest.enter(&mut ddpg, 5).unwrap();
        assert_eq!(replay_tags(&ddpg), [0.0, 1.0, 2.0, 3.0, 4.0]);
        // Job 5 waited for a later job; job 6 never comes and is counted missing.
        assert_eq!(ingest.pending_transitions(), 5);
        ingest.enter(&mut ddpg, 7).unwrap();
        assert_eq!(replay_tags(&ddpg), [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!((ingest.missing(), ingest.duplicates(), ingest.slabs()), (1, 2, 8));
        // Missing for good: job 6 arriving now is a copy of one given up on.
        assert_eq!(ingest.offer(&own(0, 4, 6), Source::Live), Offered::Duplicate);
        assert_eq!(ingest.next_job(), 7);
    }

    #[test]
    fn a_warm_up_and_live_copies_rebuild_the_same_replay_as_live_slabs_alone() {
        let arrivals = [(0, 0, 1), (0, 1, 0), (0, 2, 2), (0, 3, 3)];
        // Uninterrupted: every slab live.
        let mut live_only = empty_ddpg();
        let mut a = SlabIngest::new(1, 0);
        for (sim, seq, job) in arrivals {
            a.offer(&own(sim, seq, job), Source::Live);
        }
        a.enter(&mut live_only, 4).unwrap();
        // Resumed: jobs 0..3 in the recording (job 2 twice: a re-run generation in a
        // later recording), then the live re-run of jobs 2 and 3.
        let mut resumed = empty_ddpg();
        let mut b = SlabIngest::new(1, 0);
        for (sim, seq, job) in arrivals[..3].iter().copied() {
            b.offer(&own(sim, seq, job), Source::Recorded { newest: false });
        }
        assert_eq!(b.offer(&own(0, 0, 2), Source::Recorded { newest: true }), Offered::Duplicate);
        assert_eq!(b.offer(&own(3, 0, 2), Source::Live), Offered::Duplicate);
        assert_eq!(b.offer(&own(3, 1, 3), Source::Live), Offered::Held);
        b.enter(&mut resumed, 4).unwrap();
        assert!(live_only.replay().iter().eq(resumed.replay().iter()));
        assert_eq!(b.duplicates(), 2);
        // The newest recording held sim 0's sequence 0; a live copy of it says so.
        assert_eq!(b.offer(&own(0, 0, 2), Source::Live), Offered::Duplicate);
        assert_eq!(b.already_recorded(), 1);
    }

    #[test]
    fn bad_slabs_are_counted_and_refused_and_never_end_the_learner() {
        let mut ddpg = empty_ddpg();
        let mut ingest = SlabIngest::new(1, 0);
        let mut nan = own(0, 0, 0);
        nan.obs[2][7] = f32::NAN;
        let mut long = own(0, 1, 1);
        long.header.steps = 501;
        let mut wild = own(0, 2, 2);
        wild.act[0][0] = 1e9;
        for s in [&nan, &long, &wild] {
            assert_eq!(ingest.offer(s, Source::Live), Offered::Refused);
        }
        assert_eq!(ingest.offer(&nan, Source::Recorded { newest: true }), Offered::Refused);
        // Another run's and benchmark slabs are not refused, only not ours.
        let mut other = own(0, 3, 3);
        other.header.run_id = 2;
        other.obs[0][0] = f32::NAN;
        assert_eq!(ingest.offer(&other, Source::Live), Offered::NotOurs);
        assert_eq!(ingest.offer(&slab(0, 3, 3, JobKind::Bench, 0.0), Source::Live), Offered::NotOurs);
        assert_eq!(ingest.refused(), 4);
        ingest.enter_all(&mut ddpg).unwrap();
        assert!(ddpg.replay().is_empty());
        // A good copy of a refused job id is still taken.
        assert_eq!(ingest.offer(&own(1, 0, 0), Source::Live), Offered::Held);
    }

    #[test]
    fn replayed_slabs_enter_before_the_next_job_once_each() {
        let mut ddpg = empty_ddpg();
        let mut ingest = SlabIngest::new(1, 0);
        let stream = REPLAY_STREAM_BASE | 7;
        // Another run's job ids: no rule but (stream, sequence) once.
        assert_eq!(ingest.offer(&slab(stream, 0, 900, JobKind::Replayed, 90.0), Source::Recorded { newest: true }), Offered::Held);
        assert_eq!(ingest.offer(&slab(stream, 0, 900, JobKind::Replayed, 90.0), Source::Live), Offered::Duplicate);
        assert_eq!(ingest.offer(&slab(stream, 1, 3, JobKind::Replayed, 91.0), Source::Live), Offered::Held);
        ingest.offer(&own(0, 0, 0), Source::Live);
        ingest.enter(&mut ddpg, 1).unwrap();
        assert_eq!(replay_tags(&ddpg), [0.0, 90.0, 91.0]);
        assert_eq!((ingest.replayed(), ingest.duplicates(), ingest.next_job()), (2, 1, 1));
    }

    #[test]
    fn too_many_waiting_episodes_enter_early_lowest_first_and_bounds_are_checked() {
        let mut ddpg = empty_ddpg();
        let mut ingest = SlabIngest::new(1, 0);
        // Job 0 lost; more than the limit wait.
        for job in 1..=MAX_PENDING_EPISODES as u64 + 2 {
            ingest.offer(&own(0, job, job), Source::Live);
        }
        ingest.admit_overflow(&mut ddpg).unwrap();
        assert_eq!(replay_tags(&ddpg), [1.0, 2.0]);
        assert_eq!((ingest.early(), ingest.missing(), ingest.next_job()), (2, 1, 3));
        // A job's bound far beyond every job id seen is refused.
        let newest = MAX_PENDING_EPISODES as u64 + 2;
        assert!(ingest.check_through(newest + 1 + MAX_REPLAY_LEAD).is_ok());
        assert!(ingest.check_through(newest + 2 + MAX_REPLAY_LEAD).unwrap_err().0.contains("replay through job"));
        assert!(SlabIngest::new(1, 0).check_through(1 << 40).is_ok(), "nothing seen, nothing to judge by");
    }

    /// A learner whose replay holds four seeded episodes, pushed in one order.
    fn job_ready_ddpg(preset: Preset, critic_seed: u64) -> Ddpg {
        tch::set_num_threads(1);
        let config = DdpgConfig { batch_size: 32, ..DdpgConfig::preset(preset) };
        let mut ddpg = Ddpg::with_seeds(config, Device::Cpu, critic_seed, replay_seed(1)).unwrap();
        let mut ingest = SlabIngest::new(1, 0);
        for job in [2, 0, 3, 1] {
            ingest.offer(&own(0, job, job), Source::Live);
        }
        ingest.enter(&mut ddpg, 4).unwrap();
        ddpg
    }

    fn learn_job(job_id: u64, steps: u32) -> Box<LearnJob> {
        let mut job: Box<LearnJob> = bytemuck::zeroed_box();
        job.run_id = 1;
        job.job_id = job_id;
        job.goal = [2.0, -1.0];
        job.steps = steps;
        job.replay_through_job = 4;
        job.params.copy_from_slice(&Policy::random(&mut ChaCha8Rng::seed_from_u64(job_id)).params().iter().map(|p| p * 0.1).collect::<Vec<_>>());
        job
    }

    fn improved(outcome: JobOutcome) -> Vec<f32> {
        match outcome {
            JobOutcome::Improved(params, _) => params,
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn the_same_job_on_two_learners_of_one_state_gives_identical_weights() {
        for preset in [Preset::Paper, Preset::AuthorsCode] {
            // Different critic inits and histories, then one state.
            let mut a = job_ready_ddpg(preset, 1);
            let mut b = job_ready_ddpg(preset, 2);
            improved(train_job(&mut a, &learn_job(1, 15), 1, |_| Ok(true)).unwrap());
            b.restore(&a.state().unwrap()).unwrap();
            let job = learn_job(2, 25);
            let wa = improved(train_job(&mut a, &job, 1, |_| Ok(true)).unwrap());
            let wb = improved(train_job(&mut b, &job, 1, |_| Ok(true)).unwrap());
            assert!(wa.iter().zip(&wb).all(|(x, y)| x.to_bits() == y.to_bits()), "{preset}: weights differ");
            assert_eq!(a.state().unwrap(), b.state().unwrap());
            // Another job id draws other batches.
            b.restore(&a.state().unwrap()).unwrap();
            a.restore(&b.state().unwrap()).unwrap();
            let other = LearnJob { job_id: 3, ..*job };
            assert_ne!(improved(train_job(&mut a, &job, 1, |_| Ok(true)).unwrap()), improved(train_job(&mut b, &other, 1, |_| Ok(true)).unwrap()));
        }
    }

    /// A learner killed mid-job: the evolver re-issues the job to a second learner
    /// that continued from the first one's snapshot; its answer is what the first
    /// would have given.
    #[test]
    fn a_killed_learner_s_job_reissued_to_a_learner_restored_from_its_snapshot_gives_the_same_result() {
        let dir = tempfile::tempdir().unwrap();
        let job = learn_job(5, 3 * UPDATES_PER_CHUNK as u32);
        let mut first = job_ready_ddpg(Preset::AuthorsCode, 1);
        improved(train_job(&mut first, &learn_job(4, 12), 1, |_| Ok(true)).unwrap());
        Snapshots::new(dir.path(), 0, 3).before_job(&mut first, 5).unwrap();
        // What it would have answered, from a twin.
        let mut twin = job_ready_ddpg(Preset::AuthorsCode, 9);
        twin.restore(&first.state().unwrap()).unwrap();
        let expected = improved(train_job(&mut twin, &job, 1, |_| Ok(true)).unwrap());
        // Killed after its first chunk (its process is gone with what it did).
        let mut chunks = 0;
        assert_eq!(train_job(&mut first, &job, 1, |_| { chunks += 1; Ok(false) }).unwrap(), JobOutcome::Abandoned);
        assert_eq!(chunks, 1);
        drop(first);
        // A second learner, same id, other critic init: restores at its first job.
        let mut second = job_ready_ddpg(Preset::AuthorsCode, 2);
        assert_eq!(Snapshots::new(dir.path(), 0, 3).before_job(&mut second, 5).unwrap(), Some(5));
        let got = improved(train_job(&mut second, &job, 1, |_| Ok(true)).unwrap());
        assert!(got.iter().zip(&expected).all(|(x, y)| x.to_bits() == y.to_bits()), "the re-issued job's result differs");
    }

    #[test]
    fn an_abandoned_or_non_finite_job_leaves_the_state_as_it_was() {
        let mut ddpg = job_ready_ddpg(Preset::Paper, 1);
        let before = ddpg.state().unwrap();
        let job = learn_job(1, 3 * UPDATES_PER_CHUNK as u32);
        assert_eq!(train_job(&mut ddpg, &job, 1, |_| Ok(false)).unwrap(), JobOutcome::Abandoned);
        assert_eq!(ddpg.state().unwrap(), before);
        // Finite but enormous states: Q and its losses overflow, the weights go NaN.
        let mut ingest = SlabIngest::new(1, 0);
        let mut huge = own(0, 9, 4);
        huge.obs.iter_mut().flatten().for_each(|v| *v = 3.0e38);
        assert_eq!(ingest.offer(&huge, Source::Live), Offered::Held);
        let mut blown = Ddpg::with_seeds(DdpgConfig::preset(Preset::Paper), Device::Cpu, 1, 1).unwrap();
        ingest.enter(&mut blown, 5).unwrap();
        let before = blown.state().unwrap();
        assert_eq!(train_job(&mut blown, &job, 1, |_| Ok(true)).unwrap(), JobOutcome::Diverged);
        assert_eq!(blown.state().unwrap(), before);
        assert!(blown.is_finite());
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
    fn seeds_differ_per_learner_job_and_run() {
        assert_eq!(learner_seed(1, 0), learner_seed(1, 0));
        assert_ne!(learner_seed(1, 0), learner_seed(1, 1));
        assert_ne!(learner_seed(1, 0), learner_seed(2, 0));
        assert_eq!(job_seed(1, 7), job_seed(1, 7));
        assert_ne!(job_seed(1, 7), job_seed(1, 8));
        assert_ne!(job_seed(1, 7), job_seed(2, 7));
        assert_ne!(replay_seed(1), replay_seed(2));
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
