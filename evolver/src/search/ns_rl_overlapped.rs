//! NS-RL with its improvement step overlapped with evaluation (`rl.schedule =
//! "overlapped"`; docs/reference.md#rl-overlap): a steady-state variant of
//! Algorithm 1 in which the learners train while the sims evaluate. Generation g:
//!
//! ```text
//! send the learn jobs of I_{g-1} (kept from g-1); evaluate P_g     (lines 16-27 of g-1, lines 4-6)
//!   as each improved policy comes back, evaluate it once           (line 28 of g-1)
//!   all in one batch: P_g's job ids first, then I_{g-1}'s in request order
//! novelty of every BC against the archive before g                 (line 7)
//! goal <- BC of the most novel valid individual of P_g and I_{g-1} (line 14, for g+1)
//! keep learn jobs for P_g's k least novel valid, towards the goal  (line 15, for g+1)
//! next population <- elites + tournaments over P_g and I_{g-1}     (line 29 becomes this; lines 8-12)
//! ```
//!
//! Generation 0 has no I_{-1}. With no learner attached when a generation starts,
//! its learn jobs are dropped and it runs as NS-GA. `rl.replacement` and
//! `rl.select_on_improved_novelty` do not apply: nothing replaces anything, the
//! improved policies compete in the selection pool.

use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::config::RunConfig;
use shared::run_dir::RlMetrics;

use super::ns_ga::{self, NsGa, SavedPopulation};
use super::ns_rl::{self, learn_targets, NsRl};
use super::{novelty_of, Generation, ImprovedEval, Method, PolicyIds};
use crate::checkpoint::{Individual, SavedIndividual};
use crate::learners::{self, LearnRequest};
use crate::novelty::{Bc, Origin};
use crate::pool::EvalResult;

pub struct NsRlOverlapped {
    ga: NsGa,
    /// Lines 14-15 of the last generation: what the next one sends to the learners.
    pending: Vec<PendingLearn>,
}

/// A learn request kept from one generation to the next.
#[derive(Clone, Debug, PartialEq)]
pub struct PendingLearn {
    /// The individual to improve, as it was in its population.
    pub original: Individual,
    pub goal: Bc,
    pub steps: u32,
    /// The sims' next job id at the end of the generation that asked: its replay is
    /// every episode of that generation and before.
    pub replay_through_job: u64,
    /// The original's novelty in its generation (`k_novelty_before`).
    pub novelty: f64,
}

impl PendingLearn {
    fn request(&self) -> LearnRequest<'_> {
        LearnRequest {
            policy_id: self.original.id,
            params: self.original.policy.params(),
            goal: self.goal,
            steps: self.steps,
            replay_through_job: self.replay_through_job,
        }
    }
}

/// What a checkpoint keeps: the population, and the learn requests the next
/// generation sends (so a resumed run sends the same ones).
#[derive(Serialize, Deserialize)]
pub struct SavedOverlapped {
    #[serde(flatten)]
    pub ga: SavedPopulation,
    pub pending_learn: Vec<SavedLearn>,
}

#[derive(Serialize, Deserialize)]
pub struct SavedLearn {
    original: SavedIndividual,
    goal: Bc,
    steps: u32,
    replay_through_job: u64,
    novelty: f64,
}

impl SavedLearn {
    fn of(p: &PendingLearn) -> SavedLearn {
        SavedLearn { original: SavedIndividual::of(&p.original), goal: p.goal, steps: p.steps, replay_through_job: p.replay_through_job, novelty: p.novelty }
    }

    fn restore(&self) -> anyhow::Result<PendingLearn> {
        Ok(PendingLearn { original: self.original.restore()?, goal: self.goal, steps: self.steps, replay_through_job: self.replay_through_job, novelty: self.novelty })
    }
}

/// How many improved policies made it into the next population unchanged (an
/// elite, or a child mutation left alone): pool indices at or past the
/// population's `n`, each counted once.
pub fn improved_kept(copies: impl IntoIterator<Item = Option<usize>>, n: usize) -> usize {
    let mut kept: Vec<usize> = copies.into_iter().flatten().filter(|&i| i >= n).collect();
    kept.sort_unstable();
    kept.dedup();
    kept.len()
}

impl Method for NsRlOverlapped {
    type Saved = SavedOverlapped;
    type Metrics = RlMetrics;

    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<NsRlOverlapped> {
        Ok(NsRlOverlapped { ga: NsGa::initial(cfg, ids, rng), pending: Vec::new() })
    }

    fn restore(_: &RunConfig, saved: SavedOverlapped) -> anyhow::Result<NsRlOverlapped> {
        let pending = saved.pending_learn.iter().map(SavedLearn::restore).collect::<anyhow::Result<_>>()?;
        Ok(NsRlOverlapped { ga: NsGa::from_saved(&saved.ga)?, pending })
    }

    fn save(&self) -> SavedOverlapped {
        SavedOverlapped { ga: self.ga.saved(), pending_learn: self.pending.iter().map(SavedLearn::of).collect() }
    }

    fn progress_note(m: &RlMetrics) -> String {
        NsRl::progress_note(m)
    }

    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<RlMetrics> {
        let cfg = g.cfg;
        let population = std::mem::take(&mut self.ga.population);
        let n = population.len();
        // Lines 16-27 of generation g-1, in the learners: sent now, beside P_g's
        // evaluation; with no learner to send them to, dropped.
        let pending = std::mem::take(&mut self.pending);
        let skip = match () {
            _ if pending.is_empty() && g.number == 0 => Some("skipped: generation 0 has no improved policies yet; its requests go out with generation 1"),
            _ if pending.is_empty() => Some("skipped: the previous generation had no valid evaluation to take a goal from"),
            _ if g.learners_attached() == 0 => Some(ns_rl::NO_LEARNER),
            _ => None,
        };
        let pending = if skip.is_some() { Vec::new() } else { pending };
        let requests: Vec<LearnRequest> = pending.iter().map(PendingLearn::request).collect();
        let refused_before = g.refused_results();

        // Lines 4-6 with line 28 of g-1: one batch.
        let (results, improved) = g.evaluate_while_improving(&population, &requests)?;
        g.publish_population(&population)?;
        let (mut back, originals): (Vec<ImprovedEval>, Vec<&PendingLearn>) = improved.into_iter().zip(&pending).filter_map(|(i, p)| Some((i?, p))).unzip();
        for (b, p) in back.iter_mut().zip(&originals) {
            b.individual.continue_line_of(&p.original);
        }
        let change: Vec<f64> = back.iter().zip(&originals).map(|(b, p)| ns_rl::relative_change(&p.original.policy, &b.individual.policy)).collect();
        let mut descent = ns_rl::Descent::default();
        descent.add(population.iter().zip(&results));
        descent.add(back.iter().map(|b| (&b.individual, &b.result)));

        // Line 7: every BC of the batch against the archive as it stood before it.
        let improved_results: Vec<EvalResult> = back.iter().map(|b| b.result).collect();
        let novelty = novelty_of(g.archive, &results);
        let improved_novelty = novelty_of(g.archive, &improved_results);
        for ((ind, r), &nov) in population.iter().zip(&results).zip(&novelty) {
            if r.valid {
                g.join(r.bc, ind.origin, nov);
            }
        }
        for (r, &nov) in improved_results.iter().zip(&improved_novelty) {
            if r.valid {
                g.join(r.bc, Origin::RlImproved, nov);
            }
        }

        // The selection pool P_g ∪ I_{g-1}.
        let pool_novelty: Vec<f64> = novelty.iter().chain(&improved_novelty).copied().collect();
        let pool_valid: Vec<bool> = results.iter().chain(&improved_results).map(|r| r.valid).collect();
        g.scored(&pool_novelty);

        // Lines 14-15, for generation g+1: its replay is this whole batch.
        let replay_through_job = g.next_sim_job();
        let steps = cfg.ddpg.steps_per_improvement as u32;
        let batch_bcs: Vec<Bc> = results.iter().chain(&improved_results).map(|r| r.bc).collect();
        // The goals come from P_g and I_{g-1} together; the improved from P_g.
        if let Some(targets) = learn_targets(&cfg.rl, g.archive, &pool_novelty, &pool_valid, &batch_bcs, n) {
            self.pending = targets
                .into_iter()
                .map(|(i, goal)| PendingLearn { original: population[i].clone(), goal, steps, replay_through_job, novelty: novelty[i] })
                .collect();
        }

        // Line 29 becomes: the improved policies join the pool lines 8-12 select from.
        let diagnostics = learners::diagnostics(back.iter().map(|b| &b.training));
        let all_came_back = back.len() == pending.len();
        let pool: Vec<Individual> = population.into_iter().chain(back.into_iter().map(|b| b.individual)).collect();
        let bred = ns_ga::breed_pool(g, &pool, &pool_novelty)?;
        let replaced = improved_kept(bred.iter().map(|b| b.copy_of), n);
        self.ga.population = bred.into_iter().map(|b| b.individual).collect();

        Ok(descent.into_metrics(match skip {
            Some(why) => ns_rl::skipped(why),
            None if originals.is_empty() => ns_rl::none_back(g.refused_results() > refused_before),
            None => {
                let before: Vec<f64> = originals.iter().map(|p| p.novelty).collect();
                ns_rl::ran(&before, &improved_novelty, &change, replaced, all_came_back, diagnostics)
            }
        }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use shared::policy::Policy;

    #[test]
    fn the_goal_comes_from_the_whole_batch_and_the_improved_come_from_the_population() {
        // P_g: 4 individuals (index 1 invalid); I_{g-1}: 2, the first the most novel.
        let batch_novelty = [1.0, 9.0, 0.5, 2.0, 7.0, 0.1];
        let valid = [true, false, true, true, true, true];
        let bcs: Vec<Bc> = (0..6).map(|i| [i as f64, -1.0]).collect();
        let archive = crate::novelty::Archive::new(&shared::config::NoveltyConfig { k: 2 }).unwrap();
        let mut rl = shared::config::RlStepConfig::for_preset(shared::config::Preset::AuthorsCode);
        rl.k = 2;
        let chosen = learn_targets(&rl, &archive, &batch_novelty, &valid, &bcs, 4).unwrap();
        assert_eq!(chosen, [(2, bcs[4]), (0, bcs[4])], "only the population's valid members are improved, least novel first (I_(g-1)'s 0.1 is not one); an improved policy can be the goal, an invalid one never");
        rl.goals = shared::config::Goals::PerPolicy;
        let per_policy = learn_targets(&rl, &archive, &batch_novelty, &valid, &bcs, 4).unwrap();
        assert_eq!(per_policy, [(2, bcs[4]), (0, bcs[3])], "per-policy goals: the batch's most novel valid, then the next");
        assert_eq!(learn_targets(&rl, &archive, &[1.0, 2.0], &[false, false], &bcs[..2], 1), None);
    }

    #[test]
    fn improved_policies_kept_are_counted_once_each() {
        // Population of 4: pool index 4 is kept twice (an elite and an unmutated
        // child), 5 once, 6 is only a mutated child's parent (None), 1 is the population's.
        assert_eq!(improved_kept([Some(4), Some(1), Some(4), None, Some(5)], 4), 2);
        assert_eq!(improved_kept([Some(0), None], 4), 0);
    }

    #[test]
    fn pending_requests_survive_a_checkpoint_exactly() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let original = Individual::new(Policy::random(&mut rng), Origin::GaChild, 41);
        let pending = PendingLearn { original, goal: [0.1 + 0.2, -1.0 / 3.0], steps: 100, replay_through_job: 1234, novelty: std::f64::consts::PI };
        let saved = SavedOverlapped { ga: SavedPopulation { population: Vec::new() }, pending_learn: vec![SavedLearn::of(&pending)] };
        let text = serde_json::to_string(&saved).unwrap();
        let back: SavedOverlapped = serde_json::from_str(&text).unwrap();
        let restored = back.pending_learn[0].restore().unwrap();
        assert_eq!(restored, pending);
        let bits = |p: &PendingLearn| p.original.policy.params().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&restored), bits(&pending));
        assert_eq!(restored.request().replay_through_job, 1234);
    }
}
