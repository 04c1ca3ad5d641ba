//! The evolver's side of the learners: improvement jobs spread over whichever
//! learners are attached. A learner that dies mid-job never hangs a generation:
//! its job goes to another learner, or, with none left, the job is given up and the
//! generation goes on as NS-GA for that individual.

use std::time::{Duration, Instant};

use shared::messages::{LearnJob, LearnResult, Role};
use shared::policy::PARAM_COUNT;
use shared::run_dir::LearnerDiagnostics;
use shared::services::{send_in_place, Pub, Sub};
use shared::validate::{self, Refusals};

use crate::dispatch::Dispatcher;
use crate::hub::{Hub, PeerChanges};

/// One policy to improve towards a goal.
#[derive(Clone, Copy, Debug)]
pub struct LearnRequest<'a> {
    pub policy_id: u64,
    pub params: &'a [f32],
    pub goal: [f64; 2],
    pub steps: u32,
    /// The learner trains on the run's episodes of jobs below this id.
    pub replay_through_job: u64,
}

/// An improved policy and how its training went (a checked [`LearnResult`]).
#[derive(Clone, Debug, PartialEq)]
pub struct Improved {
    pub params: Vec<f32>,
    pub learner_id: u32,
    /// Means over the job's updates; NaN when `updates` is 0.
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    /// The whole job on the learner's clock, and the part of it in the updates.
    pub seconds: f64,
    pub train_seconds: f64,
    pub updates: u32,
    pub replay_size: u64,
}

impl Improved {
    fn of(r: &LearnResult) -> Improved {
        Improved {
            params: r.params.to_vec(),
            learner_id: r.learner_id,
            critic_loss: f64::from(r.critic_loss),
            actor_loss: f64::from(r.actor_loss),
            mean_q: f64::from(r.mean_q),
            seconds: f64::from(r.seconds),
            train_seconds: f64::from(r.train_seconds),
            updates: r.updates,
            replay_size: r.replay_size,
        }
    }
}

/// A generation's learn jobs summed up for its metrics line (the meaning of each
/// field is on [`LearnerDiagnostics`]): losses and mean Q are means over every update
/// of the jobs, each job's mean weighted by its updates; jobs that ran none (an empty
/// replay, a diverged job) count only in `replay_size`. Nothing back: all null.
pub fn diagnostics<'a>(jobs: impl IntoIterator<Item = &'a Improved>) -> LearnerDiagnostics {
    let jobs: Vec<&Improved> = jobs.into_iter().collect();
    let trained: Vec<&Improved> = jobs.iter().copied().filter(|j| j.updates > 0).collect();
    let updates: u64 = trained.iter().map(|j| u64::from(j.updates)).sum();
    let train_seconds: f64 = trained.iter().map(|j| j.train_seconds).sum();
    let per_update = |value: fn(&Improved) -> f64| {
        (updates > 0).then(|| trained.iter().map(|j| value(j) * f64::from(j.updates)).sum::<f64>() / updates as f64)
    };
    LearnerDiagnostics {
        critic_loss: per_update(|j| j.critic_loss),
        actor_loss: per_update(|j| j.actor_loss),
        mean_q: per_update(|j| j.mean_q),
        replay_size: jobs.iter().map(|j| j.replay_size).max(),
        updates: (!jobs.is_empty()).then_some(updates),
        updates_per_s: (train_seconds > 0.0).then(|| updates as f64 / train_seconds),
    }
}

/// Improvement jobs in flight per learner: one, so that several learners share a
/// generation's k jobs.
const LEARNER_CREDITS: usize = 1;

/// A batch of learn jobs in progress ([`LearnerPool::open_batch`]): job ids
/// `base..base + n`, results by index in the batch.
pub struct LearnBatch {
    generation: u32,
    base: u64,
    dispatch: Dispatcher,
    results: Vec<Option<Improved>>,
    /// Since when no learner has been attached.
    alone_since: Option<Instant>,
    /// No learner for `peer_timeout`: the jobs left are never done.
    given_up: bool,
}

impl LearnBatch {
    /// Every job answered, or the rest given up.
    pub fn is_done(&self) -> bool {
        self.given_up || self.dispatch.is_done()
    }

    /// Job `index`'s outcome once it has one: `Some(Some(_))` improved, `Some(None)`
    /// answered with a refused result or given up, `None` still to come.
    pub fn outcome(&self, index: usize) -> Option<Option<&Improved>> {
        match &self.results[index] {
            Some(improved) => Some(Some(improved)),
            None if self.given_up || self.dispatch.is_complete(index) => Some(None),
            None => None,
        }
    }

    /// Time until the earliest deadline of a job in flight.
    pub fn next_deadline(&self, now: Instant) -> Option<Duration> {
        self.dispatch.next_deadline(now)
    }
}

pub struct LearnerPool {
    jobs: Pub<LearnJob>,
    results: Sub<LearnResult>,
    next_job_id: u64,
    /// Jobs given up because no learner was left to run them.
    pub abandoned: u64,
    pub reissued: u64,
    /// Results refused by their check (non-finite weights, diagnostics that do not
    /// add up): the job is done, unimproved.
    pub bad_results: u64,
    /// The learners' busy seconds: the `seconds` of every result taken (metrics.jsonl's `learner_busy`).
    pub busy_seconds: f64,
    refused: Refusals,
}

impl LearnerPool {
    pub fn new(hub: &Hub) -> anyhow::Result<LearnerPool> {
        Ok(LearnerPool {
            jobs: hub.ep.publisher::<LearnJob>()?,
            results: hub.ep.subscriber::<LearnResult>()?,
            next_job_id: 0,
            abandoned: 0,
            reissued: 0,
            bad_results: 0,
            busy_seconds: 0.0,
            refused: Refusals::default(),
        })
    }

    pub fn set_next_job_id(&mut self, id: u64) {
        self.next_job_id = id;
    }

    pub fn next_job_id(&self) -> u64 {
        self.next_job_id
    }

    /// Improves every request on the attached learners. Results come back in request
    /// order; `None` where no learner was left to do the job for `peer_timeout`.
    pub fn improve(&mut self, hub: &mut Hub, generation: u32, requests: &[LearnRequest]) -> anyhow::Result<Vec<Option<Improved>>> {
        let mut batch = self.open_batch(hub, generation, requests.len());
        while !batch.is_done() {
            let changes = hub.pump()?;
            self.step(hub, &mut batch, &changes, requests)?;
            if batch.is_done() {
                break;
            }
            hub.wait(batch.next_deadline(Instant::now()).unwrap_or(hub.ep.cfg.heartbeat()));
        }
        Ok(self.close_batch(batch))
    }

    /// Starts a batch of `n` learn jobs on the attached learners, with the next `n` job ids.
    pub fn open_batch(&mut self, hub: &Hub, generation: u32, n: usize) -> LearnBatch {
        let base = self.next_job_id;
        self.next_job_id += n as u64;
        let mut dispatch = Dispatcher::new(n, LEARNER_CREDITS, hub.ep.cfg.job_deadline());
        for learner in hub.peers(Role::Learner) {
            dispatch.add_worker(learner.id);
        }
        LearnBatch { generation, base, dispatch, results: vec![None; n], alone_since: None, given_up: false }
    }

    /// One pass of a batch's dispatch loop, after `hub.pump()` gave `changes`: the
    /// learners that came and went, the results that arrived, the give-up with no
    /// learner for `peer_timeout`, the jobs past their deadline, and new jobs for idle
    /// learners. Whoever owns the loop waits for the next wake between passes.
    pub fn step(&mut self, hub: &mut Hub, batch: &mut LearnBatch, changes: &PeerChanges, requests: &[LearnRequest]) -> anyhow::Result<()> {
        changes.apply(Role::Learner, &mut batch.dispatch);
        hub.report_wait(batch.generation, "improvements", Role::Learner, &mut batch.dispatch);
        self.collect(hub.run_id, batch.base, requests, &mut batch.dispatch, &mut batch.results)?;
        if batch.is_done() {
            return Ok(());
        }
        // With no learner attached for a while, the rest falls back to the GA.
        if batch.dispatch.workers().next().is_none() {
            let since = *batch.alone_since.get_or_insert_with(Instant::now);
            if since.elapsed() > hub.ep.cfg.peer_timeout() {
                self.abandoned += batch.dispatch.remaining() as u64;
                batch.given_up = true;
                return Ok(());
            }
        } else {
            batch.alone_since = None;
        }
        let now = Instant::now();
        batch.dispatch.expire(now);
        let sends = batch.dispatch.assign(now);
        for &(learner, index) in &sends {
            self.send_job(hub.run_id, batch.generation, learner, batch.base + index as u64, &requests[index])?;
        }
        if !sends.is_empty() {
            hub.wake_learners();
        }
        Ok(())
    }

    /// Ends a batch: its results in request order, its re-issues counted.
    pub fn close_batch(&mut self, batch: LearnBatch) -> Vec<Option<Improved>> {
        self.reissued += batch.dispatch.stats.reissued;
        batch.results
    }

    fn collect(&mut self, run_id: u64, base: u64, requests: &[LearnRequest], dispatch: &mut Dispatcher, results: &mut [Option<Improved>]) -> anyhow::Result<()> {
        while let Some(sample) = self.results.receive().map_err(|e| anyhow::anyhow!("receive learn results: {e:?}"))? {
            let r = sample.payload();
            if r.run_id != run_id || r.job_id < base || r.job_id >= base + results.len() as u64 {
                continue;
            }
            let index = (r.job_id - base) as usize;
            if let Err(why) = validate::learn_result(r, requests[index].steps) {
                // The learner answered: its job is done, and the policy stays as it was.
                if dispatch.complete(r.learner_id, index) {
                    self.bad_results += 1;
                    self.refused.refuse("evolver", "learn result", (Role::Learner, r.learner_id), &why);
                }
                continue;
            }
            if dispatch.complete(r.learner_id, index) {
                self.busy_seconds += f64::from(r.seconds);
                results[index] = Some(Improved::of(r));
            }
        }
        Ok(())
    }

    fn send_job(&self, run_id: u64, generation: u32, learner: u32, job_id: u64, req: &LearnRequest) -> anyhow::Result<()> {
        anyhow::ensure!(req.params.len() == PARAM_COUNT, "policy {} has {} parameters", req.policy_id, req.params.len());
        send_in_place(&self.jobs, |job: &mut LearnJob| {
            job.run_id = run_id;
            job.job_id = job_id;
            job.policy_id = req.policy_id;
            job.generation = generation;
            job.learner_id = learner;
            job.goal = [req.goal[0] as f32, req.goal[1] as f32];
            job.steps = req.steps;
            job.replay_through_job = req.replay_through_job;
            job.params.copy_from_slice(req.params);
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn job(updates: u32, critic_loss: f64, mean_q: f64, train_seconds: f64, replay_size: u64) -> Improved {
        let nan_if_idle = |v: f64| if updates == 0 { f64::NAN } else { v };
        Improved {
            params: Vec::new(),
            learner_id: 0,
            critic_loss: nan_if_idle(critic_loss),
            actor_loss: nan_if_idle(-mean_q),
            mean_q: nan_if_idle(mean_q),
            seconds: train_seconds + 0.5,
            train_seconds,
            updates,
            replay_size,
        }
    }

    #[test]
    fn diagnostics_are_means_over_every_update_and_skip_jobs_that_ran_none() {
        // 10 updates at loss 1, 30 at loss 3: the mean over the 40 updates is 2.5.
        let jobs = [job(10, 1.0, -2.0, 1.0, 500), job(30, 3.0, -6.0, 3.0, 700), job(0, 99.0, 99.0, 0.0, 900)];
        let d = diagnostics(&jobs);
        assert_eq!(d.critic_loss, Some(2.5));
        assert_eq!(d.mean_q, Some(-5.0));
        assert_eq!(d.actor_loss, Some(5.0));
        assert_eq!(d.updates, Some(40));
        assert_eq!(d.updates_per_s, Some(10.0));
        assert_eq!(d.replay_size, Some(900), "the largest replay a job of the generation had");
    }

    #[test]
    fn diagnostics_of_no_job_or_of_jobs_without_updates_are_null() {
        assert_eq!(diagnostics(&[]), LearnerDiagnostics::default());
        let idle = diagnostics(&[job(0, 0.0, 0.0, 0.0, 0)]);
        assert_eq!((idle.critic_loss, idle.actor_loss, idle.mean_q, idle.updates_per_s), (None, None, None, None));
        assert_eq!((idle.updates, idle.replay_size), (Some(0), Some(0)), "a job came back: it ran nothing, from an empty replay");
    }
}
