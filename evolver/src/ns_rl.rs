//! The generation loop of NS-RL, mirroring the paper's Algorithm 1
//! (docs/reference.md#ga, #rl-step). NS-GA is the same loop without the
//! improvement step (lines 13-31).
//!
//! Where the other baselines go: [`Search::run`] owns what every method shares (the
//! generation count, stopping at the goal, checkpoints, interrupts) and
//! [`Search::evaluate`] runs any batch of policies on the sims in job order; one
//! generation of a method is [`Search::generation`]. NS-LC is this generation with
//! NSGA-II over (novelty, local competition) in place of `ga::next_generation`;
//! NS-ES is a generation of its own over a meta-population, with its extra state
//! (meta-population, Adam moments) next to [`State`] in the checkpoint.

use std::collections::BTreeMap;
use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::{Algo, Replacement, RunConfig};
use shared::messages::{Role, RunState};
use shared::policy::Policy;
use shared::slab::JobKind;

use crate::checkpoint::{Checkpoint, Individual};
use crate::ga;
use crate::hub::{Hub, Interrupted};
use crate::learners::{LearnRequest, LearnerPool};
use crate::novelty::{Archive, ArchiveEntry, Bc, Origin};
use crate::pool::{EvalRequest, EvalResult, SimPool, NO_SIM};
use crate::run_dir::{GenerationMetrics, RunLog};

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

/// Novelty of each result's BC against the archive; an invalid evaluation gets the
/// lowest novelty there is (0), so it is never the goal and loses every tournament
/// against a valid one but an individual as unnovel.
fn novelty_of(archive: &Archive, results: &[EvalResult]) -> Vec<f64> {
    results.iter().map(|r| if r.valid { archive.novelty(r.bc) } else { 0.0 }).collect()
}

/// The loop's state between generations; what a checkpoint holds.
pub struct State {
    pub generation: u32,
    pub population: Vec<Individual>,
    pub archive: Archive,
    pub rng: ChaCha8Rng,
    pub next_policy_id: u64,
    pub best_goal_distance: f64,
    pub reached: bool,
    /// Wall time spent by earlier processes of this run (a resumed run continues it).
    pub wall_s_before: f64,
}

impl State {
    /// Line 1: a random initial population.
    pub fn fresh(cfg: &RunConfig) -> anyhow::Result<State> {
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed);
        let population = ga::initial_population(&cfg.ga, &mut rng)
            .into_iter()
            .enumerate()
            .map(|(i, policy)| Individual { policy, origin: Origin::Initial, id: i as u64 })
            .collect::<Vec<_>>();
        Ok(State {
            generation: 0,
            next_policy_id: population.len() as u64,
            population,
            archive: Archive::new(&cfg.novelty)?,
            rng,
            best_goal_distance: f64::INFINITY,
            reached: false,
            wall_s_before: 0.0,
        })
    }

    pub fn from_checkpoint(cfg: &RunConfig, c: &Checkpoint) -> anyhow::Result<State> {
        Ok(State {
            generation: c.generation,
            population: c.population()?,
            archive: Archive::from_entries(&cfg.novelty, c.archive.clone())?,
            rng: c.rng.restore()?,
            next_policy_id: c.next_policy_id,
            best_goal_distance: c.best_goal_distance,
            reached: c.reached,
            wall_s_before: c.wall_s,
        })
    }

    fn new_id(&mut self) -> u64 {
        self.next_policy_id += 1;
        self.next_policy_id - 1
    }
}

/// Run-wide counters at a generation boundary.
struct Counters {
    next_sim_job: u64,
    next_learn_job: u64,
    episodes: u64,
    env_steps: u64,
    next_policy_id: u64,
}

/// What the improvement step did in one generation.
struct RlStep {
    status: &'static str,
    k_novelty_before: Option<f64>,
    k_novelty_after: Option<f64>,
    replaced: usize,
    seconds: f64,
    learner_jobs: BTreeMap<u32, u64>,
}

impl RlStep {
    fn skipped(status: &'static str) -> RlStep {
        RlStep { status, k_novelty_before: None, k_novelty_after: None, replaced: 0, seconds: 0.0, learner_jobs: BTreeMap::new() }
    }
}

pub struct Search<'a> {
    pub cfg: &'a RunConfig,
    pub hub: &'a mut Hub,
    pub sims: &'a mut SimPool,
    pub learners: &'a mut LearnerPool,
    pub log: &'a mut RunLog,
}

impl Search<'_> {
    /// Runs generations until the goal is reached (when configured to stop there) or
    /// `run.generations` have passed. On SIGINT/SIGTERM it checkpoints the last
    /// complete generation and returns [`Interrupted`].
    pub fn run(&mut self, state: &mut State) -> anyhow::Result<Outcome> {
        let cfg = self.cfg;
        let started = Instant::now();
        let wall = |s: &State| s.wall_s_before + started.elapsed().as_secs_f64();
        while state.generation < cfg.run.generations {
            let generation = state.generation;
            let gen_start = Instant::now();
            let at_start = self.counters(state);
            match self.generation(state, generation, gen_start, started) {
                Ok(()) => {}
                Err(e) if e.is::<Interrupted>() => {
                    // Population, archive and RNG change only once a generation is
                    // complete; the counters are rewound to where it started.
                    state.next_policy_id = at_start.next_policy_id;
                    self.checkpoint(state, wall(state), &at_start)?;
                    return Err(e);
                }
                Err(e) => return Err(e),
            }
            state.generation += 1;
            if state.generation.is_multiple_of(cfg.run.checkpoint_every) {
                self.checkpoint(state, wall(state), &self.counters(state))?;
            }
            if state.reached && cfg.run.stop_at_goal {
                break;
            }
        }
        self.checkpoint(state, wall(state), &self.counters(state))?;
        self.hub.finish(RunState::Finished)?;
        Ok(Outcome {
            generations: state.generation,
            episodes: self.sims.totals.episodes,
            reached: state.reached,
            best_goal_distance: state.best_goal_distance,
            wall_s: wall(state),
        })
    }

    /// One generation of Algorithm 1.
    fn generation(&mut self, state: &mut State, generation: u32, gen_start: Instant, run_start: Instant) -> anyhow::Result<()> {
        let cfg = self.cfg;
        // Lines 4-6: evaluate every individual once; BC = final torso (x, y).
        let results = self.evaluate(generation, &state.population, JobKind::Population)?;
        let mut sim_s = gen_start.elapsed().as_secs_f64();
        self.hub.publish_population(generation, state.population.iter().map(|i| (i.id, i.policy.params())))?;
        let bcs: Vec<Bc> = results.iter().map(|r| r.bc).collect();
        // Line 7: novelty against the archive of earlier generations.
        let mut novelty = novelty_of(&state.archive, &results);
        let mut joined: Vec<(ArchiveEntry, f64)> = state
            .population
            .iter()
            .zip(&results)
            .zip(&novelty)
            .filter(|((_, r), _)| r.valid)
            .map(|((ind, r), &n)| (ArchiveEntry { bc: r.bc, generation, origin: ind.origin }, n))
            .collect();
        let mut all_results = results.clone();

        // Lines 13-31: improve the k least novel individuals towards the most novel one's BC.
        let rl = match cfg.run.algo {
            Algo::NsGa => RlStep::skipped("off (ns-ga)"),
            Algo::NsRl if self.hub.count(Role::Learner) == 0 => RlStep::skipped("skipped: no learner attached, generation ran as NS-GA"),
            Algo::NsRl => {
                let valid: Vec<bool> = results.iter().map(|r| r.valid).collect();
                self.improve_least_novel(state, generation, &bcs, &valid, &mut novelty, &mut joined, &mut all_results, &mut sim_s)?
            }
        };

        // The generation (and its improved policies) join the archive only after scoring.
        let points: Vec<(Bc, Origin)> = joined.iter().map(|(e, _)| (e.bc, e.origin)).collect();
        state.archive.add_all(generation, &points)?;
        let reached = all_results.iter().any(|r| r.success);
        state.reached |= reached;
        state.best_goal_distance = all_results.iter().map(|r| r.goal_distance).fold(state.best_goal_distance, f64::min);

        // Lines 8-12: elites, tournaments on novelty, mutation.
        let parents: Vec<Policy> = state.population.iter().map(|i| i.policy.clone()).collect();
        let offspring = ga::next_generation(&parents, &novelty, &cfg.ga, &mut state.rng)?;
        state.population = offspring.into_iter().map(|o| Individual { policy: o.policy, origin: o.origin, id: state.new_id() }).collect();

        let totals = self.sims.totals;
        let metrics = GenerationMetrics {
            generation,
            episodes: totals.episodes,
            env_steps: totals.env_steps,
            wall_s: state.wall_s_before + run_start.elapsed().as_secs_f64(),
            best_novelty: novelty.iter().copied().fold(0.0, f64::max),
            mean_novelty: novelty.iter().sum::<f64>() / novelty.len() as f64,
            k_novelty_before: rl.k_novelty_before,
            k_novelty_after: rl.k_novelty_after,
            replaced: rl.replaced,
            best_goal_distance: state.best_goal_distance,
            reached,
            sim_s,
            learner_s: rl.seconds,
            evolver_s: (gen_start.elapsed().as_secs_f64() - sim_s - rl.seconds).max(0.0),
            sims: self.hub.count(Role::Sim),
            learners: self.hub.count(Role::Learner),
            sim_episodes: all_results.iter().filter(|r| r.sim_id != NO_SIM).fold(Default::default(), |mut m, r| {
                *m.entry(r.sim_id).or_insert(0) += 1;
                m
            }),
            rl_step: rl.status,
            learner_jobs: rl.learner_jobs,
            lost_slabs: totals.lost_slabs,
            bad_slabs: totals.bad_slabs,
            bad_results: self.learners.bad_results,
            bad_policies: totals.bad_policies,
            replayed_slabs: totals.replayed_slabs,
            reissued_jobs: totals.dispatch.reissued,
            duplicate_results: totals.dispatch.duplicates,
        };
        self.log.generation(&joined, &metrics)?;
        report(&metrics);
        self.hub.status.generation = generation + 1;
        self.hub.status.episodes = metrics.episodes;
        self.hub.status.best_goal_distance = state.best_goal_distance as f32;
        Ok(())
    }

    /// Lines 13-31: goal g = BC of the most novel individual; the k least novel are
    /// copied into the actor, trained M DDPG steps, evaluated once (their slabs feed
    /// the replay too), and replace their originals as the preset says.
    #[allow(clippy::too_many_arguments)]
    fn improve_least_novel(
        &mut self,
        state: &mut State,
        generation: u32,
        bcs: &[Bc],
        valid: &[bool],
        novelty: &mut [f64],
        joined: &mut Vec<(ArchiveEntry, f64)>,
        all_results: &mut Vec<EvalResult>,
        sim_s: &mut f64,
    ) -> anyhow::Result<RlStep> {
        let cfg = self.cfg;
        // The goal is a valid BC: an invalid individual's novelty is the lowest.
        let Some(most_novel) = (0..novelty.len()).filter(|&i| valid[i]).max_by(|&a, &b| novelty[a].total_cmp(&novelty[b]).then(b.cmp(&a))) else {
            return Ok(RlStep::skipped("skipped: no valid evaluation to take a goal from"));
        };
        let goal = bcs[most_novel];
        // An individual without a valid evaluation is never trained (its weights may
        // be what made it invalid).
        let mut order: Vec<usize> = (0..novelty.len()).filter(|&i| valid[i]).collect();
        order.sort_by(|&a, &b| novelty[a].total_cmp(&novelty[b]).then(a.cmp(&b)));
        let least_novel: Vec<usize> = order.into_iter().take(cfg.rl.k).collect();

        let learn_start = Instant::now();
        let requests: Vec<LearnRequest> = least_novel
            .iter()
            .map(|&i| LearnRequest {
                policy_id: state.population[i].id,
                params: state.population[i].policy.params(),
                goal,
                steps: cfg.ddpg.steps_per_improvement as u32,
                replay_through_job: self.sims.next_job_id(),
            })
            .collect();
        let refused_before = self.learners.bad_results;
        let improved = self.learners.improve(self.hub, generation, &requests)?;
        let learner_s = learn_start.elapsed().as_secs_f64();
        let mut learner_jobs = BTreeMap::new();
        for imp in improved.iter().flatten() {
            *learner_jobs.entry(imp.learner_id).or_insert(0) += 1;
        }

        let done: Vec<(usize, Individual)> = least_novel
            .iter()
            .zip(improved)
            .filter_map(|(&i, imp)| imp.map(|imp| (i, imp)))
            .map(|(i, imp)| Ok((i, Individual { policy: Policy::from_params(imp.params)?, origin: Origin::RlImproved, id: state.new_id() })))
            .collect::<anyhow::Result<_>>()?;
        if done.is_empty() {
            let why = if self.learners.bad_results > refused_before {
                "skipped: the learners' results were refused (non-finite weights), generation ran as NS-GA"
            } else {
                "skipped: the learners left, generation ran as NS-GA"
            };
            return Ok(RlStep { seconds: learner_s, ..RlStep::skipped(why) });
        }
        let eval_start = Instant::now();
        let candidates: Vec<Individual> = done.iter().map(|(_, ind)| ind.clone()).collect();
        let results = self.evaluate(generation, &candidates, JobKind::Improved)?;
        *sim_s += eval_start.elapsed().as_secs_f64();
        // Novelty of the improved BCs against the same archive the originals met.
        let new_novelty = novelty_of(&state.archive, &results);

        let before: Vec<f64> = done.iter().map(|(i, _)| novelty[*i]).collect();
        let mut replaced = 0;
        for (((i, ind), r), &n) in done.into_iter().zip(&results).zip(&new_novelty) {
            if r.valid {
                joined.push((ArchiveEntry { bc: r.bc, generation, origin: Origin::RlImproved }, n));
            }
            let replace = r.valid
                && match cfg.rl.replacement {
                    Replacement::Always => true,
                    Replacement::IfMoreNovel => n > novelty[i],
                };
            if replace {
                state.population[i] = ind;
                if cfg.rl.select_on_improved_novelty {
                    novelty[i] = n;
                }
                replaced += 1;
            }
        }
        all_results.extend(results);
        let mean = |v: &[f64]| v.iter().sum::<f64>() / v.len() as f64;
        let status = if before.len() == least_novel.len() { "ran" } else { "ran for some: a learner left mid-job" };
        Ok(RlStep {
            status,
            k_novelty_before: Some(mean(&before)),
            k_novelty_after: Some(mean(&new_novelty)),
            replaced,
            seconds: learner_s,
            learner_jobs,
        })
    }

    /// Evaluates each individual once on the sims; results in the individuals' order.
    fn evaluate(&mut self, generation: u32, individuals: &[Individual], kind: JobKind) -> anyhow::Result<Vec<EvalResult>> {
        let first_job = self.sims.next_job_id();
        let requests: Vec<EvalRequest> = individuals
            .iter()
            .enumerate()
            .map(|(i, ind)| EvalRequest {
                policy_id: ind.id,
                params: ind.policy.params(),
                episode_seed: episode_seed(self.cfg.run.seed, first_job + i as u64),
                kind,
            })
            .collect();
        self.sims.evaluate(self.hub, generation, &requests)
    }

    fn counters(&self, state: &State) -> Counters {
        Counters {
            next_sim_job: self.sims.next_job_id(),
            next_learn_job: self.learners.next_job_id(),
            episodes: self.sims.totals.episodes,
            env_steps: self.sims.totals.env_steps,
            next_policy_id: state.next_policy_id,
        }
    }

    fn checkpoint(&self, state: &State, wall_s: f64, c: &Counters) -> anyhow::Result<()> {
        Checkpoint::new(
            state.generation,
            &state.population,
            state.archive.entries(),
            &state.rng,
            c.next_policy_id,
            c.next_sim_job,
            c.next_learn_job,
            c.episodes,
            c.env_steps,
            state.best_goal_distance,
            state.reached,
            wall_s,
            state.archive.len(),
        )
        .save(self.log.dir())
    }
}

/// One progress line per generation on stderr.
fn report(m: &GenerationMetrics) {
    let steps_per_s = m.env_steps as f64 / m.wall_s.max(1e-9);
    let rl = match (m.k_novelty_before, m.k_novelty_after) {
        (Some(b), Some(a)) => format!(" | k novelty {b:.2} -> {a:.2}, {} replaced", m.replaced),
        _ => String::new(),
    };
    eprintln!(
        "gen {:>4} | episodes {:>7} | best dist {:>6.2}{} | novelty max {:>6.2} mean {:>6.2}{rl} | {:>6.0} steps/s | sims {} learners {}",
        m.generation,
        m.episodes,
        m.best_goal_distance,
        if m.reached { " REACHED" } else { "" },
        m.best_novelty,
        m.mean_novelty,
        steps_per_s,
        m.sims,
        m.learners,
    );
}

#[cfg(test)]
mod tests {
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
