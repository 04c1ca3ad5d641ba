//! NS-RL: the paper's Algorithm 1 (docs/reference.md#ga, #rl-step). NS-GA's
//! generation with the improvement step between scoring and breeding:
//!
//! ```text
//! evaluate the population, novelty against the archive     (lines 4-7)
//! g <- BC of the most novel individual                      (line 14)
//!      (rl.goals = per-policy: g_i <- BC of the i-th most novel;
//!       outward: g_i <- a step beyond i's own BC, away from its neighbours)
//! for each of the k least novel individuals:                (lines 15-30)
//!      (rl.improve = most-novel: the k most novel)
//!   copy it into the actor, train M DDPG steps towards g    (lines 16-27, in a learner)
//!   evaluate the improved policy once                       (line 28)
//!   replace the individual as the preset says               (line 29)
//! next population <- elites + tournaments, mutated          (lines 8-12)
//! ```
//!
//! The learners train on the run's own trajectory slabs; a generation without a
//! learner attached runs as NS-GA and says so in its metrics.

use rand_chacha::ChaCha8Rng;
use shared::config::{Goals, Improve, Replacement, RlStepConfig, RunConfig};
use shared::policy::Policy;
use shared::run_dir::{LearnerDiagnostics, RlMetrics};
use shared::slab::JobKind;

use super::ns_ga::{self, NsGa, SavedPopulation, Scored};
use super::{Generation, Method, PolicyIds};
use crate::checkpoint::Individual;
use crate::learners::{self, LearnRequest};
use crate::novelty::{Archive, Bc, Neighbour, Origin};
use crate::pool::EvalResult;

pub struct NsRl {
    ga: NsGa,
}

/// Which end of the novelty order comes first in [`valid_by_novelty`].
#[derive(Clone, Copy)]
enum Order {
    LeastNovelFirst,
    MostNovelFirst,
}

/// The valid individuals' indices sorted by novelty; equal novelty takes the lower
/// index first either way.
fn valid_by_novelty(novelty: &[f64], valid: &[bool], order: Order) -> Vec<usize> {
    let mut indices: Vec<usize> = (0..novelty.len()).filter(|&i| valid[i]).collect();
    indices.sort_by(|&a, &b| {
        let by_novelty = match order {
            Order::LeastNovelFirst => novelty[a].total_cmp(&novelty[b]),
            Order::MostNovelFirst => novelty[b].total_cmp(&novelty[a]),
        };
        by_novelty.then(a.cmp(&b))
    });
    indices
}

/// Line 15 as `rl.improve` says: the k least novel valid individuals (the sources)
/// or the k most novel, in that order; equal novelty takes the lower index first. An
/// invalid individual is never trained (its weights may be what made it invalid).
pub fn to_improve(rule: Improve, novelty: &[f64], valid: &[bool], k: usize) -> Vec<usize> {
    let order = match rule {
        Improve::LeastNovel => Order::LeastNovelFirst,
        Improve::MostNovel => Order::MostNovelFirst,
    };
    let mut chosen = valid_by_novelty(novelty, valid, order);
    chosen.truncate(k);
    chosen
}

/// Lines 14-15 as the `[rl]` section says: the individuals to improve, indices into
/// the population (the first `population` of the batch), each with its goal. The
/// batch (`batch_*`) is what goals come from: the population, and after it I_{g-1}
/// under the overlapped schedule. None when no evaluation of the batch is valid.
///
/// Line 14's goal is the BC of the most novel valid individual (an invalid one's BC
/// means nothing); equal novelty takes the lower index.
pub fn learn_targets(rl: &RlStepConfig, archive: &Archive, batch_novelty: &[f64], batch_valid: &[bool], batch_bcs: &[Bc], population: usize) -> Option<Vec<(usize, Bc)>> {
    let chosen = to_improve(rl.improve, &batch_novelty[..population], &batch_valid[..population], rl.k);
    let most_novel_first = valid_by_novelty(batch_novelty, batch_valid, Order::MostNovelFirst);
    let &most_novel = most_novel_first.first()?;
    let goals: Vec<Bc> = match rl.goals {
        Goals::MostNovel => vec![batch_bcs[most_novel]; chosen.len()],
        // The i-th chosen towards the i-th most novel valid (the chosen are valid
        // members of the batch, so there are enough).
        Goals::PerPolicy => most_novel_first.iter().take(chosen.len()).map(|&j| batch_bcs[j]).collect(),
        Goals::Outward => chosen.iter().map(|&i| outward_goal(archive, batch_bcs, batch_valid, i, rl.outward_step)).collect(),
    };
    Some(chosen.into_iter().zip(goals).collect())
}

/// [`Goals::Outward`]: the point `step` beyond BC i, away from the mean of its K
/// nearest among the archive and the batch's other valid BCs (the batch has not
/// joined the archive yet); BC i itself when it has no neighbour or sits on their mean.
pub fn outward_goal(archive: &Archive, batch_bcs: &[Bc], batch_valid: &[bool], i: usize, step: f64) -> Bc {
    let bc = batch_bcs[i];
    let k = archive.k();
    let mut near = archive.nearest(bc, k);
    near.extend(batch_bcs.iter().zip(batch_valid).enumerate().filter(|&(j, (_, &valid))| valid && j != i).map(|(_, (&other, _))| Neighbour::new(bc, other)));
    near.sort_by(Neighbour::nearest_first);
    near.truncate(k);
    if near.is_empty() {
        return bc;
    }
    let count = near.len() as f64;
    let mean = [near.iter().map(|n| n.bc[0]).sum::<f64>() / count, near.iter().map(|n| n.bc[1]).sum::<f64>() / count];
    let away = [bc[0] - mean[0], bc[1] - mean[1]];
    let length = away[0].hypot(away[1]);
    if length == 0.0 {
        return bc;
    }
    [bc[0] + step * away[0] / length, bc[1] + step * away[1] / length]
}

/// Line 29: whether an improved policy takes its original's place: the paper keeps
/// it only if it is more novel, the authors' code always (docs/reference.md#presets).
pub fn replaces(rule: Replacement, original_novelty: f64, improved: &EvalResult, improved_novelty: f64) -> bool {
    improved.valid
        && match rule {
            Replacement::Always => true,
            Replacement::IfMoreNovel => improved_novelty > original_novelty,
        }
}

/// Novelty of the improved policies' BCs, as the authors' code scores them
/// (docs/reference.md#novelty): against the archive with this generation's
/// population already in it, one at a time, each seeing the improved ones before it.
/// An invalid evaluation scores 0 and is not seen by the next.
pub fn score_improved(archive: &Archive, generation: u32, population: &[EvalResult], improved: &[EvalResult]) -> anyhow::Result<Vec<f64>> {
    let mut seen = archive.clone();
    let population_bcs: Vec<(Bc, Origin)> = population.iter().filter(|r| r.valid).map(|r| (r.bc, Origin::GaChild)).collect();
    seen.add_all(generation, &population_bcs)?;
    let mut novelty = Vec::with_capacity(improved.len());
    for r in improved {
        if r.valid {
            novelty.push(seen.novelty(r.bc));
            seen.add(r.bc, generation, Origin::RlImproved)?;
        } else {
            novelty.push(0.0);
        }
    }
    Ok(novelty)
}

/// An improved policy back from a learner, evaluated once.
pub struct Candidate {
    /// Index of its original in the population.
    pub index: usize,
    pub individual: Individual,
    pub result: EvalResult,
    pub novelty: f64,
}

/// Line 29 over all candidates: each replaces its original as the preset says; with
/// `select_on_improved_novelty`, the GA then sees the improved policy's novelty.
/// Returns how many replaced theirs.
pub fn apply_replacements(rl: &RlStepConfig, population: &mut [Individual], novelty: &mut [f64], candidates: Vec<Candidate>) -> usize {
    let mut replaced = 0;
    for c in candidates {
        if replaces(rl.replacement, novelty[c.index], &c.result, c.novelty) {
            population[c.index] = c.individual;
            if rl.select_on_improved_novelty {
                novelty[c.index] = c.novelty;
            }
            replaced += 1;
        }
    }
    replaced
}

impl NsRl {
    /// Lines 13-31 for one generation.
    fn improvement_step(&mut self, g: &mut Generation, scored: &Scored, novelty: &mut [f64], descent: &mut Descent) -> anyhow::Result<RlMetrics> {
        let cfg = g.cfg;
        let valid: Vec<bool> = scored.results.iter().map(|r| r.valid).collect();
        let bcs: Vec<Bc> = scored.results.iter().map(|r| r.bc).collect();
        let Some(targets) = learn_targets(&cfg.rl, g.archive, novelty, &valid, &bcs, novelty.len()) else {
            return Ok(skipped("skipped: no valid evaluation to take a goal from"));
        };
        let chosen: Vec<usize> = targets.iter().map(|&(i, _)| i).collect();

        // Lines 16-27, in the learners: copy into the actor, M DDPG steps towards g.
        let population = &self.ga.population;
        let replay_through_job = g.next_sim_job();
        let requests: Vec<LearnRequest> = targets
            .iter()
            .map(|&(i, goal)| LearnRequest {
                policy_id: population[i].id,
                params: population[i].policy.params(),
                goal,
                steps: cfg.ddpg.steps_per_improvement as u32,
                replay_through_job,
            })
            .collect();
        let refused_before = g.refused_results();
        let improved = g.improve(&requests)?;
        let diagnostics = learners::diagnostics(improved.iter().flatten());
        let mut done: Vec<(usize, Individual)> = Vec::new();
        for (&i, imp) in chosen.iter().zip(improved) {
            if let Some(imp) = imp {
                let mut improved = Individual::new(Policy::from_params(imp.params)?, Origin::RlImproved, g.ids.take());
                improved.continue_line_of(&population[i]);
                done.push((i, improved));
            }
        }
        if done.is_empty() {
            return Ok(none_back(g.refused_results() > refused_before));
        }

        let change: Vec<f64> = done.iter().map(|(i, improved)| relative_change(&population[*i].policy, &improved.policy)).collect();

        // Line 28: each improved policy evaluated once; its slab feeds the replay too,
        // its BC joins the archive.
        let individuals: Vec<Individual> = done.iter().map(|(_, ind)| ind.clone()).collect();
        let results = g.evaluate(&individuals, JobKind::Improved)?;
        descent.add(individuals.iter().zip(&results));
        let new_novelty = score_improved(g.archive, g.number, &scored.results, &results)?;
        for (r, &n) in results.iter().zip(&new_novelty) {
            if r.valid {
                g.join(r.bc, Origin::RlImproved, n);
            }
        }

        // Line 29.
        let before: Vec<f64> = done.iter().map(|&(i, _)| novelty[i]).collect();
        let all_came_back = done.len() == chosen.len();
        let candidates = done
            .into_iter()
            .zip(results)
            .zip(&new_novelty)
            .map(|(((index, individual), result), &novelty)| Candidate { index, individual, result, novelty })
            .collect();
        let replaced = apply_replacements(&cfg.rl, &mut self.ga.population, novelty, candidates);
        Ok(ran(&before, &new_novelty, &change, replaced, all_came_back, diagnostics))
    }
}

/// The metrics of a step that did not run, and why.
pub fn skipped(why: &str) -> RlMetrics {
    RlMetrics { rl_step: why.into(), ..Default::default() }
}

/// The metrics of a step none of whose jobs came back with a policy: the learners'
/// results were `refused`, or the learners left.
pub fn none_back(refused: bool) -> RlMetrics {
    skipped(if refused {
        "skipped: the learners' results were refused (non-finite weights), generation ran as NS-GA"
    } else {
        "skipped: the learners left, generation ran as NS-GA"
    })
}

/// The metrics of a step whose improved policies came back (`all` of them, or some)
/// and were evaluated: the originals' novelty `before`, the improved ones' `after`,
/// and each one's [`relative_change`].
pub fn ran(before: &[f64], after: &[f64], change: &[f64], replaced: usize, all: bool, learner: LearnerDiagnostics) -> RlMetrics {
    RlMetrics {
        k_novelty_before: Some(mean(before)),
        k_novelty_after: Some(mean(after)),
        k_weight_change: Some(mean(change)),
        replaced,
        rl_step: if all { "ran" } else { "ran for some: a learner left mid-job" }.into(),
        learner,
        ..Default::default()
    }
}

/// How far the learners moved a policy: |theta' - theta| / |theta| over all its
/// weights, to set beside what one mutation does (the `k_weight_change` metric).
pub fn relative_change(original: &Policy, improved: &Policy) -> f64 {
    let (moved, size) = original.params().iter().zip(improved.params()).fold((0.0, 0.0), |(moved, size), (&a, &b)| {
        let (a, b) = (f64::from(a), f64::from(b));
        (moved + (b - a) * (b - a), size + a * a)
    });
    if size == 0.0 {
        0.0
    } else {
        (moved / size).sqrt()
    }
}

/// How much of a generation's evaluations descend from the learners' work: its
/// `rl_descended` and `closest_rl_improvements` metrics, over the population's
/// evaluations and the improved policies'.
#[derive(Default)]
pub struct Descent {
    evaluated: usize,
    descended: usize,
    /// The goal distance and RL improvements of the evaluation nearest the goal so far.
    closest: Option<(f64, u32)>,
}

impl Descent {
    pub fn add<'a>(&mut self, evaluations: impl IntoIterator<Item = (&'a Individual, &'a EvalResult)>) {
        for (individual, result) in evaluations {
            self.evaluated += 1;
            self.descended += usize::from(individual.rl_improvements > 0);
            if self.closest.is_none_or(|(distance, _)| result.goal_distance < distance) {
                self.closest = Some((result.goal_distance, individual.rl_improvements));
            }
        }
    }

    /// The step's metrics with these two filled in.
    pub fn into_metrics(self, step: RlMetrics) -> RlMetrics {
        RlMetrics {
            rl_descended: if self.evaluated == 0 { 0.0 } else { self.descended as f64 / self.evaluated as f64 },
            closest_rl_improvements: self.closest.map_or(0, |(_, improvements)| improvements),
            ..step
        }
    }
}

/// The skip of a generation with no learner attached.
pub const NO_LEARNER: &str = "skipped: no learner attached, generation ran as NS-GA";

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

impl Method for NsRl {
    type Saved = SavedPopulation;
    type Metrics = RlMetrics;

    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<NsRl> {
        Ok(NsRl { ga: NsGa::initial(cfg, ids, rng) })
    }

    fn restore(_: &RunConfig, saved: SavedPopulation) -> anyhow::Result<NsRl> {
        Ok(NsRl { ga: NsGa::from_saved(&saved)? })
    }

    fn save(&self) -> SavedPopulation {
        self.ga.saved()
    }

    fn progress_note(m: &RlMetrics) -> String {
        match (m.k_novelty_before, m.k_novelty_after) {
            (Some(b), Some(a)) => {
                let mut note = format!(" | k novelty {b:.2} -> {a:.2}, {} replaced, {:.0}% RL-descended", m.replaced, 100.0 * m.rl_descended);
                if let (Some(loss), Some(q)) = (m.learner.critic_loss, m.learner.mean_q) {
                    note += &format!(", critic loss {loss:.3} Q {q:.2}");
                }
                note
            }
            _ => String::new(),
        }
    }

    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<RlMetrics> {
        // Lines 4-7.
        let scored = ns_ga::score_population(g, &self.ga.population)?;
        let mut descent = Descent::default();
        descent.add(self.ga.population.iter().zip(&scored.results));
        let mut novelty = scored.novelty.clone();
        // Lines 13-31.
        let metrics = if g.learners_attached() == 0 {
            skipped(NO_LEARNER)
        } else {
            self.improvement_step(g, &scored, &mut novelty, &mut descent)?
        };
        g.scored(&novelty);
        // Lines 8-12.
        self.ga.population = ns_ga::breed(g, &self.ga.population, &novelty)?;
        Ok(descent.into_metrics(metrics))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    fn result(valid: bool, bc: Bc) -> EvalResult {
        EvalResult { valid, bc, torso_z: 0.5, goal_distance: 10.0, success: false, sim_id: 0, sim_seconds: 0.1 }
    }

    /// A hand-made population of 8 with known novelties; index 5 is invalid.
    fn population() -> (Vec<Individual>, Vec<f64>, Vec<bool>) {
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let pop = (0..8).map(|id| Individual::new(Policy::random(&mut rng), Origin::GaChild, id)).collect();
        //            0    1    2    3    4    5(invalid) 6    7
        let novelty = vec![4.0, 0.5, 9.0, 0.5, 2.0, 0.0, 9.0, 1.0];
        let valid = vec![true, true, true, true, true, false, true, true];
        (pop, novelty, valid)
    }

    #[test]
    fn the_goal_is_the_most_novel_valid_bc() {
        let (_, novelty, valid) = population();
        // BC i at (i, 0), so the goal's x is its individual's index.
        let bcs: Vec<Bc> = (0..8).map(|i| [i as f64, 0.0]).collect();
        let rl = RlStepConfig { k: 1, ..RlStepConfig::for_preset(shared::config::Preset::AuthorsCode) };
        let goal_index = |novelty: &[f64], valid: &[bool]| learn_targets(&rl, &archive_of(&[]), novelty, valid, &bcs, 8).map(|t| t[0].1[0] as usize);
        // 2 and 6 tie at 9.0: the lower index.
        assert_eq!(goal_index(&novelty, &valid), Some(2));
        let mut only_invalid_high = novelty.clone();
        only_invalid_high[5] = 100.0;
        assert_eq!(goal_index(&only_invalid_high, &valid), Some(2), "an invalid individual is never the goal");
        assert_eq!(goal_index(&novelty, &[false; 8]), None);
    }

    #[test]
    fn the_k_least_or_most_novel_valid_are_chosen_in_novelty_order() {
        let (_, novelty, valid) = population();
        // 5 (novelty 0, invalid) is skipped; 1 and 3 tie at 0.5, lower index first.
        assert_eq!(to_improve(Improve::LeastNovel, &novelty, &valid, 3), [1, 3, 7]);
        assert_eq!(to_improve(Improve::LeastNovel, &novelty, &valid, 5), [1, 3, 7, 4, 0]);
        assert_eq!(to_improve(Improve::LeastNovel, &novelty, &valid, 100).len(), 7, "k beyond the valid ones takes them all");
        assert_eq!(to_improve(Improve::MostNovel, &novelty, &valid, 3), [2, 6, 0], "the frontier: 2 and 6 tie at 9.0");
    }

    /// An archive of K = 2 holding `points`.
    fn archive_of(points: &[Bc]) -> Archive {
        let mut archive = Archive::new(&shared::config::NoveltyConfig { k: 2 }).unwrap();
        for &bc in points {
            archive.add(bc, 0, Origin::Initial).unwrap();
        }
        archive
    }

    #[test]
    fn an_outward_goal_lies_a_step_beyond_the_bc_away_from_its_neighbours() {
        // BC 0 at (3, 0); its 2 nearest are the archive's (2, 0) and the batch's (1, 0)
        // (the archive's (-5, 0) is farther; the invalid (3, 1) does not count).
        let archive = archive_of(&[[2.0, 0.0], [-5.0, 0.0]]);
        let bcs = [[3.0, 0.0], [1.0, 0.0], [3.0, 1.0]];
        let valid = [true, true, false];
        assert_eq!(outward_goal(&archive, &bcs, &valid, 0, 4.0), [7.0, 0.0], "mean (1.5, 0): straight on along +x");
        assert_eq!(outward_goal(&archive, &bcs, &valid, 1, 2.0), [-1.0, 0.0], "from (1, 0), away from the archive's (2, 0) and the batch's (3, 0)");
        let corner = archive_of(&[[0.0, 0.0], [2.0, 2.0]]);
        let [x, y] = outward_goal(&corner, &[[2.0, 0.0]], &[true], 0, 2f64.sqrt());
        assert!((x - 3.0).abs() < 1e-12 && (y + 1.0).abs() < 1e-12, "from (2, 0), away from (1, 1): ({x}, {y})");
        let alone = archive_of(&[]);
        assert_eq!(outward_goal(&alone, &[[3.0, 4.0]], &[true], 0, 4.0), [3.0, 4.0], "no neighbour: the BC itself");
        let between = archive_of(&[[1.0, 0.0], [-1.0, 0.0]]);
        assert_eq!(outward_goal(&between, &[[0.0, 0.0]], &[true], 0, 4.0), [0.0, 0.0], "on the neighbours' mean: the BC itself");
    }

    #[test]
    fn learn_targets_pair_the_chosen_with_their_goals() {
        let (_, novelty, valid) = population();
        let bcs: Vec<Bc> = (0..8).map(|i| [i as f64, 0.0]).collect();
        let archive = archive_of(&[]);
        let mut rl = RlStepConfig::for_preset(shared::config::Preset::AuthorsCode);
        rl.k = 2;
        assert_eq!(learn_targets(&rl, &archive, &novelty, &valid, &bcs, 8), Some(vec![(1, bcs[2]), (3, bcs[2])]), "the sources: the least novel, towards the most novel");
        rl.improve = Improve::MostNovel;
        rl.goals = Goals::Outward;
        // The most novel are 2 and 6. 2's nearest valid are 1 and 3, whose mean is 2
        // itself; 6's are 7 and 4 (5 is invalid), mean 5.5, so its goal lies on +x.
        assert_eq!(learn_targets(&rl, &archive, &novelty, &valid, &bcs, 8), Some(vec![(2, bcs[2]), (6, [6.0 + rl.outward_step, 0.0])]));
        assert_eq!(learn_targets(&rl, &archive, &novelty, &[false; 8], &bcs, 8), None);
    }

    #[test]
    fn per_policy_goals_walk_down_the_novelty_order() {
        let (_, novelty, valid) = population();
        // BC i at (i, 0), so a goal's x is its individual's index.
        let bcs: Vec<Bc> = (0..8).map(|i| [i as f64, 0.0]).collect();
        let goals = |rule: Goals, valid: &[bool], k: usize| {
            let rl = RlStepConfig { goals: rule, k, ..RlStepConfig::for_preset(shared::config::Preset::AuthorsCode) };
            learn_targets(&rl, &archive_of(&[]), &novelty, valid, &bcs, 8).map(|t| t.iter().map(|&(_, goal)| goal[0] as usize).collect::<Vec<_>>())
        };
        // Most novel first: 2 and 6 (9.0, lower index first), 0 (4.0), 4 (2.0), 7, 1, 3.
        assert_eq!(goals(Goals::PerPolicy, &valid, 4), Some(vec![2, 6, 0, 4]));
        assert_eq!(goals(Goals::MostNovel, &valid, 3), Some(vec![2, 2, 2]), "the sources' one goal");
        // Only 1 and 6 valid: k = 3 chooses both, each with a goal.
        let only_two = [false, true, false, false, false, false, true, false];
        assert_eq!(goals(Goals::PerPolicy, &only_two, 3), Some(vec![6, 1]));
        assert_eq!(goals(Goals::PerPolicy, &[false; 8], 3), None);
    }

    fn candidates(pop: &[Individual], improved_novelty: &[(usize, f64, bool)]) -> Vec<Candidate> {
        improved_novelty
            .iter()
            .enumerate()
            .map(|(n, &(index, novelty, valid))| Candidate {
                index,
                individual: Individual::new(pop[(index + 1) % pop.len()].policy.clone(), Origin::RlImproved, 100 + n as u64),
                result: result(valid, [n as f64, 0.0]),
                novelty,
            })
            .collect()
    }

    #[test]
    fn the_paper_replaces_only_a_more_novel_improvement() {
        let (mut pop, mut novelty, _) = population();
        let rl = RlStepConfig::for_preset(shared::config::Preset::Paper);
        assert_eq!(rl.replacement, Replacement::IfMoreNovel);
        // 1 improves (0.5 -> 3.0), 3 gets worse (0.5 -> 0.2), 7 improves but its
        // evaluation was invalid, 4 stays equal (2.0 -> 2.0: not more novel).
        let c = candidates(&pop, &[(1, 3.0, true), (3, 0.2, true), (7, 5.0, false), (4, 2.0, true)]);
        let original = pop.clone();
        let replaced = apply_replacements(&rl, &mut pop, &mut novelty, c);
        assert_eq!(replaced, 1);
        assert_eq!(pop[1].id, 100);
        assert_eq!(pop[1].origin, Origin::RlImproved);
        for i in [0, 2, 3, 4, 5, 6, 7] {
            assert_eq!(pop[i], original[i], "individual {i} kept");
        }
        let expected_novelty = if rl.select_on_improved_novelty { 3.0 } else { 0.5 };
        assert_eq!(novelty[1], expected_novelty);
        assert_eq!(novelty[3], 0.5);
    }

    #[test]
    fn the_authors_code_always_replaces() {
        let (mut pop, mut novelty, _) = population();
        let rl = RlStepConfig::for_preset(shared::config::Preset::AuthorsCode);
        assert_eq!(rl.replacement, Replacement::Always);
        let c = candidates(&pop, &[(1, 3.0, true), (3, 0.2, true), (7, 5.0, false)]);
        let replaced = apply_replacements(&rl, &mut pop, &mut novelty, c);
        assert_eq!(replaced, 2, "all valid improvements replace, even a less novel one; an invalid one never");
        assert_eq!((pop[1].id, pop[3].id, pop[7].id), (100, 101, 7));
        let (n1, n3) = if rl.select_on_improved_novelty { (3.0, 0.2) } else { (0.5, 0.5) };
        assert_eq!((novelty[1], novelty[3]), (n1, n3));
    }

    #[test]
    fn the_improved_novelty_feeds_the_ga_only_when_configured() {
        for select in [false, true] {
            let (mut pop, mut novelty, _) = population();
            let rl = RlStepConfig { select_on_improved_novelty: select, replacement: Replacement::Always, ..RlStepConfig::for_preset(shared::config::Preset::Paper) };
            let c = candidates(&pop, &[(1, 7.5, true)]);
            apply_replacements(&rl, &mut pop, &mut novelty, c);
            assert_eq!(novelty[1], if select { 7.5 } else { 0.5 });
        }
    }

    #[test]
    fn improved_policies_see_the_generation_and_the_improved_before_them() {
        let cfg = shared::config::NoveltyConfig { k: 1 };
        let mut archive = Archive::new(&cfg).unwrap();
        archive.add([0.0, 0.0], 0, Origin::Initial).unwrap();
        // The generation's population sits at x = 10 (one of them invalid, at x = 3).
        let population = [result(true, [10.0, 0.0]), result(false, [3.0, 0.0])];
        // First improved at x = 11: nearest is the population's 10 (not the archive's 0).
        // Second at x = 12: nearest is the first improved one (11). Third invalid.
        let improved = [result(true, [11.0, 0.0]), result(true, [12.0, 0.0]), result(false, [50.0, 0.0])];
        let n = score_improved(&archive, 1, &population, &improved).unwrap();
        assert_eq!(n, [1.0, 1.0, 0.0]);
        assert_eq!(archive.len(), 1, "the generation's archive is not changed: its points join with the generation");
    }


    #[test]
    fn relative_change_is_the_norm_of_the_step_over_the_norm_of_the_weights() {
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let original = Policy::random(&mut rng);
        assert_eq!(relative_change(&original, &original), 0.0);
        let scaled = Policy::from_params(original.params().iter().map(|p| p * 1.1).collect()).unwrap();
        assert!((relative_change(&original, &scaled) - 0.1).abs() < 1e-6);
        let mut one = vec![0.0; shared::policy::PARAM_COUNT];
        one[0] = 2.0;
        let (from, to) = (Policy::from_params(one.clone()).unwrap(), Policy::from_params({ one[1] = 1.5; one }).unwrap());
        assert_eq!(relative_change(&from, &to), 0.75);
    }

    #[test]
    fn descent_counts_the_share_descended_and_the_line_nearest_the_goal() {
        let (mut pop, _, _) = population();
        pop[1].rl_improvements = 2;
        pop[4].rl_improvements = 1;
        let mut results: Vec<EvalResult> = (0..pop.len()).map(|_| result(true, [0.0, 0.0])).collect();
        results[4].goal_distance = 3.0;
        results[6].goal_distance = 3.0;
        let mut descent = Descent::default();
        descent.add(pop.iter().zip(&results));
        let m = descent.into_metrics(skipped("why"));
        assert_eq!((m.rl_descended, m.closest_rl_improvements, m.rl_step.as_str()), (0.25, 1, "why"), "ties keep the first");

        // The improved policies count as evaluations too, and the nearest wins.
        let mut descent = Descent::default();
        descent.add(pop.iter().zip(&results));
        let improved = Individual { rl_improvements: 3, ..pop[0].clone() };
        let near = EvalResult { goal_distance: 0.5, ..results[0] };
        descent.add([(&improved, &near)]);
        let m = descent.into_metrics(RlMetrics::default());
        assert_eq!((m.rl_descended, m.closest_rl_improvements), (3.0 / 9.0, 3));
        assert_eq!(Descent::default().into_metrics(RlMetrics::default()).rl_descended, 0.0, "nothing evaluated");
    }
}
