//! NS-GA: novelty search with a genetic algorithm (docs/reference.md#ga), the GA half
//! of the paper's Algorithm 1 without its improvement step.
//!
//! ```text
//! population <- N random policies                          (line 1)
//! each generation:
//!   evaluate every individual once; BC = final torso (x, y) (lines 4-6)
//!   novelty of each BC against the archive so far            (line 7)
//!   the generation's BCs join the archive
//!   next population <- elites + tournament winners, mutated  (lines 8-12)
//! ```

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::config::RunConfig;
use shared::policy::Policy;
use shared::run_dir::GaMetrics;
use shared::slab::JobKind;

use super::{novelty_of, Generation, Method, PolicyIds};
use crate::checkpoint::{Individual, SavedIndividual};
use crate::ga;
use crate::novelty::Origin;
use crate::pool::EvalResult;

pub struct NsGa {
    pub population: Vec<Individual>,
}

/// What a checkpoint keeps of a GA population.
#[derive(Serialize, Deserialize)]
pub struct SavedPopulation {
    pub population: Vec<SavedIndividual>,
}

/// A population's evaluations and their novelty, in the population's order.
pub struct Scored {
    pub results: Vec<EvalResult>,
    pub novelty: Vec<f64>,
}

/// Lines 4-7: every individual evaluated once, scored against the archive as it
/// stood before this generation; its valid BCs join the archive after the generation.
pub fn score_population(g: &mut Generation, population: &[Individual]) -> anyhow::Result<Scored> {
    let results = g.evaluate(population, JobKind::Population)?;
    g.publish_population(population)?;
    let novelty = novelty_of(g.archive, &results);
    for ((ind, r), &n) in population.iter().zip(&results).zip(&novelty) {
        if r.valid {
            g.join(r.bc, ind.origin, n);
        }
    }
    Ok(Scored { results, novelty })
}

/// Lines 8-12: the elites, then binary tournaments on novelty, mutated.
pub fn breed(g: &mut Generation, population: &[Individual], novelty: &[f64]) -> anyhow::Result<Vec<Individual>> {
    Ok(breed_pool(g, population, novelty)?.into_iter().map(|bred| bred.individual).collect())
}

/// One member of the next population and where it came from.
pub struct Bred {
    pub individual: Individual,
    /// The pool index of the individual it is an unchanged copy of (an elite, or a
    /// child mutation left alone); None when mutated.
    pub copy_of: Option<usize>,
}

/// Lines 8-12 over a selection pool of at least a population (NS-RL's overlapped
/// schedule adds its improved policies to the population): `ga.population` offspring.
pub fn breed_pool(g: &mut Generation, pool: &[Individual], novelty: &[f64]) -> anyhow::Result<Vec<Bred>> {
    let parents: Vec<Policy> = pool.iter().map(|i| i.policy.clone()).collect();
    let weight = g.cfg.ga.lineage_weight;
    let scores = lineage_scores(pool, novelty, weight);
    let offspring = ga::next_generation(&parents, &scores, &g.cfg.ga, g.rng)?;
    Ok(offspring
        .into_iter()
        .map(|o| {
            let copy_of = (!o.mutated).then_some(o.parent);
            let lineage_score = (weight > 0.0).then_some(scores[o.parent]);
            Bred { copy_of, individual: child_of(&pool[o.parent], lineage_score, o.policy, o.origin, g.ids.take()) }
        })
        .collect())
}

/// A member of the next population bred from `parent` (an elite's copy or a
/// tournament winner's child): it carries its parent's score where selection uses
/// the lineage, and its parent's count of RL improvements.
fn child_of(parent: &Individual, lineage_score: Option<f64>, policy: Policy, origin: Origin, id: u64) -> Individual {
    Individual { lineage_score, rl_improvements: parent.rl_improvements, ..Individual::new(policy, origin, id) }
}

/// What elites and tournaments compare (docs/reference.md#lineage-score): (1 - w) x
/// own novelty + w x the parent's score, or the novelty itself where there is no
/// parent score (and exactly it at w = 0). One episode's BC says little about where a
/// policy goes: on Ant-Maze another reset draw moves it as far as another policy
/// would (`sim-pool bc-spread`), so the lineage's episodes are averaged in.
pub fn lineage_scores(pool: &[Individual], novelty: &[f64], weight: f64) -> Vec<f64> {
    pool.iter()
        .zip(novelty)
        .map(|(ind, &own)| match ind.lineage_score {
            Some(parent) if weight > 0.0 => (1.0 - weight) * own + weight * parent,
            _ => own,
        })
        .collect()
}

impl NsGa {
    /// Line 1: a random initial population.
    pub fn initial(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> NsGa {
        NsGa { population: ids.individuals(ga::initial_population(&cfg.ga, rng), Origin::Initial) }
    }

    pub fn from_saved(saved: &SavedPopulation) -> anyhow::Result<NsGa> {
        Ok(NsGa { population: SavedIndividual::restore_all(&saved.population)? })
    }

    pub fn saved(&self) -> SavedPopulation {
        SavedPopulation { population: SavedIndividual::all(&self.population) }
    }
}

impl Method for NsGa {
    type Saved = SavedPopulation;
    type Metrics = GaMetrics;

    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<NsGa> {
        Ok(NsGa::initial(cfg, ids, rng))
    }

    fn restore(_: &RunConfig, saved: SavedPopulation) -> anyhow::Result<NsGa> {
        NsGa::from_saved(&saved)
    }

    fn save(&self) -> SavedPopulation {
        self.saved()
    }

    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<GaMetrics> {
        let Scored { novelty, .. } = score_population(g, &self.population)?;
        g.scored(&novelty);
        self.population = breed(g, &self.population, &novelty)?;
        Ok(GaMetrics {})
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn member(lineage_score: Option<f64>) -> Individual {
        Individual { lineage_score, ..Individual::new(Policy::from_params(vec![0.0; shared::policy::PARAM_COUNT]).unwrap(), Origin::GaChild, 0) }
    }

    #[test]
    fn a_child_carries_its_parent_s_rl_improvements_and_an_improved_policy_one_more() {
        let original = member(None);
        let mut improved = member(None);
        improved.continue_line_of(&original);
        assert_eq!(improved.rl_improvements, 1);
        let child = child_of(&improved, None, improved.policy.clone(), Origin::GaChild, 7);
        assert_eq!((child.rl_improvements, child.id, child.origin), (1, 7, Origin::GaChild));
        let mut again = member(Some(2.0));
        again.continue_line_of(&child);
        assert_eq!((again.rl_improvements, again.lineage_score), (2, None), "the original's lineage score, not its own");
        assert_eq!(child_of(&original, Some(1.5), original.policy.clone(), Origin::Elite, 8).rl_improvements, 0);
    }

    #[test]
    fn lineage_scores_mix_own_novelty_with_the_parent_s_score() {
        let pool = [member(Some(4.0)), member(None), member(Some(0.0))];
        let novelty = [2.0, 3.0, 1.0];
        // Weight 0 is the sources' selection: novelty exactly, whatever the pool holds.
        assert_eq!(lineage_scores(&pool, &novelty, 0.0), novelty);
        // (1 - 0.25) x 2 + 0.25 x 4 = 2.5; no parent score: its own 3; 0.75 x 1 + 0 = 0.75.
        assert_eq!(lineage_scores(&pool, &novelty, 0.25), [2.5, 3.0, 0.75]);
    }
}
