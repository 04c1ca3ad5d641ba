//! NS-LC: novelty search with local competition (Lehman & Stanley 2011), the paper's
//! NSGA-II baseline (docs/reference.md#baselines): NSGA-II over two maximised
//! objectives, novelty and local competition (LC), parents and offspring competing
//! for survival. Blocks: [`super::nsga2`] (fronts, crowding, survivors, crowded
//! tournaments), [`super::local_competition`] (LC in both readings),
//! [`super::bounded_variation`] (the authors-code preset's SBX and polynomial
//! mutation); the paper preset mutates as the project's GA does ([`crate::ga`]).
//!
//! ```text
//! generation 0:
//!   0.1 P <- N random policies (paper: genes N(0, 0.3^2); authors-code: uniform in ±bound)
//!   0.2 evaluate each of P once                               (N episodes)
//!   0.3 novelty of P against the archive (empty: 0)
//!   0.4 LC of P (paper: among P itself; authors-code: empty archive, 1)
//!   0.5 rank P by NSGA-II: fronts, crowding                    (the first survival)
//!   0.6 P's BCs join the archive
//! generation t >= 1:
//!   1. Q <- lc.offspring children of crowded binary tournaments over P, varied
//!      (paper: each winner mutated; authors-code: winners crossed in pairs by SBX,
//!      then polynomial mutation, a copy of a parent or of another child mated again)
//!   2. evaluate each of Q once                                (lc.offspring episodes)
//!   3. novelty of Q against the archive as it stood before this generation
//!   4. with rescore_parents (paper): P's novelty re-measured against that archive,
//!      each parent's own entry left out; else (authors-code) kept as evaluated
//!   5. LC of Q, and of P with rescore_parents (paper: neighbours from the archive
//!      and Q; authors-code: the archive)
//!   6. P <- the N best of P ∪ Q by NSGA-II: whole fronts, the split one by
//!      crowding; their ranks and crowding over P ∪ Q drive step 1's tournaments
//!   7. Q's BCs join the archive
//! ```
//!
//! Generation 0 is a generation of its own: it evaluates the initial population and
//! ranks it, and makes no offspring. So G generations evaluate
//! `lc.population + (G - 1) * lc.offspring` episodes: 150 for 3 at the paper's 50 and
//! 50, as pymoo's NSGA-II counts them (its initialisation evaluates and ranks the
//! first population). Every valid BC evaluated joins the archive, as in NS-GA; the
//! metrics' novelty is the evaluated individuals' (Q; P in generation 0). An invalid
//! evaluation scores the lowest of both objectives and joins nothing.
//!
//! What the authors-code preset does with this (as `ns_lc.py` does): the initial
//! population keeps the objectives of generation 0, novelty 0 and the best LC there
//! is (an empty archive), and no offspring dominates it until its 15 nearest archive
//! points all lie within 0.1 of the goal. So the initial parents hold the first front
//! and few offspring survive (`offspring_survived` in metrics.jsonl: 1 of 50 in
//! generations 1 and 2 of seed 1).

use anyhow::Context;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::config::{Competition, LcConfig, RunConfig, Variation};
use shared::json_float::JsonF64;
use shared::policy::{Policy, PARAM_COUNT};
use shared::run_dir::LcMetrics;
use shared::slab::JobKind;

use super::bounded_variation::{self, Bounds};
use super::local_competition;
use super::nsga2::{self, Ranking};
use super::{novelty_of, Generation, Method, PolicyIds};
use crate::checkpoint::{Individual, SavedIndividual};
use crate::novelty::{mean_distance, Archive, Bc, Origin};

/// What an invalid evaluation scores on both objectives: the lowest either takes
/// (novelty and the paper's count are >= 0, the authors' 1 - share is in [0, 1]).
pub const INVALID_SCORE: f64 = 0.0;

/// An evaluated individual and its objectives.
#[derive(Clone, Debug, PartialEq)]
pub struct Member {
    pub individual: Individual,
    /// Final torso (x, y) of its evaluation; means nothing when `valid` is false.
    pub bc: Bc,
    pub valid: bool,
    pub novelty: f64,
    pub lc: f64,
}

impl Member {
    fn objectives(&self) -> [f64; 2] {
        [self.novelty, self.lc]
    }
}

/// Where the search stands between generations.
#[derive(Clone, Debug, PartialEq)]
pub enum NsLc {
    /// Before generation 0: the initial population, not evaluated yet.
    Initial(Vec<Individual>),
    /// The parents, best first, with their ranks and crowding from the survival that
    /// chose them (over parents and offspring together, not re-ranked).
    Ranked { parents: Vec<Member>, ranking: Ranking },
}

fn lc_config(cfg: &RunConfig) -> anyhow::Result<&LcConfig> {
    cfg.lc.as_ref().context("an ns-lc run needs the [lc] section in its config.toml")
}

/// Step 0.1: `n` random policies, drawn as the preset's variation starts its genes.
pub fn initial_policies<R: Rng>(variation: &Variation, n: usize, rng: &mut R) -> anyhow::Result<Vec<Policy>> {
    match *variation {
        Variation::Ga { .. } => Ok((0..n).map(|_| Policy::random(rng)).collect()),
        Variation::Bounded { gene_bound, .. } => {
            let bounds = Bounds::symmetric(gene_bound)?;
            (0..n)
                .map(|_| {
                    let mut genes = vec![0.0; PARAM_COUNT];
                    bounded_variation::uniform_genes(&mut genes, bounds, rng);
                    Policy::from_params(genes)
                })
                .collect()
        }
    }
}

/// Step 1: `n` children of crowded binary tournaments over `parents` (ranked by
/// `ranking`), varied as the preset says.
pub fn offspring<R: Rng>(variation: &Variation, n: usize, parents: &[Member], ranking: &Ranking, rng: &mut R) -> anyhow::Result<Vec<Policy>> {
    anyhow::ensure!(parents.len() == ranking.len(), "{} parents but {} ranked", parents.len(), ranking.len());
    let winner = |rng: &mut R| parents[ranking.tournament(rng)].individual.policy.clone();
    match variation {
        // Lehman & Stanley mutate every offspring; the GA's operator, not its rate.
        Variation::Ga { mutation } => Ok((0..n)
            .map(|_| {
                let mut child = winner(rng);
                mutation.apply(child.params_mut(), rng);
                child
            })
            .collect()),
        // pymoo: two tournaments per mating, SBX makes two children, then every child
        // is mutated; an odd `n` drops the last pair's second child.
        &Variation::Bounded { gene_bound, crossover_prob, crossover_eta, mutation_gene_prob, mutation_eta } => {
            let bounds = Bounds::symmetric(gene_bound)?;
            let mate = |rng: &mut R| {
                let (mut a, mut b) = (winner(rng), winner(rng));
                bounded_variation::simulated_binary_crossover(a.params_mut(), b.params_mut(), bounds, crossover_prob, crossover_eta, rng);
                for child in [&mut a, &mut b] {
                    bounded_variation::polynomial_mutation(child.params_mut(), bounds, mutation_gene_prob, mutation_eta, rng);
                }
                [a, b]
            };
            // ns_lc.py's `eliminate_duplicates=True`: a child equal to a parent or to
            // another child is dropped (a pair not crossed and a child no gene of
            // which was drawn: about 4% of them at the preset's rates) and the
            // missing ones are mated again, at most MATING_ROUNDS times.
            let mut children: Vec<Policy> = Vec::with_capacity(n + 1);
            for _ in 0..MATING_ROUNDS {
                if children.len() >= n {
                    break;
                }
                for _ in 0..(n - children.len()).div_ceil(2) {
                    for child in mate(rng) {
                        if parents.iter().all(|p| p.individual.policy != child) && !children.contains(&child) {
                            children.push(child);
                        }
                    }
                }
            }
            // pymoo then goes on with fewer offspring; a generation here evaluates
            // `n`, so settings that make only copies (no crossover, no mutation) get copies.
            while children.len() < n {
                children.extend(mate(rng));
            }
            children.truncate(n);
            Ok(children)
        }
    }
}

/// How often pymoo mates again for offspring lost to duplicate elimination
/// (`Mating`'s `n_max_iterations`).
pub const MATING_ROUNDS: usize = 100;

/// Step 4: a parent's novelty against the archive it is already in: the mean
/// distance to its K nearest archive points with one copy of its own BC left out,
/// as an offspring, not yet archived, never meets itself. Otherwise every parent
/// would count itself at distance 0 and lose to offspring as novel as it is.
pub fn parent_novelty(archive: &Archive, bc: Bc) -> anyhow::Result<f64> {
    let k = archive.k();
    let mut near = archive.nearest(bc, k + 1);
    let own = near.iter().position(|n| n.bc == bc).with_context(|| format!("parent BC {bc:?} is not in the archive"))?;
    near.remove(own);
    near.truncate(k);
    Ok(if near.is_empty() { 0.0 } else { mean_distance(&near) })
}

/// Steps 0.4 and 5: the local competition of each valid member of `members`; an
/// invalid one scores [`INVALID_SCORE`]. `unarchived`: the generation's valid BCs
/// not yet in the archive (the paper's reading counts them as neighbours).
pub fn set_local_competition(competition: &Competition, archive: &Archive, unarchived: &[Bc], goal: [f64; 2], members: &mut [Member]) -> anyhow::Result<()> {
    let mut scores = local_competition::scores(competition, archive, unarchived, &valid_bcs(members), goal)?.into_iter();
    for m in members {
        m.lc = if m.valid { scores.next().expect("a score per valid member") } else { INVALID_SCORE };
    }
    Ok(())
}

/// The valid BCs of `members`.
fn valid_bcs(members: &[Member]) -> Vec<Bc> {
    members.iter().filter(|m| m.valid).map(|m| m.bc).collect()
}

/// Steps 0.5 and 6: the `n` best of `pool` (parents first, then this generation's
/// evaluated individuals, `evaluated` of them at its end) by NSGA-II, best first,
/// with their ranks and crowding over the pool; and what the metrics say of it.
pub fn survive(pool: Vec<Member>, evaluated: usize, n: usize) -> anyhow::Result<(Vec<Member>, Ranking, LcMetrics)> {
    let points: Vec<[f64; 2]> = pool.iter().map(Member::objectives).collect();
    let (survivors, ranking) = nsga2::select_survivors(&points, n)?;
    let whole = Ranking::of(&points)?;
    let first_new = pool.len() - evaluated;
    let new_lc: Vec<f64> = pool[first_new..].iter().map(|m| m.lc).collect();
    let metrics = LcMetrics {
        fronts: whole.rank.iter().max().map_or(0, |&r| r + 1),
        first_front: whole.rank.iter().filter(|&&r| r == 0).count(),
        mean_lc: new_lc.iter().sum::<f64>() / new_lc.len().max(1) as f64,
        best_lc: new_lc.iter().copied().fold(INVALID_SCORE, f64::max),
        offspring_survived: survivors.iter().filter(|&&i| i >= first_new).count(),
    };
    let mut pool: Vec<Option<Member>> = pool.into_iter().map(Some).collect();
    let parents = survivors.iter().map(|&i| pool[i].take().expect("survivors are distinct")).collect();
    Ok((parents, ranking, metrics))
}

/// Steps 0.2-0.3 and 2-3: each individual evaluated once, its novelty against the
/// archive as it stood before this generation; LC still to come.
fn evaluate(g: &mut Generation, individuals: Vec<Individual>) -> anyhow::Result<Vec<Member>> {
    let results = g.evaluate(&individuals, JobKind::Population)?;
    g.publish_population(&individuals)?;
    let novelty = novelty_of(g.archive, &results);
    Ok(individuals
        .into_iter()
        .zip(results)
        .zip(novelty)
        .map(|((individual, r), novelty)| Member { individual, bc: r.bc, valid: r.valid, novelty, lc: INVALID_SCORE })
        .collect())
}

/// Steps 0.6 and 7: the evaluated individuals' valid BCs join the archive; their
/// novelty is what the generation scored.
fn join_evaluated(g: &mut Generation, evaluated: &[Member]) {
    for m in evaluated.iter().filter(|m| m.valid) {
        g.join(m.bc, m.individual.origin, m.novelty);
    }
    g.scored(&evaluated.iter().map(|m| m.novelty).collect::<Vec<_>>());
}

/// A parent as a checkpoint holds it: genes exactly, its evaluation, objectives,
/// rank and crowding (infinite at a front's ends: [`JsonF64`] keeps it).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedParent {
    #[serde(flatten)]
    pub individual: SavedIndividual,
    pub bc: [JsonF64; 2],
    pub valid: bool,
    pub novelty: JsonF64,
    pub lc: JsonF64,
    pub rank: usize,
    pub crowding: JsonF64,
}

/// What a checkpoint keeps of NS-LC: the population (before generation 0 the initial
/// one, `parents` empty), or the ranked parents.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedLc {
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub initial: Vec<SavedIndividual>,
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub parents: Vec<SavedParent>,
}

impl Method for NsLc {
    type Saved = SavedLc;
    type Metrics = LcMetrics;

    /// Step 0.1.
    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<NsLc> {
        let lc = lc_config(cfg)?;
        Ok(NsLc::Initial(ids.individuals(initial_policies(&lc.variation, lc.population, rng)?, Origin::Initial)))
    }

    fn restore(cfg: &RunConfig, saved: SavedLc) -> anyhow::Result<NsLc> {
        let n = lc_config(cfg)?.population;
        let state = match (saved.initial.is_empty(), saved.parents.is_empty()) {
            (false, true) => NsLc::Initial(SavedIndividual::restore_all(&saved.initial)?),
            (true, false) => {
                let parents = saved
                    .parents
                    .iter()
                    .map(|p| {
                        Ok(Member {
                            individual: p.individual.restore()?,
                            bc: p.bc.map(|v| v.0),
                            valid: p.valid,
                            novelty: p.novelty.0,
                            lc: p.lc.0,
                        })
                    })
                    .collect::<anyhow::Result<Vec<Member>>>()?;
                let ranking = Ranking { rank: saved.parents.iter().map(|p| p.rank).collect(), crowding: saved.parents.iter().map(|p| p.crowding.0).collect() };
                NsLc::Ranked { parents, ranking }
            }
            _ => anyhow::bail!("the checkpoint's NS-LC state holds {} initial individuals and {} parents: exactly one of them must be there", saved.initial.len(), saved.parents.len()),
        };
        let held = match &state {
            NsLc::Initial(p) => p.len(),
            NsLc::Ranked { parents, .. } => parents.len(),
        };
        anyhow::ensure!(held == n, "the checkpoint holds {held} individuals, lc.population = {n}");
        Ok(state)
    }

    fn save(&self) -> SavedLc {
        match self {
            NsLc::Initial(population) => SavedLc { initial: SavedIndividual::all(population), parents: Vec::new() },
            NsLc::Ranked { parents, ranking } => SavedLc {
                initial: Vec::new(),
                parents: parents
                    .iter()
                    .enumerate()
                    .map(|(i, m)| SavedParent {
                        individual: SavedIndividual::of(&m.individual),
                        bc: m.bc.map(JsonF64),
                        valid: m.valid,
                        novelty: JsonF64(m.novelty),
                        lc: JsonF64(m.lc),
                        rank: ranking.rank[i],
                        crowding: JsonF64(ranking.crowding[i]),
                    })
                    .collect(),
            },
        }
    }

    fn progress_note(m: &LcMetrics) -> String {
        format!(" | fronts {} (first {}), lc mean {:.2}, {} new kept", m.fronts, m.first_front, m.mean_lc, m.offspring_survived)
    }

    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<LcMetrics> {
        let lc = lc_config(g.cfg)?;
        let goal = g.cfg.run.env_spec().goal;
        let (pool, evaluated) = match self {
            NsLc::Initial(population) => {
                // 0.2-0.3.
                let mut pool = evaluate(g, population.clone())?;
                // 0.4: the population is all unarchived.
                let unarchived = valid_bcs(&pool);
                set_local_competition(&lc.competition, g.archive, &unarchived, goal, &mut pool)?;
                let evaluated = pool.len();
                (pool, evaluated)
            }
            NsLc::Ranked { parents, ranking } => {
                // 1.
                let children = offspring(&lc.variation, lc.offspring, parents, ranking, g.rng)?;
                let children = g.ids.individuals(children, Origin::GaChild);
                // 2-3.
                let mut children = evaluate(g, children)?;
                let unarchived = valid_bcs(&children);
                let mut parents = parents.clone();
                if lc.rescore_parents {
                    // 4-5 for the parents (the paper's LC leaves a parent's own
                    // entry out too; the authors' share, under this setting, counts it).
                    for p in parents.iter_mut().filter(|p| p.valid) {
                        p.novelty = parent_novelty(g.archive, p.bc)?;
                    }
                    set_local_competition(&lc.competition, g.archive, &unarchived, goal, &mut parents)?;
                }
                // 5 for the offspring.
                set_local_competition(&lc.competition, g.archive, &unarchived, goal, &mut children)?;
                let evaluated = children.len();
                parents.append(&mut children);
                (parents, evaluated)
            }
        };
        // 0.6 / 7 (the archive grows once the generation is complete).
        join_evaluated(g, &pool[pool.len() - evaluated..]);
        // 0.5 / 6.
        let (parents, ranking, metrics) = survive(pool, evaluated, lc.population)?;
        *self = NsLc::Ranked { parents, ranking };
        Ok(metrics)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use shared::config::{Mutation, NoveltyConfig, Preset};

    const INF: f64 = f64::INFINITY;

    fn member(id: u64, bc: Bc, valid: bool, novelty: f64, lc: f64) -> Member {
        let mut rng = ChaCha8Rng::seed_from_u64(id);
        Member { individual: Individual::new(Policy::random(&mut rng), Origin::GaChild, id), bc, valid, novelty, lc }
    }

    fn archive_of(points: &[Bc], k: usize) -> Archive {
        let mut a = Archive::new(&NoveltyConfig { k }).unwrap();
        a.add_all(0, &points.iter().map(|&bc| (bc, Origin::Initial)).collect::<Vec<_>>()).unwrap();
        a
    }

    #[test]
    fn a_parent_does_not_count_itself() {
        // Parent P at (0, 0); others at distance 1, 2, 3, 4.
        let p = [0.0, 0.0];
        let archive = archive_of(&[[1.0, 0.0], p, [0.0, 2.0], [-3.0, 0.0], [0.0, -4.0]], 2);
        // Its 2 nearest without itself: 1 and 2. With itself it would be (0 + 1) / 2.
        assert_eq!(parent_novelty(&archive, p).unwrap(), 1.5);
        assert_eq!(archive.novelty(p), 0.5);
        // A duplicate of P elsewhere in the archive is another point: it counts.
        let twice = archive_of(&[p, [1.0, 0.0], p, [0.0, 2.0]], 2);
        assert_eq!(parent_novelty(&twice, p).unwrap(), 0.5);
        // Alone in the archive: nothing else, 0; not in it at all: refused.
        assert_eq!(parent_novelty(&archive_of(&[p], 15), p).unwrap(), 0.0);
        assert!(parent_novelty(&archive, [9.0, 9.0]).unwrap_err().to_string().contains("not in the archive"));
    }

    #[test]
    fn invalid_members_score_the_lowest_lc() {
        let goal = [0.0, 16.0];
        // Two valid at (0, 10) and (0, 14), one invalid whose BC would look fit.
        let mut members = vec![member(0, [0.0, 10.0], true, 1.0, 9.0), member(1, [0.0, 16.0], false, 1.0, 9.0), member(2, [0.0, 14.0], true, 1.0, 9.0)];
        let unarchived = valid_bcs(&members);
        assert_eq!(unarchived, vec![[0.0, 10.0], [0.0, 14.0]]);
        let empty = archive_of(&[], 15);
        set_local_competition(&Competition::Paper { k: 15 }, &empty, &unarchived, goal, &mut members).unwrap();
        // (0, 14) is fitter than its one neighbour, (0, 10) than none.
        assert_eq!(members.iter().map(|m| m.lc).collect::<Vec<_>>(), vec![0.0, INVALID_SCORE, 1.0]);
        let competition = Competition::AuthorsCode { k: 2, goal_radius: 3.0 };
        let archive = archive_of(&[[0.0, 15.0], [0.0, 5.0]], 15);
        set_local_competition(&competition, &archive, &[], goal, &mut members).unwrap();
        // Both valid ones see both archive points, one far: 1 - 1/2.
        assert_eq!(members.iter().map(|m| m.lc).collect::<Vec<_>>(), vec![0.5, INVALID_SCORE, 0.5]);
    }

    #[test]
    fn survival_keeps_the_best_fronts_and_reports_them() {
        // Parents 0-2, offspring 3-5 (objectives: novelty, lc).
        let pool = vec![
            member(0, [0.0; 2], true, 1.0, 1.0), // F2 (dominated by 3)
            member(1, [0.0; 2], true, 3.0, 0.0), // F1
            member(2, [0.0; 2], true, 0.5, 0.5), // F3
            member(3, [0.0; 2], true, 2.0, 2.0), // F1
            member(4, [0.0; 2], false, 0.0, 0.0), // F4
            member(5, [0.0; 2], true, 0.0, 3.0), // F1
        ];
        let (parents, ranking, m) = survive(pool, 3, 3).unwrap();
        // F1 whole; crowding: 1 and 5 are the ends, 3 in between.
        assert_eq!(parents.iter().map(|p| p.individual.id).collect::<Vec<_>>(), vec![1, 5, 3]);
        assert_eq!(ranking.rank, vec![0, 0, 0]);
        assert_eq!(ranking.crowding, vec![INF, INF, 2.0]);
        assert_eq!((m.fronts, m.first_front, m.offspring_survived), (4, 3, 2));
        assert_eq!((m.mean_lc, m.best_lc), (5.0 / 3.0, 3.0));
        // Generation 0: everything is new and kept.
        let pool = vec![member(0, [0.0; 2], true, 0.0, 1.0), member(1, [0.0; 2], true, 0.0, 0.0)];
        let (parents, ranking, m) = survive(pool, 2, 2).unwrap();
        assert_eq!(parents.iter().map(|p| p.individual.id).collect::<Vec<_>>(), vec![0, 1]);
        assert_eq!(ranking.rank, vec![0, 1]);
        assert_eq!((m.fronts, m.first_front, m.offspring_survived), (2, 1, 2));
    }

    /// `n` parents of novelty 0, 1, ..., each a front of its own.
    fn ranked(n: usize) -> (Vec<Member>, Ranking) {
        let parents: Vec<Member> = (0..n as u64).map(|i| member(i, [0.0; 2], true, i as f64, 0.0)).collect();
        let ranking = Ranking::of(&parents.iter().map(Member::objectives).collect::<Vec<_>>()).unwrap();
        (parents, ranking)
    }

    #[test]
    fn paper_offspring_are_mutated_tournament_winners() {
        let mut rng = ChaCha8Rng::seed_from_u64(61);
        let (parents, ranking) = ranked(6);
        // Without noise a child is its winner; the most novel (a front of its own) wins most.
        let copy = Variation::Ga { mutation: Mutation::Additive { sigma: 0.0 } };
        let mut wins = [0usize; 6];
        for child in offspring(&copy, 3_000, &parents, &ranking, &mut rng).unwrap() {
            let i = parents.iter().position(|p| p.individual.policy == child).expect("a copy of a parent");
            wins[i] += 1;
        }
        // Binary tournament with replacement over 6 distinct ranks: P(best) = 11/36.
        assert!(wins[5] > wins[0] && (wins[5] as f64 / 3_000.0 - 11.0 / 36.0).abs() < 0.03, "{wins:?}");
        let paper = LcConfig::for_preset(Preset::Paper).variation;
        let children = offspring(&paper, 7, &parents, &ranking, &mut rng).unwrap();
        assert_eq!(children.len(), 7);
        assert!(children.iter().all(|c| parents.iter().all(|p| p.individual.policy != *c)), "every child is mutated");
    }

    #[test]
    fn authors_offspring_stay_in_the_box_and_come_in_any_number() {
        let variation = LcConfig::for_preset(Preset::AuthorsCode).variation;
        let Variation::Bounded { gene_bound, .. } = variation else { panic!("authors-code varies in a box") };
        let mut rng = ChaCha8Rng::seed_from_u64(62);
        let initial = initial_policies(&variation, 4, &mut rng).unwrap();
        assert!(initial.iter().all(|p| p.params().iter().all(|g| g.abs() <= gene_bound as f32)));
        // Uniform in the box: genes far beyond the GA's N(0, 0.3^2).
        assert!(initial[0].params().iter().filter(|g| g.abs() > 1_000.0).count() > PARAM_COUNT / 2);
        let (mut parents, ranking) = ranked(4);
        for (p, policy) in parents.iter_mut().zip(initial) {
            p.individual.policy = policy;
        }
        for n in [1, 2, 7] {
            let children = offspring(&variation, n, &parents, &ranking, &mut rng).unwrap();
            assert_eq!(children.len(), n);
            assert!(children.iter().all(|c| c.params().iter().all(|g| g.abs() <= gene_bound as f32)));
        }
        let again = |seed| offspring(&variation, 5, &parents, &ranking, &mut ChaCha8Rng::seed_from_u64(seed)).unwrap();
        assert_eq!(again(3), again(3));
        assert_ne!(again(3), again(4));
    }

    #[test]
    fn authors_offspring_are_never_copies_unless_nothing_else_can_come() {
        let mut rng = ChaCha8Rng::seed_from_u64(63);
        let (mut parents, ranking) = ranked(4);
        let bounded = |crossover_prob: f64, mutation_gene_prob: f64| Variation::Bounded {
            gene_bound: 10.0,
            crossover_prob,
            crossover_eta: 15.0,
            mutation_gene_prob,
            mutation_eta: 20.0,
        };
        for (p, policy) in parents.iter_mut().zip(initial_policies(&bounded(0.0, 0.0), 4, &mut rng).unwrap()) {
            p.individual.policy = policy;
        }
        // No crossover, a gene drawn once in 20,000: nearly every mated child is a
        // parent's copy, yet all 9 children are new and distinct.
        let children = offspring(&bounded(0.0, 5e-5), 9, &parents, &ranking, &mut rng).unwrap();
        assert_eq!(children.len(), 9);
        for (i, c) in children.iter().enumerate() {
            assert!(parents.iter().all(|p| p.individual.policy != *c), "child {i} is a parent's copy");
            assert!(children[..i].iter().all(|o| o != c), "child {i} repeats an earlier one");
        }
        // Nothing but copies can come: copies, after MATING_ROUNDS tries.
        let copies = offspring(&bounded(0.0, 0.0), 3, &parents, &ranking, &mut rng).unwrap();
        assert_eq!(copies.len(), 3);
        assert!(copies.iter().all(|c| parents.iter().any(|p| p.individual.policy == *c)));
    }

    #[test]
    fn a_checkpoint_restores_the_state_exactly() {
        let mut cfg = RunConfig::from_preset(
            shared::config::RunSection {
                run_id: "0000abcd".into(),
                env: shared::env::EnvName::AntMaze,
                algo: shared::config::Algo::NsLc,
                preset: String::new(),
                seed: 1,
                generations: 3,
                success_threshold: 5.0,
                stop_at_goal: true,
                checkpoint_every: 1,
            },
            Preset::Paper,
        );
        cfg.lc.as_mut().unwrap().population = 3;
        let mut ids = PolicyIds { next: 0 };
        let fresh = NsLc::fresh(&cfg, &mut ids, &mut ChaCha8Rng::seed_from_u64(5)).unwrap();
        let through_json = |s: &NsLc| -> NsLc {
            let json = serde_json::to_string(&s.save()).unwrap();
            NsLc::restore(&cfg, serde_json::from_str(&json).unwrap()).unwrap()
        };
        assert_eq!(through_json(&fresh), fresh);
        let NsLc::Initial(initial) = &fresh else { panic!("fresh is initial") };
        let parents: Vec<Member> = initial
            .iter()
            .zip([(true, 0.1 + 0.2, 3.0), (false, INVALID_SCORE, INVALID_SCORE), (true, 1e-300, 7.0)])
            .map(|(ind, (valid, novelty, lc))| Member { individual: ind.clone(), bc: [0.1 + 0.7, -3.3], valid, novelty, lc })
            .collect();
        let ranking = Ranking { rank: vec![0, 2, 0], crowding: vec![INF, INF, 0.3] };
        let ranked = NsLc::Ranked { parents, ranking };
        assert_eq!(through_json(&ranked), ranked);
        // Bit for bit (PartialEq on f64 would pass 0.0 == -0.0).
        assert_eq!(serde_json::to_string(&through_json(&ranked).save()).unwrap(), serde_json::to_string(&ranked.save()).unwrap());

        cfg.lc.as_mut().unwrap().population = 4;
        let err = NsLc::restore(&cfg, ranked.save()).unwrap_err().to_string();
        assert!(err.contains("lc.population = 4"), "{err}");
        let err = NsLc::restore(&cfg, SavedLc { initial: Vec::new(), parents: Vec::new() }).unwrap_err().to_string();
        assert!(err.contains("exactly one"), "{err}");
    }
}
