//! The evolver's side of the sim pool: evaluates a batch of policies on whatever
//! sims are attached, and returns the results in job order (not arrival order), so
//! that a run does not depend on how many sims it had or which was fastest.

use std::time::{Duration, Instant};

use shared::messages::{EvalJob, Role};
use shared::policy::PARAM_COUNT;
use shared::services::{send_in_place, Pub, Sub};
use shared::sequence::SequenceGaps;
use shared::slab::{JobKind, SlabHeader, TrajectorySlab};
use shared::validate::{self, Refusals};

use crate::dispatch::{DispatchStats, Dispatcher};
use crate::hub::{Hub, PeerChanges};

/// `sim_id` of a result no sim produced (a policy refused before it was sent).
pub const NO_SIM: u32 = u32::MAX;

/// One episode to run.
#[derive(Clone, Copy, Debug)]
pub struct EvalRequest<'a> {
    pub policy_id: u64,
    pub params: &'a [f32],
    pub episode_seed: u64,
    pub kind: JobKind,
}

/// What the evolver keeps of an evaluated episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalResult {
    /// False when the policy had non-finite weights (never sent to a sim) or the
    /// sim's slab failed its check: such an individual gets the lowest novelty and
    /// no archive entry, and is never trained.
    pub valid: bool,
    /// Final torso (x, y).
    pub bc: [f64; 2],
    pub torso_z: f64,
    pub goal_distance: f64,
    pub success: bool,
    pub sim_id: u32,
    pub sim_seconds: f64,
}

impl EvalResult {
    fn from_header(h: &SlabHeader) -> EvalResult {
        EvalResult {
            valid: true,
            bc: [h.final_bc[0] as f64, h.final_bc[1] as f64],
            torso_z: h.final_torso_z as f64,
            goal_distance: h.goal_distance as f64,
            success: h.success != 0,
            sim_id: h.sim_id,
            sim_seconds: h.sim_seconds as f64,
        }
    }

    /// A job that has no usable episode (its BC is the origin, never read).
    fn invalid(sim_id: u32) -> EvalResult {
        EvalResult { valid: false, bc: [0.0; 2], torso_z: 0.0, goal_distance: f64::INFINITY, success: false, sim_id, sim_seconds: 0.0 }
    }
}

/// Counters over the whole run.
#[derive(Clone, Copy, Debug, Default)]
pub struct PoolTotals {
    /// Episodes accepted: each job counted once.
    pub episodes: u64,
    pub env_steps: u64,
    /// The sims' busy seconds: the `sim_seconds` of every slab of this run's
    /// evaluation jobs that passed its check and came from a sim attached when it
    /// was read, taken or a duplicate (metrics.jsonl's `sim_busy`).
    pub busy_seconds: f64,
    /// Slabs lost between the sims and the evolver (sequence gaps).
    pub lost_slabs: u64,
    /// Slabs `replay --republish` published into the run (not results of its jobs).
    pub replayed_slabs: u64,
    /// Slabs of another run (its `run_id`) that reached this run's topic: never
    /// results. Runs side by side have their own namespaces, so any is a leak.
    pub foreign_slabs: u64,
    /// Slabs whose header failed its check (out-of-range fields, non-finite numbers).
    pub bad_slabs: u64,
    /// Policies with non-finite weights, never sent to a sim.
    pub bad_policies: u64,
    pub dispatch: DispatchStats,
}

/// A batch of sim jobs in progress ([`SimPool::open_batch`]): job ids `base..base + n`,
/// results by index in the batch.
pub struct SimBatch {
    generation: u32,
    base: u64,
    dispatch: Dispatcher,
    results: Vec<Option<EvalResult>>,
}

impl SimBatch {
    /// The job id of index 0: episode seeds follow from it.
    pub fn first_job(&self) -> u64 {
        self.base
    }

    pub fn is_done(&self) -> bool {
        self.dispatch.is_done()
    }

    /// Whether the sims have nothing of this batch to do: every job is done or held.
    pub fn sims_idle(&self) -> bool {
        self.dispatch.in_flight() == 0 && self.dispatch.unsent() == 0
    }

    /// Time until the earliest deadline of a job in flight.
    pub fn next_deadline(&self, now: Instant) -> Option<Duration> {
        self.dispatch.next_deadline(now)
    }
}

pub struct SimPool {
    jobs: Pub<EvalJob>,
    slabs: Sub<TrajectorySlab>,
    env_code: u32,
    next_job_id: u64,
    /// Per sim: the evolver is there from the start, so every gap is a loss.
    gaps: SequenceGaps<u32>,
    refused: Refusals,
    pub totals: PoolTotals,
}

impl SimPool {
    pub fn new(hub: &Hub, env_code: u32) -> anyhow::Result<SimPool> {
        Ok(SimPool {
            jobs: hub.ep.publisher::<EvalJob>()?,
            slabs: hub.ep.subscriber::<TrajectorySlab>()?,
            env_code,
            next_job_id: 0,
            gaps: SequenceGaps::default(),
            refused: Refusals::default(),
            totals: PoolTotals::default(),
        })
    }

    /// Job ids and counters continue across batches; a resumed run sets where they stand.
    pub fn resume(&mut self, next_job_id: u64, episodes: u64, env_steps: u64) {
        self.next_job_id = next_job_id;
        self.totals.episodes = episodes;
        self.totals.env_steps = env_steps;
    }

    pub fn next_job_id(&self) -> u64 {
        self.next_job_id
    }

    /// Runs every request once on the attached sims; blocks until all are done.
    /// Sims may join, die or leave meanwhile: their unfinished jobs go to others.
    pub fn evaluate(&mut self, hub: &mut Hub, generation: u32, requests: &[EvalRequest]) -> anyhow::Result<Vec<EvalResult>> {
        let results = self.run_jobs(hub, generation, requests.len(), |i| requests[i], None)?;
        Ok(results.into_iter().map(|r| r.expect("every job completed")).collect())
    }

    /// Keeps the sims busy with up to `jobs` jobs until `until`, without the barrier a
    /// generation has, then lets the jobs already sent finish; returns their results
    /// (the pipeline benchmark).
    pub fn stream<'a>(&mut self, hub: &mut Hub, jobs: usize, request: impl Fn(usize) -> EvalRequest<'a>, until: Instant) -> anyhow::Result<Vec<EvalResult>> {
        Ok(self.run_jobs(hub, 0, jobs, request, Some(until))?.into_iter().flatten().collect())
    }

    /// The dispatch loop of one batch whose every policy is known: jobs 0..n go to
    /// whichever sims are attached, topped up to their credits; results are accepted
    /// once each, by job id.
    fn run_jobs<'a>(
        &mut self,
        hub: &mut Hub,
        generation: u32,
        n: usize,
        request: impl Fn(usize) -> EvalRequest<'a>,
        until: Option<Instant>,
    ) -> anyhow::Result<Vec<Option<EvalResult>>> {
        let mut batch = self.open_batch(hub, generation, n);
        for index in 0..n {
            self.ready(&mut batch, index, request(index).params);
        }
        while !batch.is_done() {
            let draining = until.is_some_and(|t| Instant::now() >= t);
            if draining && batch.dispatch.in_flight() == 0 {
                break;
            }
            let changes = hub.pump()?;
            self.step(hub, &mut batch, &changes, &request, draining)?;
            if batch.is_done() {
                break;
            }
            hub.wait(batch.next_deadline(Instant::now()).unwrap_or(hub.ep.cfg.heartbeat()));
        }
        Ok(self.close_batch(batch))
    }

    /// Starts a batch of `n` jobs on the attached sims, with the next `n` job ids.
    /// Each job is held until [`SimPool::ready`] says its policy is known.
    pub fn open_batch(&mut self, hub: &Hub, generation: u32, n: usize) -> SimBatch {
        let base = self.next_job_id;
        self.next_job_id += n as u64;
        let cfg = &hub.ep.cfg;
        let mut dispatch = Dispatcher::holding(n, cfg.job_credits, cfg.job_deadline());
        for sim in hub.peers(Role::Sim) {
            dispatch.add_worker(sim.id);
        }
        SimBatch { generation, base, dispatch, results: vec![None; n] }
    }

    /// Job `index`'s policy is known: it joins the line, or, when the policy is not
    /// finite, it is never evaluated: the job is done, invalid.
    pub fn ready(&mut self, batch: &mut SimBatch, index: usize, params: &[f32]) {
        if validate::params(params).is_err() {
            batch.dispatch.complete_unsent(index);
            batch.results[index] = Some(EvalResult::invalid(NO_SIM));
            self.totals.bad_policies += 1;
        } else {
            batch.dispatch.release(index);
        }
    }

    /// Job `index` will never have a policy (its learner never answered): done, with
    /// no episode and no result.
    pub fn drop_job(&mut self, batch: &mut SimBatch, index: usize) {
        batch.dispatch.complete_unsent(index);
    }

    /// One pass of a batch's dispatch loop, after `hub.pump()` gave `changes`: the
    /// sims that came and went, the slabs that arrived, the jobs past their deadline,
    /// and (unless `draining`) new jobs for the sims with a free credit. Whoever owns
    /// the loop waits for the next wake between passes.
    pub fn step<'a>(
        &mut self,
        hub: &mut Hub,
        batch: &mut SimBatch,
        changes: &PeerChanges,
        request: impl Fn(usize) -> EvalRequest<'a>,
        draining: bool,
    ) -> anyhow::Result<()> {
        changes.apply(Role::Sim, &mut batch.dispatch);
        hub.report_wait(batch.generation, "evaluations", Role::Sim, &mut batch.dispatch);
        self.collect(hub.run_id, batch.base, &mut batch.dispatch, &mut batch.results)?;
        if batch.is_done() {
            return Ok(());
        }
        let now = Instant::now();
        batch.dispatch.expire(now);
        let sends = if draining { Vec::new() } else { batch.dispatch.assign(now) };
        for &(sim, index) in &sends {
            self.send_job(hub.run_id, batch.generation, sim, batch.base + index as u64, &request(index))?;
        }
        if !sends.is_empty() {
            hub.wake_sims();
        }
        Ok(())
    }

    /// Ends a batch: its results by job index (`None` for jobs never run), its
    /// dispatch counts added to the run's.
    pub fn close_batch(&mut self, batch: SimBatch) -> Vec<Option<EvalResult>> {
        let stats = batch.dispatch.stats;
        self.totals.dispatch.reissued += stats.reissued;
        self.totals.dispatch.duplicates += stats.duplicates;
        self.totals.dispatch.strays += stats.strays;
        batch.results
    }

    /// Reads the slabs that arrived (headers only, in shared memory).
    fn collect(&mut self, run_id: u64, base: u64, dispatch: &mut Dispatcher, results: &mut [Option<EvalResult>]) -> anyhow::Result<()> {
        while let Some(sample) = self.slabs.receive().map_err(|e| anyhow::anyhow!("receive slabs: {e:?}"))? {
            let h = &sample.payload().header;
            if h.run_id != run_id {
                if self.totals.foreign_slabs == 0 {
                    tracing::warn!(
                        "evolver: a slab of run {:08x} (job {}, from sim {}) reached run {run_id:08x}: slabs of another run are counted (foreign_slabs) and ignored",
                        h.run_id, h.job_id, h.sim_id
                    );
                }
                self.totals.foreign_slabs += 1;
                continue;
            }
            if JobKind::from_u32(h.job_kind) == Some(JobKind::Replayed) {
                self.totals.replayed_slabs += 1;
                continue;
            }
            let checked = validate::slab_header(h);
            let attached = dispatch.workers().any(|w| w == h.sim_id);
            if checked.is_ok() && attached {
                self.totals.busy_seconds += f64::from(h.sim_seconds);
            }
            // A bad slab from a sim we know still counts in its sequence; one whose
            // sender is unknown could claim any sequence number.
            if checked.is_ok() || attached {
                self.gaps.see(h.sim_id, h.sequence);
                self.totals.lost_slabs = self.gaps.total();
            }
            if let Err(why) = &checked {
                self.totals.bad_slabs += 1;
                self.refused.refuse("evolver", "slab", (Role::Sim, h.sim_id), why);
            }
            if h.job_id < base || h.job_id >= base + results.len() as u64 {
                if checked.is_ok() {
                    // A late duplicate of an earlier batch's job.
                    dispatch.stats.duplicates += 1;
                }
                continue;
            }
            let index = (h.job_id - base) as usize;
            // The job's sim reporting it with a bad slab: the episode ran and is
            // unusable (a physics blow-up repeats on any sim), so the job is done.
            if checked.is_err() && !dispatch.holds(h.sim_id, index) {
                continue;
            }
            if dispatch.complete(h.sim_id, index) {
                self.totals.episodes += 1;
                if checked.is_ok() {
                    results[index] = Some(EvalResult::from_header(h));
                    self.totals.env_steps += h.steps as u64;
                } else {
                    results[index] = Some(EvalResult::invalid(h.sim_id));
                }
            }
        }
        Ok(())
    }

    fn send_job(&self, run_id: u64, generation: u32, sim: u32, job_id: u64, req: &EvalRequest) -> anyhow::Result<()> {
        anyhow::ensure!(req.params.len() == PARAM_COUNT, "policy {} has {} parameters", req.policy_id, req.params.len());
        send_in_place(&self.jobs, |job: &mut EvalJob| {
            job.run_id = run_id;
            job.job_id = job_id;
            job.policy_id = req.policy_id;
            job.episode_seed = req.episode_seed;
            job.generation = generation;
            job.job_kind = req.kind as u32;
            job.sim_id = sim;
            job.env = self.env_code;
            job.params.copy_from_slice(req.params);
        })
    }
}
