//! The generation loop of NS-RL (the paper's Algorithm 1; SPEC.md §4-5). NS-GA is the
//! same loop without the improvement step (lines 13-31).

use std::time::Instant;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use shared::config::Algo;
use shared::messages::{Role, RunState};
use shared::policy::Policy;
use shared::slab::JobKind;

use crate::ga;
use crate::hub::Hub;
use crate::novelty::{Archive, ArchiveEntry, Bc, Origin};
use crate::pool::{EvalRequest, EvalResult, SimPool};
use shared::config::RunConfig;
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

/// One member of the population with where it came from.
#[derive(Clone, Debug)]
struct Individual {
    policy: Policy,
    origin: Origin,
    /// Unique within the run; sims echo it in their slabs.
    id: u64,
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

pub struct Search<'a> {
    pub cfg: &'a RunConfig,
    pub hub: &'a mut Hub,
    pub pool: &'a mut SimPool,
    pub log: &'a mut RunLog,
}

impl Search<'_> {
    /// Runs generations until the goal is reached (when configured to stop there) or
    /// `run.generations` have passed.
    pub fn run(&mut self) -> anyhow::Result<Outcome> {
        let cfg = self.cfg;
        let started = Instant::now();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.run.seed);
        let mut archive = Archive::new(&cfg.novelty)?;
        let mut next_id = 0u64;
        let mut fresh = |policy: Policy, origin: Origin| {
            next_id += 1;
            Individual { policy, origin, id: next_id }
        };
        // Line 1: a random initial population.
        let mut population: Vec<Individual> =
            ga::initial_population(&cfg.ga, &mut rng).into_iter().map(|p| fresh(p, Origin::Initial)).collect();
        let mut best_goal_distance = f64::INFINITY;
        let mut outcome = Outcome { generations: 0, episodes: 0, reached: false, best_goal_distance, wall_s: 0.0 };

        for generation in 0..cfg.run.generations {
            let gen_start = Instant::now();
            // Lines 4-6: evaluate every individual once; BC = final torso (x, y).
            let results = self.evaluate(generation, &population, JobKind::Population)?;
            let sim_s = gen_start.elapsed().as_secs_f64();
            let bcs: Vec<Bc> = results.iter().map(|r| r.bc).collect();
            // Line 7: novelty against the archive of earlier generations.
            let novelty = archive.novelty_batch(&bcs);

            // Lines 13-31 (NS-RL): improve the k least novel individuals towards the
            // most novel one's BC. The learner service is not part of this build yet,
            // so NS-RL runs as NS-GA and says so in the metrics.
            let rl_step = match cfg.run.algo {
                Algo::NsGa => "off (ns-ga)",
                Algo::NsRl => "skipped: no learner attached",
            };

            // The generation joins the archive only after it is scored.
            let joined: Vec<(ArchiveEntry, f64)> = population
                .iter()
                .zip(&results)
                .zip(&novelty)
                .map(|((ind, r), &n)| (ArchiveEntry { bc: r.bc, generation, origin: ind.origin }, n))
                .collect();
            let points: Vec<(Bc, Origin)> = joined.iter().map(|(e, _)| (e.bc, e.origin)).collect();
            archive.add_all(generation, &points)?;

            let reached = results.iter().any(|r| r.success);
            best_goal_distance = results.iter().map(|r| r.goal_distance).fold(best_goal_distance, f64::min);
            let totals = self.pool.totals;
            let metrics = GenerationMetrics {
                generation,
                episodes: totals.episodes,
                env_steps: totals.env_steps,
                wall_s: started.elapsed().as_secs_f64(),
                best_novelty: novelty.iter().copied().fold(0.0, f64::max),
                mean_novelty: novelty.iter().sum::<f64>() / novelty.len() as f64,
                k_novelty_before: None,
                k_novelty_after: None,
                replaced: 0,
                best_goal_distance,
                reached,
                sim_s,
                learner_s: 0.0,
                evolver_s: 0.0,
                sims: self.hub.count(Role::Sim),
                sim_episodes: results.iter().fold(Default::default(), |mut m, r| {
                    *m.entry(r.sim_id).or_insert(0) += 1;
                    m
                }),
                learners: self.hub.count(Role::Learner),
                rl_step,
                lost_slabs: totals.lost_slabs,
                reissued_jobs: totals.dispatch.reissued,
                duplicate_results: totals.dispatch.duplicates,
            };

            // Lines 8-12: elites, tournaments on novelty, mutation.
            let next = ga::next_generation(&population.iter().map(|i| i.policy.clone()).collect::<Vec<_>>(), &novelty, &cfg.ga, &mut rng)?;
            population = next.into_iter().map(|o| fresh(o.policy, o.origin)).collect();

            let metrics = GenerationMetrics { evolver_s: gen_start.elapsed().as_secs_f64() - sim_s, ..metrics };
            self.log.generation(&joined, &metrics)?;
            self.report(&metrics);
            self.hub.status.generation = generation + 1;
            self.hub.status.episodes = metrics.episodes;
            self.hub.status.best_goal_distance = best_goal_distance as f32;
            outcome = Outcome {
                generations: generation + 1,
                episodes: metrics.episodes,
                reached: outcome.reached || reached,
                best_goal_distance,
                wall_s: metrics.wall_s,
            };
            if reached && cfg.run.stop_at_goal {
                break;
            }
        }
        self.hub.finish(RunState::Finished)?;
        Ok(outcome)
    }

    fn evaluate(&mut self, generation: u32, population: &[Individual], kind: JobKind) -> anyhow::Result<Vec<EvalResult>> {
        let first_job = self.pool.next_job_id();
        let requests: Vec<EvalRequest> = population
            .iter()
            .enumerate()
            .map(|(i, ind)| EvalRequest {
                policy_id: ind.id,
                params: ind.policy.params(),
                episode_seed: episode_seed(self.cfg.run.seed, first_job + i as u64),
                kind,
            })
            .collect();
        self.pool.evaluate(self.hub, generation, &requests)
    }

    /// One progress line per generation on stderr.
    fn report(&self, m: &GenerationMetrics) {
        let steps_per_s = m.env_steps as f64 / m.wall_s.max(1e-9);
        eprintln!(
            "gen {:>4} | episodes {:>7} | best dist {:>6.2}{} | novelty max {:>6.2} mean {:>6.2} | {:>6.0} steps/s | sims {} learners {}",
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
