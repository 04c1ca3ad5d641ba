//! The search methods behind one seam.
//!
//! A method ([`Method`]) says only what differs: its state at the start of a run,
//! one generation, what of it a checkpoint keeps, and its own metrics. What every
//! method shares is here: evaluation on the sims in job order with seeds fixed by the
//! job's position ([`Generation::evaluate`]), novelty against the archive as it stood
//! before the generation, the archive growing only once a generation is scored,
//! stopping at the goal, checkpoints, interrupts, the metrics line and the progress
//! line ([`Search::run`]).
//!
//! The methods, one file each, read like their pseudocode:
//! - [`ns_ga`]: novelty search with a GA (docs/reference.md#ga);
//! - [`ns_rl`]: NS-GA plus the paper's improvement step (Algorithm 1);
//! - [`ns_rl_overlapped`]: NS-RL with its improvement step beside the next
//!   generation's evaluation (`rl.schedule = "overlapped"`);
//! - [`ns_es`]: novelty search with evolution strategies (Conti et al. 2018);
//! - [`ns_lc`]: NSGA-II over novelty and local competition (Lehman & Stanley 2011).
//!
//! Adding one: its file here, a variant of `shared::config::Algo`, and its arm in
//! [`run`] (ARCHITECTURE.md lists the files).

pub mod bounded_variation;
pub mod es;
pub mod local_competition;
pub mod ns_es;
pub mod ns_ga;
pub mod ns_lc;
pub mod ns_rl;
pub mod ns_rl_overlapped;
pub mod nsga2;

use std::collections::BTreeMap;
use std::time::{Instant, SystemTime};

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::de::DeserializeOwned;
use serde::Serialize;
use shared::config::{Algo, RunConfig, Schedule};
use shared::messages::{Role, RunState};
use shared::policy::Policy;
use shared::run_dir::{GenerationMetrics, Utilisation};
use shared::slab::JobKind;

use crate::checkpoint::{Checkpoint, Individual, LoadedCheckpoint, Progress};
use crate::hub::{Hub, Interrupted};
use crate::learners::{Improved, LearnRequest, LearnerPool};
use crate::novelty::{Archive, ArchiveEntry, Bc, Origin};
use crate::pool::{EvalRequest, EvalResult, SimPool, NO_SIM};
use crate::run_dir::RunLog;

/// A search method: what differs between NS-GA, NS-RL, NS-ES and NS-LC.
pub trait Method: Sized {
    /// What a checkpoint keeps of the method beyond the common state (its
    /// population, meta-population, optimiser moments...), flattened into checkpoint.json.
    type Saved: Serialize + DeserializeOwned;
    /// The method's own fields of a metrics line (shared::run_dir).
    type Metrics: Serialize;

    /// The state at generation 0; draws from the run's RNG.
    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<Self>;
    fn restore(cfg: &RunConfig, saved: Self::Saved) -> anyhow::Result<Self>;
    fn save(&self) -> Self::Saved;
    /// One generation: evaluate through `g`, let BCs join the archive through
    /// [`Generation::join`], say which novelty the generation scored through
    /// [`Generation::scored`]. May return early with [`Interrupted`]; the loop then
    /// checkpoints the state the generation started from.
    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<Self::Metrics>;

    /// The method's part of the progress line, e.g. " | k novelty 1.2 -> 3.4".
    fn progress_note(_metrics: &Self::Metrics) -> String {
        String::new()
    }
}

/// Waits for the run's other processes before the first generation (after the
/// first checkpoint is on disk, so a run stopped while waiting can be resumed).
pub type BeforeFirst<'f> = &'f mut dyn FnMut(&mut Hub) -> anyhow::Result<()>;

/// Runs the configured method, fresh or from a checkpoint: the one place methods are listed.
pub fn run(search: &mut Search, checkpoint: Option<&LoadedCheckpoint>, mut before_first: impl FnMut(&mut Hub) -> anyhow::Result<()>) -> anyhow::Result<Outcome> {
    let before_first: BeforeFirst = &mut before_first;
    match search.cfg.run.algo {
        Algo::NsGa => search.run_method::<ns_ga::NsGa>(checkpoint, before_first),
        Algo::NsRl => match search.cfg.rl.schedule {
            Schedule::Sequential => search.run_method::<ns_rl::NsRl>(checkpoint, before_first),
            Schedule::Overlapped => search.run_method::<ns_rl_overlapped::NsRlOverlapped>(checkpoint, before_first),
        },
        Algo::NsEs => search.run_method::<ns_es::NsEs>(checkpoint, before_first),
        Algo::NsLc => search.run_method::<ns_lc::NsLc>(checkpoint, before_first),
    }
}

/// How a run ended.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Outcome {
    pub generations: u32,
    pub episodes: u64,
    pub reached: bool,
    pub best_goal_distance: f64,
    pub wall_s: f64,
}

/// Episode seeds depend only on the run seed and the job's position in the run, never
/// on which sim ran it, so the search is the same with any number of sims.
pub fn episode_seed(run_seed: u64, job_id: u64) -> u64 {
    splitmix64(run_seed ^ splitmix64(job_id.wrapping_add(0x9e37_79b9_7f4a_7c15)))
}

fn splitmix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9e37_79b9_7f4a_7c15);
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Policy ids: unique within the run (sims echo them in their slabs).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PolicyIds {
    pub next: u64,
}

impl PolicyIds {
    pub fn take(&mut self) -> u64 {
        self.next += 1;
        self.next - 1
    }

    /// `policies` as individuals of `origin` with fresh ids.
    pub fn individuals(&mut self, policies: impl IntoIterator<Item = shared::policy::Policy>, origin: Origin) -> Vec<Individual> {
        policies.into_iter().map(|policy| Individual::new(policy, origin, self.take())).collect()
    }
}

/// What every method's run shares between generations; with the method's own
/// state, what a checkpoint holds.
pub struct Common {
    pub generation: u32,
    pub archive: Archive,
    pub rng: ChaCha8Rng,
    pub ids: PolicyIds,
    pub best_goal_distance: f64,
    pub reached: bool,
    /// Wall time spent by earlier processes of this run (a resumed run continues it).
    pub wall_s_before: f64,
    /// Busy and attached seconds of the run's generations so far.
    pub utilisation: Utilisation,
}

/// Novelty of each result's BC against the archive; an invalid evaluation gets the
/// lowest novelty there is (0), so it is never a goal or a parent and loses every
/// tournament against a valid one but an individual as unnovel.
pub fn novelty_of(archive: &Archive, results: &[EvalResult]) -> Vec<f64> {
    results.iter().map(|r| if r.valid { archive.novelty(r.bc) } else { 0.0 }).collect()
}

/// One generation in progress: what a method may do (evaluate, improve, let BCs
/// join the archive) and what the loop collects of it.
pub struct Generation<'a> {
    pub number: u32,
    pub cfg: &'a RunConfig,
    /// The archive as it stood before this generation: what its BCs are scored against.
    pub archive: &'a Archive,
    pub rng: &'a mut ChaCha8Rng,
    pub ids: &'a mut PolicyIds,
    hub: &'a mut Hub,
    sims: &'a mut SimPool,
    learners: &'a mut LearnerPool,
    joined: Vec<(ArchiveEntry, f64)>,
    results: Vec<EvalResult>,
    scored: Vec<f64>,
    sim_s: f64,
    learner_s: f64,
    learner_jobs: BTreeMap<u32, u64>,
}

impl Generation<'_> {
    /// Evaluates each individual once on the sims; results in the individuals' order.
    pub fn evaluate(&mut self, individuals: &[Individual], kind: JobKind) -> anyhow::Result<Vec<EvalResult>> {
        let start = Instant::now();
        let first_job = self.sims.next_job_id();
        let requests: Vec<EvalRequest> = individuals.iter().enumerate().map(|(i, ind)| eval_request(self.cfg.run.seed, first_job + i as u64, ind, kind)).collect();
        let results = self.sims.evaluate(self.hub, self.number, &requests)?;
        self.sim_s += start.elapsed().as_secs_f64();
        self.results.extend_from_slice(&results);
        Ok(results)
    }

    /// Sends improvement jobs to the learners; `None` for a job whose learner left.
    pub fn improve(&mut self, requests: &[LearnRequest]) -> anyhow::Result<Vec<Option<Improved>>> {
        let start = Instant::now();
        let improved = self.learners.improve(self.hub, self.number, requests)?;
        self.learner_s += start.elapsed().as_secs_f64();
        for imp in improved.iter().flatten() {
            *self.learner_jobs.entry(imp.learner_id).or_insert(0) += 1;
        }
        Ok(improved)
    }

    /// NS-RL's overlapped schedule (docs/reference.md#rl-overlap): one batch of sim
    /// jobs, the population's first (in its order), then one per request (in
    /// request order), and the learn jobs of `requests` at the same time. Each
    /// improved policy's evaluation goes to the sims as it comes back from its
    /// learner, so the learners train while the sims evaluate the population. Returns
    /// the population's results and, per request, the improved policy with its
    /// evaluation and training; `None` where no learner answered with a usable policy
    /// (its job id then has no episode).
    pub fn evaluate_while_improving(&mut self, population: &[Individual], requests: &[LearnRequest]) -> anyhow::Result<(Vec<EvalResult>, Vec<Option<ImprovedEval>>)> {
        let start = Instant::now();
        let n = population.len();
        let mut sims = self.sims.open_batch(self.hub, self.number, n + requests.len());
        let mut learn = self.learners.open_batch(self.hub, self.number, requests.len());
        // Ids in request order, whichever learner answers first.
        let ids: Vec<u64> = requests.iter().map(|_| self.ids.take()).collect();
        let mut improved: Vec<Option<Individual>> = vec![None; requests.len()];
        let mut held: Vec<bool> = vec![true; requests.len()];
        for (index, individual) in population.iter().enumerate() {
            self.sims.ready(&mut sims, index, individual.policy.params());
        }
        let (seed, first_job) = (self.cfg.run.seed, sims.first_job());
        let mut sims_waited_s = 0.0;
        while !sims.is_done() {
            let changes = self.hub.pump()?;
            if !learn.is_done() {
                self.learners.step(self.hub, &mut learn, &changes, requests)?;
                for (r, still_held) in held.iter_mut().enumerate().filter(|(_, h)| **h) {
                    match learn.outcome(r) {
                        None => continue,
                        Some(Some(imp)) => {
                            let individual = Individual::new(Policy::from_params(imp.params.clone())?, Origin::RlImproved, ids[r]);
                            self.sims.ready(&mut sims, n + r, individual.policy.params());
                            improved[r] = Some(individual);
                        }
                        Some(None) => self.sims.drop_job(&mut sims, n + r),
                    }
                    *still_held = false;
                }
            }
            let request = |index: usize| {
                let (individual, kind) = match index.checked_sub(n) {
                    None => (&population[index], JobKind::Population),
                    Some(r) => (improved[r].as_ref().expect("only a job whose policy came back is sent"), JobKind::Improved),
                };
                eval_request(seed, first_job + index as u64, individual, kind)
            };
            self.sims.step(self.hub, &mut sims, &changes, request, false)?;
            if sims.is_done() {
                break;
            }
            let now = Instant::now();
            // Nothing left for the sims but what the learners still hold: this wait is the learners'.
            let sims_wait = sims.sims_idle();
            let deadline = [sims.next_deadline(now), learn.next_deadline(now)].into_iter().flatten().min();
            self.hub.wait(deadline.unwrap_or(self.hub.ep.cfg.heartbeat()));
            if sims_wait {
                sims_waited_s += now.elapsed().as_secs_f64();
            }
        }
        let trained = self.learners.close_batch(learn);
        let results = self.sims.close_batch(sims);
        self.learner_s += sims_waited_s;
        self.sim_s += start.elapsed().as_secs_f64() - sims_waited_s;
        let population_results: Vec<EvalResult> = results[..n].iter().map(|r| r.expect("every population job completed")).collect();
        let improved: Vec<Option<ImprovedEval>> = trained
            .into_iter()
            .zip(improved)
            .zip(&results[n..])
            .map(|((training, individual), &result)| Some(ImprovedEval { individual: individual?, result: result?, training: training? }))
            .collect();
        for done in improved.iter().flatten() {
            *self.learner_jobs.entry(done.training.learner_id).or_insert(0) += 1;
        }
        self.results.extend(population_results.iter().chain(improved.iter().flatten().map(|done| &done.result)));
        Ok((population_results, improved))
    }

    /// The id of the next sim job: a learn job trains on the episodes below it.
    pub fn next_sim_job(&self) -> u64 {
        self.sims.next_job_id()
    }

    pub fn learners_attached(&self) -> usize {
        self.hub.count(Role::Learner)
    }

    /// Learners' results refused so far (non-finite weights).
    pub fn refused_results(&self) -> u64 {
        self.learners.bad_results
    }

    /// Records the generation's population (the recorder keeps it for replay).
    pub fn publish_population(&mut self, individuals: &[Individual]) -> anyhow::Result<()> {
        self.hub.publish_population(self.number, individuals.iter().map(|i| (i.id, i.policy.params())))
    }

    /// A BC joins the archive once the generation is complete, with the novelty it scored.
    pub fn join(&mut self, bc: Bc, origin: Origin, novelty: f64) {
        self.joined.push((ArchiveEntry { bc, generation: self.number, origin }, novelty));
    }

    /// The novelty values the metrics' best and mean describe (the population's, say).
    pub fn scored(&mut self, novelty: &[f64]) {
        self.scored = novelty.to_vec();
    }
}

/// Job `job`'s evaluation of `individual`: its episode seed follows from (run seed, job id).
fn eval_request(run_seed: u64, job: u64, individual: &Individual, kind: JobKind) -> EvalRequest<'_> {
    EvalRequest { policy_id: individual.id, params: individual.policy.params(), episode_seed: episode_seed(run_seed, job), kind }
}

/// An improved policy back from its learner, evaluated once ([`Generation::evaluate_while_improving`]).
#[derive(Clone, Debug)]
pub struct ImprovedEval {
    pub individual: Individual,
    pub result: EvalResult,
    pub training: Improved,
}

/// A run's processes, as the loop uses them.
pub struct Search<'a> {
    pub cfg: &'a RunConfig,
    pub hub: &'a mut Hub,
    pub sims: &'a mut SimPool,
    pub learners: &'a mut LearnerPool,
    pub log: &'a mut RunLog,
}

/// Run-wide counters at a generation boundary.
struct Counters {
    next_sim_job: u64,
    next_learn_job: u64,
    episodes: u64,
    env_steps: u64,
}

impl Search<'_> {
    /// The state to start from: fresh at generation 0 (saved at once as the first
    /// checkpoint, so a run killed before its first periodic one can be resumed), or
    /// the checkpoint's.
    fn start<M: Method>(&mut self, checkpoint: Option<&LoadedCheckpoint>) -> anyhow::Result<(Common, M)> {
        let cfg = self.cfg;
        match checkpoint {
            Some(c) => {
                let saved: Checkpoint<M::Saved> =
                    c.typed().map_err(|e| shared::cli::bad_input(format!("the checkpoint does not hold a {} run's state: {e}", cfg.run.algo)))?;
                let common = Common {
                    generation: saved.progress.generation,
                    archive: Archive::from_entries(&cfg.novelty, saved.archive)?,
                    rng: saved.rng.restore()?,
                    ids: PolicyIds { next: saved.progress.next_policy_id },
                    best_goal_distance: saved.progress.best_goal_distance,
                    reached: saved.progress.reached,
                    wall_s_before: saved.progress.wall_s,
                    utilisation: saved.progress.utilisation,
                };
                Ok((common, M::restore(cfg, saved.method)?))
            }
            None => {
                let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed);
                let mut ids = PolicyIds { next: 0 };
                let method = M::fresh(cfg, &mut ids, &mut rng)?;
                let common = Common {
                    generation: 0,
                    archive: Archive::new(&cfg.novelty)?,
                    rng,
                    ids,
                    best_goal_distance: f64::INFINITY,
                    reached: false,
                    wall_s_before: 0.0,
                    utilisation: Utilisation::default(),
                };
                self.checkpoint(&common, &method.save(), common.wall_s_before, &self.counters())?;
                Ok((common, method))
            }
        }
    }

    /// Runs generations of `M` until the goal is reached (when configured to stop
    /// there) or `run.generations` have passed. On SIGINT/SIGTERM it checkpoints the
    /// last complete generation and returns [`Interrupted`].
    pub fn run_method<M: Method>(&mut self, checkpoint: Option<&LoadedCheckpoint>, before_first: BeforeFirst) -> anyhow::Result<Outcome> {
        let cfg = self.cfg;
        let (mut common, mut method) = self.start::<M>(checkpoint)?;
        before_first(self.hub)?;
        let session = Session { started: Instant::now(), first_generation: common.generation };
        let wall = |c: &Common| c.wall_s_before + session.started.elapsed().as_secs_f64();
        // Checked before each generation: a run resumed after it stopped at its goal runs none.
        while !cfg.run.finished(common.generation, common.reached) {
            let at_start = (self.counters(), common.ids, method.save(), common.rng.clone());
            match self.generation(&mut common, &mut method, &session) {
                Ok(()) => {}
                Err(e) if e.is::<Interrupted>() => {
                    // The archive grows only once a generation is complete; the rest
                    // is put back as the generation found it.
                    let (counters, ids, saved, rng) = at_start;
                    common.ids = ids;
                    common.rng = rng;
                    self.checkpoint(&common, &saved, wall(&common), &counters)?;
                    return Err(e);
                }
                Err(e) => return Err(e),
            }
            common.generation += 1;
            if common.generation.is_multiple_of(cfg.run.checkpoint_every) {
                self.checkpoint(&common, &method.save(), wall(&common), &self.counters())?;
            }
        }
        self.checkpoint(&common, &method.save(), wall(&common), &self.counters())?;
        self.hub.finish(RunState::Finished)?;
        Ok(Outcome {
            generations: common.generation,
            episodes: self.sims.totals.episodes,
            reached: common.reached,
            best_goal_distance: common.best_goal_distance,
            wall_s: wall(&common),
        })
    }

    /// One generation of the method, then what every method does after it: the
    /// archive grows, the goal is checked, the metrics and progress lines are written.
    fn generation<M: Method>(&mut self, common: &mut Common, method: &mut M, session: &Session) -> anyhow::Result<()> {
        let gen_start = Instant::now();
        let steps_at_start = self.sims.totals.env_steps;
        let busy_at_start = self.utilisation_so_far();
        let mut g = Generation {
            number: common.generation,
            cfg: self.cfg,
            archive: &common.archive,
            rng: &mut common.rng,
            ids: &mut common.ids,
            hub: self.hub,
            sims: self.sims,
            learners: self.learners,
            joined: Vec::new(),
            results: Vec::new(),
            scored: Vec::new(),
            sim_s: 0.0,
            learner_s: 0.0,
            learner_jobs: BTreeMap::new(),
        };
        let method_metrics = method.generation(&mut g)?;
        let Generation { number: generation, joined, results, scored, sim_s, learner_s, learner_jobs, .. } = g;
        let busy = self.utilisation_so_far().since(&busy_at_start);
        common.utilisation.add(&busy);

        let points: Vec<(Bc, Origin)> = joined.iter().map(|(e, _)| (e.bc, e.origin)).collect();
        common.archive.add_all(generation, &points)?;
        let reached = results.iter().any(|r| r.success);
        common.reached |= reached;
        common.best_goal_distance = results.iter().map(|r| r.goal_distance).fold(common.best_goal_distance, f64::min);

        let totals = self.sims.totals;
        let metrics = GenerationMetrics {
            generation,
            episodes: totals.episodes,
            env_steps: totals.env_steps,
            wall_s: common.wall_s_before + session.started.elapsed().as_secs_f64(),
            unix_time: SystemTime::now().duration_since(SystemTime::UNIX_EPOCH).map_or(0.0, |t| t.as_secs_f64()),
            best_novelty: scored.iter().copied().fold(0.0, f64::max),
            mean_novelty: if scored.is_empty() { 0.0 } else { scored.iter().sum::<f64>() / scored.len() as f64 },
            best_goal_distance: common.best_goal_distance,
            reached,
            sim_s,
            learner_s,
            evolver_s: (gen_start.elapsed().as_secs_f64() - sim_s - learner_s).max(0.0),
            sim_busy: busy.sim_busy(),
            sim_busy_run: common.utilisation.sim_busy(),
            learner_busy: busy.learner_busy(),
            learner_busy_run: common.utilisation.learner_busy(),
            sims: self.hub.count(Role::Sim),
            learners: self.hub.count(Role::Learner),
            sim_episodes: results.iter().filter(|r| r.sim_id != NO_SIM).fold(BTreeMap::new(), |mut m, r| {
                *m.entry(r.sim_id).or_insert(0) += 1;
                m
            }),
            learner_jobs,
            lost_slabs: totals.lost_slabs,
            bad_slabs: totals.bad_slabs,
            bad_results: self.learners.bad_results,
            bad_policies: totals.bad_policies,
            replayed_slabs: totals.replayed_slabs,
            reissued_jobs: totals.dispatch.reissued,
            duplicate_results: totals.dispatch.duplicates,
            method: method_metrics,
        };
        self.log.generation(&joined, &metrics)?;
        let pace = Pace {
            steps_per_s: (totals.env_steps - steps_at_start) as f64 / gen_start.elapsed().as_secs_f64().max(1e-9),
            eta_s: session.eta_s(generation, self.cfg.run.generations),
        };
        report(&metrics, &M::progress_note(&metrics.method), &pace);
        self.hub.status.generation = generation + 1;
        self.hub.status.episodes = metrics.episodes;
        self.hub.status.best_goal_distance = common.best_goal_distance as f32;
        Ok(())
    }

    /// This evolver's running totals of busy and attached seconds, to difference
    /// across a generation.
    fn utilisation_so_far(&self) -> Utilisation {
        Utilisation {
            sim_busy_s: self.sims.totals.busy_seconds,
            sim_attached_s: self.hub.attached_seconds(Role::Sim),
            learner_busy_s: self.learners.busy_seconds,
            learner_attached_s: self.hub.attached_seconds(Role::Learner),
        }
    }

    fn counters(&self) -> Counters {
        Counters {
            next_sim_job: self.sims.next_job_id(),
            next_learn_job: self.learners.next_job_id(),
            episodes: self.sims.totals.episodes,
            env_steps: self.sims.totals.env_steps,
        }
    }

    fn checkpoint<S: Serialize>(&self, common: &Common, method: &S, wall_s: f64, c: &Counters) -> anyhow::Result<()> {
        let progress = Progress {
            generation: common.generation,
            next_policy_id: common.ids.next,
            next_sim_job: c.next_sim_job,
            next_learn_job: c.next_learn_job,
            episodes: c.episodes,
            env_steps: c.env_steps,
            best_goal_distance: common.best_goal_distance,
            reached: common.reached,
            wall_s,
            metrics_lines: common.generation as usize,
            archive_rows: common.archive.len(),
            utilisation: common.utilisation,
        };
        Checkpoint::new(progress, common.archive.entries(), &common.rng, method).save(self.log.dir())
    }
}

/// This evolver process's part of the run: when it started and at which generation
/// (a resumed run starts past 0), for the progress line's ETA.
struct Session {
    started: Instant,
    first_generation: u32,
}

impl Session {
    /// Seconds to the generation limit at this session's mean pace, once `generation`
    /// has ended; None when none is left.
    fn eta_s(&self, generation: u32, limit: u32) -> Option<f64> {
        let done = generation + 1 - self.first_generation;
        let left = limit.checked_sub(generation + 1).filter(|&left| left > 0)?;
        Some(self.started.elapsed().as_secs_f64() / f64::from(done) * f64::from(left))
    }
}

/// The progress line's pace: this generation's env steps per second (not the run's
/// mean) and the time left to the generation limit.
struct Pace {
    steps_per_s: f64,
    eta_s: Option<f64>,
}

/// One progress line per generation on stderr.
fn report<M>(m: &GenerationMetrics<M>, method_note: &str, pace: &Pace) {
    tracing::info!(
        "gen {:>4} | episodes {:>7} | best dist {:>6.2}{} | novelty max {:>6.2} mean {:>6.2}{method_note} | {:>6.0} steps/s | sims {} learners {} | busy {} | {} elapsed, ETA {}",
        m.generation,
        m.episodes,
        m.best_goal_distance,
        if m.reached { " REACHED" } else { "" },
        m.best_novelty,
        m.mean_novelty,
        pace.steps_per_s,
        m.sims,
        m.learners,
        busy_note(m),
        duration_text(m.wall_s),
        pace.eta_s.map_or("-".to_string(), duration_text),
    );
}

/// Seconds as the progress line shows them: "42s", "12m05s", "3h07m".
fn duration_text(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
    }
}

/// The progress line's utilisation: "sims 0.93 (run 0.91)", then the learners' if any were attached.
fn busy_note<M>(m: &GenerationMetrics<M>) -> String {
    let share = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.2}"));
    let mut note = format!("sims {} (run {})", share(m.sim_busy), share(m.sim_busy_run));
    if m.learner_busy_run.is_some() {
        note += &format!(" learners {} (run {})", share(m.learner_busy), share(m.learner_busy_run));
    }
    note
}

#[cfg(test)]
mod tests {
    #[test]
    fn durations_read_as_seconds_minutes_or_hours() {
        let texts: Vec<String> = [0.4, 59.4, 60.0, 725.0, 3599.4, 3600.0, 11_220.0].map(super::duration_text).into();
        assert_eq!(texts, ["0s", "59s", "1m00s", "12m05s", "59m59s", "1h00m", "3h07m"]);
    }

    #[test]
    fn the_eta_is_the_session_s_mean_pace_times_the_generations_left() {
        let session = super::Session { started: std::time::Instant::now() - std::time::Duration::from_secs(100), first_generation: 10 };
        // Generations 10..=19 took 100 s: 10 s each, 80 left to the limit of 100.
        let eta = session.eta_s(19, 100).unwrap();
        assert!((eta - 800.0).abs() < 1.0, "{eta}");
        assert_eq!(session.eta_s(99, 100), None);
    }

    use super::*;

    #[test]
    fn episode_seeds_differ_per_job_and_run() {
        let a: Vec<u64> = (0..100).map(|j| episode_seed(1, j)).collect();
        let mut unique = a.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), 100);
        assert_ne!(episode_seed(1, 5), episode_seed(2, 5));
        assert_eq!(episode_seed(1, 5), episode_seed(1, 5));
    }
}
