//! Which worker runs which job: the bookkeeping of a batch of jobs over a changing
//! set of workers, with credits (jobs in flight per worker), deadlines and
//! exactly-once completion. Pure logic: the transport lives in `pool.rs`.

use std::collections::{BTreeMap, BTreeSet, HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Jobs are indices 0..n of a batch.
pub type JobIndex = usize;
pub type WorkerId = u32;

#[derive(Debug)]
struct InFlight {
    since: Instant,
}

#[derive(Debug, Default, Clone, Copy, PartialEq, Eq)]
pub struct DispatchStats {
    /// Jobs sent again after a deadline or a worker's death.
    pub reissued: u64,
    /// Results for jobs already complete, dropped.
    pub duplicates: u64,
    /// Results for jobs that are not part of this batch, dropped.
    pub strays: u64,
}

#[derive(Debug)]
pub struct Dispatcher {
    credits: usize,
    deadline: Duration,
    pending: VecDeque<JobIndex>,
    /// Jobs whose input is not there yet (an improved policy still with its
    /// learner): out of line until [`Dispatcher::release`].
    waiting: BTreeSet<JobIndex>,
    in_flight: HashMap<JobIndex, InFlight>,
    done: Vec<bool>,
    remaining: usize,
    /// Per worker, the jobs it holds and has not reported.
    outstanding: BTreeMap<WorkerId, BTreeSet<JobIndex>>,
    pub stats: DispatchStats,
    started: Instant,
    last_report: Instant,
}

impl Dispatcher {
    pub fn new(jobs: usize, credits: usize, deadline: Duration) -> Dispatcher {
        Dispatcher {
            credits,
            deadline,
            pending: (0..jobs).collect(),
            waiting: BTreeSet::new(),
            in_flight: HashMap::new(),
            done: vec![false; jobs],
            remaining: jobs,
            outstanding: BTreeMap::new(),
            stats: DispatchStats::default(),
            started: Instant::now(),
            last_report: Instant::now(),
        }
    }

    /// A batch whose jobs cannot be sent until [`Dispatcher::release`]d: what each
    /// runs is not known yet (an improved policy still with its learner).
    pub fn holding(jobs: usize, credits: usize, deadline: Duration) -> Dispatcher {
        let mut d = Dispatcher::new(jobs, credits, deadline);
        d.waiting = std::mem::take(&mut d.pending).into_iter().collect();
        d
    }

    /// Jobs in the batch.
    pub fn jobs(&self) -> usize {
        self.done.len()
    }

    /// Jobs waiting in line for a worker with a free credit.
    pub fn unsent(&self) -> usize {
        self.pending.len()
    }

    /// Each worker and how many unfinished jobs it holds.
    pub fn held(&self) -> impl Iterator<Item = (WorkerId, usize)> + '_ {
        self.outstanding.iter().map(|(&w, held)| (w, held.len()))
    }

    /// The evolver did not run for `by` (stopped, suspended): the jobs in flight
    /// had no chance to be heard of meanwhile, so their deadlines move on by as much.
    pub fn postpone(&mut self, by: Duration) {
        self.in_flight.values_mut().for_each(|f| f.since += by);
    }

    /// How long the batch has gone on, once every `every`: when it is time to say so.
    pub fn report_due(&mut self, now: Instant, every: Duration) -> Option<Duration> {
        if now.saturating_duration_since(self.last_report) < every {
            return None;
        }
        self.last_report = now;
        Some(now.saturating_duration_since(self.started))
    }

    pub fn is_done(&self) -> bool {
        self.remaining == 0
    }

    /// Jobs sent and not yet complete.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    pub fn remaining(&self) -> usize {
        self.remaining
    }

    pub fn workers(&self) -> impl Iterator<Item = WorkerId> + '_ {
        self.outstanding.keys().copied()
    }

    /// A worker that can take jobs.
    pub fn add_worker(&mut self, worker: WorkerId) {
        self.outstanding.entry(worker).or_default();
    }

    /// A worker died or left: what it held and did not finish goes first in line.
    pub fn remove_worker(&mut self, worker: WorkerId) {
        let Some(held) = self.outstanding.remove(&worker) else { return };
        for job in held.into_iter().rev() {
            if !self.done[job] && !self.pending.contains(&job) && !self.held_elsewhere(job) {
                self.pending.push_front(job);
                self.stats.reissued += 1;
            }
        }
    }

    fn held_elsewhere(&self, job: JobIndex) -> bool {
        self.outstanding.values().any(|held| held.contains(&job))
    }

    /// Jobs to send now: each worker is topped up to its credits, lowest id first.
    pub fn assign(&mut self, now: Instant) -> Vec<(WorkerId, JobIndex)> {
        let mut out = Vec::new();
        for (&worker, held) in self.outstanding.iter_mut() {
            while held.len() < self.credits {
                let Some(job) = self.pending.pop_front() else { return out };
                held.insert(job);
                self.in_flight.insert(job, InFlight { since: now });
                out.push((worker, job));
            }
        }
        out
    }

    /// A held job's input is there: it joins the line, behind the jobs already in it.
    pub fn release(&mut self, job: JobIndex) {
        if self.waiting.remove(&job) {
            self.pending.push_back(job);
        }
    }

    /// Jobs held, waiting for their input.
    pub fn held_back(&self) -> usize {
        self.waiting.len()
    }

    /// Jobs in flight past their deadline go back in line (the late result, if it
    /// ever comes, is still accepted if it is the first).
    pub fn expire(&mut self, now: Instant) {
        let late: Vec<JobIndex> = self
            .in_flight
            .iter()
            .filter(|(job, f)| !self.done[**job] && now.duration_since(f.since) > self.deadline)
            .map(|(job, _)| *job)
            .collect();
        for job in late {
            self.in_flight.remove(&job);
            if !self.pending.contains(&job) {
                self.pending.push_front(job);
                self.stats.reissued += 1;
            }
        }
    }

    /// A worker reports a job finished. True the first time a job completes;
    /// later reports of the same job are duplicates.
    pub fn complete(&mut self, worker: WorkerId, job: JobIndex) -> bool {
        if let Some(held) = self.outstanding.get_mut(&worker) {
            held.remove(&job);
        }
        if job >= self.done.len() {
            self.stats.strays += 1;
            return false;
        }
        if self.done[job] {
            self.stats.duplicates += 1;
            return false;
        }
        self.done[job] = true;
        self.remaining -= 1;
        self.in_flight.remove(&job);
        self.pending.retain(|j| *j != job);
        true
    }

    /// A job that needs no worker (it is known to be invalid, or held and never
    /// to get its input): done now.
    pub fn complete_unsent(&mut self, job: JobIndex) {
        if !self.done[job] {
            self.done[job] = true;
            self.remaining -= 1;
            self.pending.retain(|j| *j != job);
            self.waiting.remove(&job);
        }
    }

    /// Whether `job` is done (by a worker or without one).
    pub fn is_complete(&self, job: JobIndex) -> bool {
        self.done[job]
    }

    /// Whether `worker` holds `job` (was sent it and has not reported it).
    pub fn holds(&self, worker: WorkerId, job: JobIndex) -> bool {
        self.outstanding.get(&worker).is_some_and(|held| held.contains(&job))
    }

    /// Time until the earliest deadline of a job in flight.
    pub fn next_deadline(&self, now: Instant) -> Option<Duration> {
        self.in_flight.values().map(|f| (f.since + self.deadline).saturating_duration_since(now)).min()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tops_up_workers_to_their_credits() {
        let mut d = Dispatcher::new(5, 2, Duration::from_secs(10));
        d.add_worker(7);
        d.add_worker(3);
        let now = Instant::now();
        assert_eq!(d.assign(now), vec![(3, 0), (3, 1), (7, 2), (7, 3)]);
        assert!(d.assign(now).is_empty());
        assert!(d.complete(3, 0));
        assert_eq!(d.assign(now), vec![(3, 4)]);
    }

    #[test]
    fn each_job_completes_once() {
        let mut d = Dispatcher::new(2, 1, Duration::from_secs(10));
        d.add_worker(1);
        d.assign(Instant::now());
        assert!(d.complete(1, 0));
        assert!(!d.complete(1, 0));
        assert!(!d.complete(2, 9));
        assert_eq!(d.stats, DispatchStats { reissued: 0, duplicates: 1, strays: 1 });
        assert_eq!(d.remaining(), 1);
    }

    #[test]
    fn dead_worker_jobs_go_first_to_others() {
        let mut d = Dispatcher::new(4, 2, Duration::from_secs(10));
        d.add_worker(1);
        let now = Instant::now();
        assert_eq!(d.assign(now), vec![(1, 0), (1, 1)]);
        d.remove_worker(1);
        d.add_worker(2);
        assert_eq!(d.assign(now), vec![(2, 0), (2, 1)]);
        assert_eq!(d.stats.reissued, 2);
        // A late result from the dead worker still counts once.
        assert!(d.complete(1, 0));
        assert!(!d.complete(2, 0));
    }

    #[test]
    fn deadlines_reissue_and_late_results_are_deduplicated() {
        let mut d = Dispatcher::new(1, 1, Duration::from_millis(5));
        d.add_worker(1);
        d.add_worker(2);
        let t0 = Instant::now();
        assert_eq!(d.assign(t0), vec![(1, 0)]);
        d.expire(t0 + Duration::from_millis(1));
        assert!(d.assign(t0).is_empty(), "not late yet");
        d.expire(t0 + Duration::from_millis(10));
        // Worker 1 still holds it (credit used), so it goes to worker 2.
        assert_eq!(d.assign(t0 + Duration::from_millis(10)), vec![(2, 0)]);
        assert!(d.complete(2, 0));
        assert!(!d.complete(1, 0));
        assert!(d.is_done());
        assert_eq!(d.stats.reissued, 1);
        assert_eq!(d.stats.duplicates, 1);
    }

    #[test]
    fn jobs_done_without_a_worker_are_never_sent() {
        let mut d = Dispatcher::new(3, 2, Duration::from_secs(1));
        d.complete_unsent(1);
        d.complete_unsent(1);
        d.add_worker(4);
        let now = Instant::now();
        assert_eq!(d.assign(now), vec![(4, 0), (4, 2)]);
        assert!(d.holds(4, 2) && !d.holds(4, 1) && !d.holds(5, 0));
        assert!(d.complete(4, 0) && d.complete(4, 2));
        assert!(d.is_done());
    }

    #[test]
    fn a_restarted_worker_gets_its_unfinished_jobs_again_first() {
        let mut d = Dispatcher::new(5, 2, Duration::from_secs(10));
        d.add_worker(0);
        let now = Instant::now();
        assert_eq!(d.assign(now), vec![(0, 0), (0, 1)]);
        assert!(d.complete(0, 0));
        // The same id, a new process: the old one leaves, the new one joins.
        d.remove_worker(0);
        d.add_worker(0);
        assert_eq!(d.assign(now), vec![(0, 1), (0, 2)]);
        assert_eq!(d.stats.reissued, 1);
    }

    #[test]
    fn a_pause_moves_deadlines_on() {
        let mut d = Dispatcher::new(1, 1, Duration::from_secs(10));
        d.add_worker(1);
        let t0 = Instant::now();
        d.assign(t0);
        d.postpone(Duration::from_secs(15));
        d.expire(t0 + Duration::from_secs(20));
        assert_eq!(d.stats.reissued, 0, "the 15 s pause does not count against the 10 s deadline");
        d.expire(t0 + Duration::from_secs(26));
        assert_eq!(d.stats.reissued, 1);
    }

    #[test]
    fn waits_are_reported_once_per_interval() {
        let mut d = Dispatcher::new(3, 1, Duration::from_secs(100));
        let every = Duration::from_secs(30);
        let t0 = d.started;
        assert_eq!(d.report_due(t0 + Duration::from_secs(29), every), None);
        assert_eq!(d.report_due(t0 + Duration::from_secs(31), every), Some(Duration::from_secs(31)));
        assert_eq!(d.report_due(t0 + Duration::from_secs(40), every), None);
        assert_eq!(d.report_due(t0 + Duration::from_secs(62), every), Some(Duration::from_secs(62)));
    }

    #[test]
    fn held_jobs_wait_for_their_release_and_join_the_line_behind() {
        let mut d = Dispatcher::holding(4, 4, Duration::from_secs(10));
        d.add_worker(1);
        let now = Instant::now();
        assert!(d.assign(now).is_empty(), "nothing is released yet");
        d.release(0);
        d.release(1);
        assert_eq!(d.assign(now), vec![(1, 0), (1, 1)]);
        assert_eq!((d.unsent(), d.held_back(), d.remaining()), (0, 2, 4));
        d.release(3);
        d.release(3);
        assert_eq!(d.assign(now), vec![(1, 3)], "released once");
        // A held job that will never run is done without a worker.
        d.complete_unsent(2);
        d.release(2);
        assert!(d.assign(now).is_empty());
        assert!(d.is_complete(2) && !d.is_complete(3));
        assert!(d.complete(1, 0) && d.complete(1, 1) && d.complete(1, 3));
        assert!(d.is_done());
        assert_eq!(d.held_back(), 0);
    }

    #[test]
    fn no_workers_no_assignments() {
        let mut d = Dispatcher::new(3, 2, Duration::from_secs(1));
        assert!(d.assign(Instant::now()).is_empty());
        assert!(!d.is_done());
    }
}
