//! The evolver's side of the learners: improvement jobs spread over whichever
//! learners are attached. A learner that dies mid-job never hangs a generation:
//! its job goes to another learner, or, with none left, the job is given up and the
//! generation goes on as NS-GA for that individual.

use std::time::{Duration, Instant};

use shared::messages::{LearnJob, LearnResult, Role};
use shared::policy::PARAM_COUNT;
use shared::services::{send_in_place, Pub, Sub};
use shared::validate::{self, Refusals};

use crate::dispatch::Dispatcher;
use crate::hub::Hub;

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

/// An improved policy and how its training went.
#[derive(Clone, Debug, PartialEq)]
pub struct Improved {
    pub params: Vec<f32>,
    pub learner_id: u32,
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    pub seconds: f64,
    pub replay_size: u64,
}

/// Improvement jobs in flight per learner: one, so that several learners share a
/// generation's k jobs.
const LEARNER_CREDITS: usize = 1;

pub struct LearnerPool {
    jobs: Pub<LearnJob>,
    results: Sub<LearnResult>,
    next_job_id: u64,
    /// Jobs given up because no learner was left to run them.
    pub abandoned: u64,
    pub reissued: u64,
    /// Results refused by their check (non-finite weights): the job is done, unimproved.
    pub bad_results: u64,
    refused: Refusals,
}

impl LearnerPool {
    pub fn new(hub: &Hub) -> anyhow::Result<LearnerPool> {
        Ok(LearnerPool { jobs: hub.ep.publisher::<LearnJob>()?, results: hub.ep.subscriber::<LearnResult>()?, next_job_id: 0, abandoned: 0, reissued: 0, bad_results: 0, refused: Refusals::default() })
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
        let n = requests.len();
        let base = self.next_job_id;
        self.next_job_id += n as u64;
        let cfg = hub.ep.cfg.clone();
        let mut dispatch = Dispatcher::new(n, LEARNER_CREDITS, cfg.job_deadline());
        for learner in hub.peers(Role::Learner) {
            dispatch.add_worker(learner.id);
        }
        let mut results: Vec<Option<Improved>> = vec![None; n];
        let mut alone_since: Option<Instant> = None;
        while !dispatch.is_done() {
            hub.pump()?.apply(Role::Learner, &mut dispatch);
            hub.report_wait(generation, "improvements", Role::Learner, &mut dispatch);
            self.collect(hub.run_id, base, &mut dispatch, &mut results)?;
            if dispatch.is_done() {
                break;
            }
            // With no learner attached for a while, the rest falls back to the GA.
            if dispatch.workers().next().is_none() {
                let since = *alone_since.get_or_insert_with(Instant::now);
                if since.elapsed() > cfg.peer_timeout() {
                    self.abandoned += dispatch.remaining() as u64;
                    break;
                }
            } else {
                alone_since = None;
            }
            let now = Instant::now();
            dispatch.expire(now);
            let sends = dispatch.assign(now);
            for &(learner, index) in &sends {
                self.send_job(hub.run_id, generation, learner, base + index as u64, &requests[index])?;
            }
            if !sends.is_empty() {
                hub.wake_learners();
            }
            hub.wait(dispatch.next_deadline(now).unwrap_or(Duration::from_millis(cfg.heartbeat_ms)));
        }
        self.reissued += dispatch.stats.reissued;
        Ok(results)
    }

    fn collect(&mut self, run_id: u64, base: u64, dispatch: &mut Dispatcher, results: &mut [Option<Improved>]) -> anyhow::Result<()> {
        while let Some(sample) = self.results.receive().map_err(|e| anyhow::anyhow!("receive learn results: {e:?}"))? {
            let r = sample.payload();
            if r.run_id != run_id || r.job_id < base || r.job_id >= base + results.len() as u64 {
                continue;
            }
            let index = (r.job_id - base) as usize;
            if let Err(why) = validate::learn_result(r) {
                // The learner answered: its job is done, and the policy stays as it was.
                if dispatch.complete(r.learner_id, index) {
                    self.bad_results += 1;
                    self.refused.refuse("evolver", "learn result", (Role::Learner, r.learner_id), &why);
                }
                continue;
            }
            if dispatch.complete(r.learner_id, index) {
                results[index] = Some(Improved {
                    params: r.params.to_vec(),
                    learner_id: r.learner_id,
                    critic_loss: r.critic_loss as f64,
                    actor_loss: r.actor_loss as f64,
                    mean_q: r.mean_q as f64,
                    seconds: r.seconds as f64,
                    replay_size: r.replay_size,
                });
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
