//! NS-ES: novelty search with evolution strategies (Conti et al. 2018, NS-ES;
//! docs/reference.md#baselines). A meta-population of M policies, each with its own
//! optimiser; each generation one of them, picked by novelty, climbs the novelty
//! gradient that 2n mirrored perturbations of it estimate. The building blocks are
//! `search::es`; this file is the generation.
//!
//! ```text
//! generation 0 only:
//!   S0  evaluate each of the M initial policies once; their BCs join the archive
//! each generation:
//!   S1  measure each member: re-evaluate it (paper) | take its stored BC (authors-code);
//!       its novelty against the archive
//!   S2  parent m <- member i with probability novelty_i / sum(novelty)
//!   S3  eps_1..eps_n ~ N(0, I)
//!   S4  evaluate theta_m + sigma eps_i and theta_m - sigma eps_i; novelty of each BC
//!   S5  shape the 2n novelty values: centred ranks (paper) | raw (authors-code)
//!   S6  g = sum_i (s_i+ - s_i-) eps_i / 2n
//!   S7  theta_m <- one optimiser step up g (Adam, L2 inside it)
//!   S8  evaluate the updated theta_m once: its BC is the member's stored BC
//!   S9  join the archive: theta_m's BC (paper) | the 2n perturbations' BCs (authors-code)
//! ```
//!
//! Where the two sources are read here:
//! - **S0.** Both put the initial members' BCs in the archive before the first
//!   perturbation is scored (`nses.py` `add_to_novelty_archive`, `ns_es.py`
//!   `archive.initialize`). The loop grows the archive only once a generation is
//!   scored, so generation 0 scores S1-S9 against its archive plus these BCs (an
//!   archive with nothing in it would give every perturbation novelty 0: no gradient,
//!   a wasted generation). Their rows in archive.csv carry the novelty S1 measured.
//!   `ns_es.py` runs each initial policy twice (once to store its BC, once for the
//!   archive); one episode is one BC here, so once.
//! - **S1-S2.** `nses.py` re-evaluates every member after each step and picks the next
//!   parent from those BCs, which do not join the archive; here that happens at the start
//!   of the generation that uses the pick, against the same archive. Under `paper`
//!   generation 0's S0 episodes are its S1: Conti's first parent is simply member 0,
//!   `ns_es.py` picks by novelty from the first generation, and both presets do so here.
//! - **Novelty.** `authors-code` averages squared distances over the K nearest
//!   (`es.distance`), everywhere in this method: S1, S4, S8 and archive.csv's column.
//! - **Invalid evaluations** (a slab that failed its check, non-finite weights) score
//!   novelty 0, as in every method; a member whose last evaluation was invalid has no
//!   stored BC (novelty 0: picked only when every member has 0).
//! - **Initial genes** are the project's `Policy::random`, N(0, 0.3^2), in both presets.
//!   `ns_es.py` draws weights N(0, 1) with zero biases, but it also normalises the
//!   observations with running statistics, which the project's policy (shared with the
//!   other methods) does not; its scale does not carry over without them.
//!
//! Episodes (every one is counted in metrics.jsonl; `EsConfig::episodes_in`):
//! - `paper`: 2n + 1 + M a generation, 106 at n = 50, M = 5 (100 perturbations, the
//!   updated parent, 5 re-evaluations; generation 0's 5 are the initial evaluation).
//! - `authors-code`: 2n + 1 a generation, 101 at n = 50, plus M = 3 in generation 0.
//!
//! Table 1 counts 100 episodes a generation for NS-ES (its episodes are exactly 100x its
//! generations): only the perturbations. Its generation counts compare with ours
//! directly; our episode counts are 6% (`paper`) or 1% (`authors-code`) above the
//! paper's for the same generations.
//!
//! Every episode is a `JobKind::Population` job: no learner trains on them, and the
//! kind only separates the GA's evaluations from NS-RL's improved policies.

use std::borrow::Cow;

use anyhow::Context;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::config::{ArchiveJoin, EsConfig, MetaNovelty, NoveltyDistance, RunConfig};
use shared::json_float::JsonF64;
use shared::policy::{Policy, PARAM_COUNT};
use shared::run_dir::EsMetrics;
use shared::slab::JobKind;

use super::es::{self, MirroredNoise, OptimizerState};
use super::{Generation, Method, PolicyIds};
use crate::checkpoint::{Individual, SavedIndividual};
use crate::novelty::{Archive, Bc, Origin};
use crate::pool::EvalResult;

/// One member of the meta-population.
#[derive(Clone, Debug, PartialEq)]
pub struct Member {
    pub individual: Individual,
    /// Its own Adam moments and step count: both sources keep one optimiser per member.
    pub optimizer: OptimizerState,
    /// The BC of its latest evaluation; `None` before the first and after an invalid one.
    pub bc: Option<Bc>,
}

#[derive(Clone, Debug, PartialEq)]
pub struct NsEs {
    pub members: Vec<Member>,
}

/// What a checkpoint keeps of NS-ES: every member exactly (genes as JsonF32 by
/// `SavedIndividual`, Adam moments as bit patterns, BCs as JsonF64).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedMetaPopulation {
    pub meta_population: Vec<SavedMember>,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedMember {
    policy: SavedIndividual,
    optimizer: OptimizerState,
    bc: Option<[JsonF64; 2]>,
}

fn es_config(cfg: &RunConfig) -> anyhow::Result<&EsConfig> {
    cfg.es.as_ref().context("an ns-es run needs its [es] section")
}

/// Novelty of each result's BC under `distance`; an invalid evaluation gets 0, as
/// every method gives it (`search::novelty_of`).
pub fn novelty_of(archive: &Archive, results: &[EvalResult], distance: NoveltyDistance) -> Vec<f64> {
    results.iter().map(|r| if r.valid { archive.novelty_with(r.bc, distance) } else { 0.0 }).collect()
}

/// S0/S1: whether this generation evaluates the meta-population before the pick: the
/// initial evaluation in generation 0, the re-evaluation under `paper` in every one.
pub fn evaluates_members(generation: u32, meta_novelty: MetaNovelty) -> bool {
    generation == 0 || meta_novelty == MetaNovelty::ReEvaluate
}

/// S1: the members' novelty from their stored BCs (just refreshed when re-evaluated);
/// a member without one gets 0.
pub fn member_novelty(members: &[Member], archive: &Archive, distance: NoveltyDistance) -> Vec<f64> {
    members.iter().map(|m| m.bc.map_or(0.0, |bc| archive.novelty_with(bc, distance))).collect()
}

/// S0: the archive generation 0 scores against: the one before it plus the initial
/// members' valid BCs (which join the real one when the generation is done).
pub fn with_initial_bcs(archive: &Archive, generation: u32, members: &[Member]) -> anyhow::Result<Archive> {
    let mut grown = archive.clone();
    let points: Vec<(Bc, Origin)> = members.iter().filter_map(|m| m.bc).map(|bc| (bc, Origin::Initial)).collect();
    grown.add_all(generation, &points)?;
    Ok(grown)
}

/// S9: the BCs that join the archive, with the novelty each scored: the updated
/// parent's (Conti) or every perturbation's (the authors' code); never an invalid one.
pub fn archive_joins(join: ArchiveJoin, perturbations: &[EvalResult], novelty: &[f64], updated: &EvalResult, updated_novelty: f64) -> Vec<(Bc, Origin, f64)> {
    match join {
        ArchiveJoin::ParentOnly => [(updated, updated_novelty)].into_iter().filter(|(r, _)| r.valid).map(|(r, n)| (r.bc, Origin::EsUpdate, n)).collect(),
        ArchiveJoin::AllPerturbations => {
            perturbations.iter().zip(novelty).filter(|(r, _)| r.valid).map(|(r, &n)| (r.bc, Origin::EsPerturbation, n)).collect()
        }
    }
}

fn stored_bc(r: &EvalResult) -> Option<Bc> {
    r.valid.then_some(r.bc)
}

fn distance_between(a: &[f32], b: &[f32]) -> f64 {
    a.iter().zip(b).map(|(&x, &y)| (x as f64 - y as f64).powi(2)).sum::<f64>().sqrt()
}

impl NsEs {
    pub fn saved(&self) -> SavedMetaPopulation {
        SavedMetaPopulation {
            meta_population: self
                .members
                .iter()
                .map(|m| SavedMember { policy: SavedIndividual::of(&m.individual), optimizer: m.optimizer.clone(), bc: m.bc.map(|bc| bc.map(JsonF64)) })
                .collect(),
        }
    }

    pub fn from_saved(es: &EsConfig, saved: &SavedMetaPopulation) -> anyhow::Result<NsEs> {
        anyhow::ensure!(
            saved.meta_population.len() == es.meta_population,
            "the checkpoint holds {} meta-population members, es.meta_population is {}",
            saved.meta_population.len(),
            es.meta_population
        );
        let members = saved
            .meta_population
            .iter()
            .map(|m| Ok(Member { individual: m.policy.restore()?, optimizer: m.optimizer.clone(), bc: m.bc.map(|bc| bc.map(|v| v.0)) }))
            .collect::<anyhow::Result<_>>()?;
        Ok(NsEs { members })
    }

    fn individuals(&self) -> Vec<Individual> {
        self.members.iter().map(|m| m.individual.clone()).collect()
    }
}

impl Method for NsEs {
    type Saved = SavedMetaPopulation;
    type Metrics = EsMetrics;

    /// M random policies, each with a fresh optimiser and no BC yet.
    fn fresh(cfg: &RunConfig, ids: &mut PolicyIds, rng: &mut ChaCha8Rng) -> anyhow::Result<NsEs> {
        let es = es_config(cfg)?;
        let policies = (0..es.meta_population).map(|_| Policy::random(rng));
        let members = ids.individuals(policies, Origin::Initial).into_iter().map(|individual| Member { individual, optimizer: OptimizerState::default(), bc: None }).collect();
        Ok(NsEs { members })
    }

    fn restore(cfg: &RunConfig, saved: SavedMetaPopulation) -> anyhow::Result<NsEs> {
        NsEs::from_saved(es_config(cfg)?, &saved)
    }

    fn save(&self) -> SavedMetaPopulation {
        self.saved()
    }

    fn progress_note(m: &EsMetrics) -> String {
        let before = m.meta_novelty.get(m.parent).copied().unwrap_or(0.0);
        format!(" | parent {} novelty {before:.2} -> {:.2}, step {:.3}", m.parent, m.parent_novelty_after, m.step_norm)
    }

    fn generation(&mut self, g: &mut Generation) -> anyhow::Result<EsMetrics> {
        let es = es_config(g.cfg)?;
        let first = g.number == 0;

        // S0 / S1: the members evaluated (generation 0; every generation under `paper`).
        if evaluates_members(g.number, es.meta_novelty) {
            let results = g.evaluate(&self.individuals(), JobKind::Population)?;
            for (m, r) in self.members.iter_mut().zip(&results) {
                m.bc = stored_bc(r);
            }
        }
        // S0: generation 0 scores against the initial BCs too.
        let archive: Cow<Archive> = if first { Cow::Owned(with_initial_bcs(g.archive, g.number, &self.members)?) } else { Cow::Borrowed(g.archive) };
        // S1.
        let meta_novelty = member_novelty(&self.members, &archive, es.distance);
        if first {
            for (m, &n) in self.members.iter().zip(&meta_novelty) {
                if let Some(bc) = m.bc {
                    g.join(bc, Origin::Initial, n);
                }
            }
        }

        // S2.
        let parent = es::select_parent(&meta_novelty, g.rng)?;
        // S3.
        let noise = MirroredNoise::draw(g.rng, es.pairs, PARAM_COUNT);

        // S4: index 2i is theta + sigma eps_i, 2i + 1 is theta - sigma eps_i.
        let theta = self.members[parent].individual.policy.params().to_vec();
        let sigma = es.sigma as f32;
        let perturbations = (0..noise.len())
            .map(|i| Ok(Individual::new(Policy::from_params(noise.perturbed(&theta, sigma, i)?)?, Origin::EsPerturbation, g.ids.take())))
            .collect::<anyhow::Result<Vec<_>>>()?;
        let results = g.evaluate(&perturbations, JobKind::Population)?;
        let novelty = novelty_of(&archive, &results, es.distance);

        // S5, S6.
        let gradient = noise.gradient(&es::shape(&novelty, es.shaping)?)?;

        // S7.
        let mut updated = theta.clone();
        let mut optimizer = self.members[parent].optimizer.clone();
        es::ascend(&mut updated, &gradient, &mut optimizer, es)?;
        let step_norm = distance_between(&theta, &updated);
        let individual = Individual::new(Policy::from_params(updated)?, Origin::EsUpdate, g.ids.take());

        // S8.
        let after = g.evaluate(std::slice::from_ref(&individual), JobKind::Population)?.remove(0);
        let parent_novelty_after = novelty_of(&archive, std::slice::from_ref(&after), es.distance)[0];
        self.members[parent] = Member { individual, optimizer, bc: stored_bc(&after) };

        // S9.
        for (bc, origin, n) in archive_joins(es.archive, &results, &novelty, &after, parent_novelty_after) {
            g.join(bc, origin, n);
        }
        g.scored(&novelty);
        g.publish_population(&self.individuals())?;
        Ok(EsMetrics { parent, meta_novelty, parent_novelty_after, step_norm })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use shared::config::{NoveltyConfig, Preset};

    use crate::checkpoint::{Checkpoint, LoadedCheckpoint, Progress};

    fn result(valid: bool, bc: Bc) -> EvalResult {
        EvalResult { valid, bc, torso_z: 0.5, goal_distance: 10.0, success: false, sim_id: 0, sim_seconds: 0.1 }
    }

    fn archive(k: usize, points: &[Bc]) -> Archive {
        let mut a = Archive::new(&NoveltyConfig { k }).unwrap();
        a.add_all(0, &points.iter().map(|&bc| (bc, Origin::Initial)).collect::<Vec<_>>()).unwrap();
        a
    }

    fn members(bcs: &[Option<Bc>]) -> Vec<Member> {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        bcs.iter()
            .enumerate()
            .map(|(id, &bc)| Member { individual: Individual::new(Policy::random(&mut rng), Origin::Initial, id as u64), optimizer: OptimizerState::default(), bc })
            .collect()
    }

    #[test]
    fn members_are_measured_in_generation_0_and_under_paper_every_generation() {
        assert!(evaluates_members(0, MetaNovelty::StoredBc) && evaluates_members(0, MetaNovelty::ReEvaluate));
        assert!(evaluates_members(7, MetaNovelty::ReEvaluate));
        assert!(!evaluates_members(7, MetaNovelty::StoredBc));
        assert_eq!(EsConfig::for_preset(Preset::Paper).meta_novelty, MetaNovelty::ReEvaluate);
        assert_eq!(EsConfig::for_preset(Preset::AuthorsCode).meta_novelty, MetaNovelty::StoredBc);
    }

    #[test]
    fn a_stored_bc_is_rescored_against_the_archive_as_it_grew() {
        // K = 1: novelty is the distance to the nearest archive point.
        let m = members(&[Some([0.0, 0.0]), Some([6.0, 8.0]), None]);
        let before = archive(1, &[[3.0, 4.0]]);
        assert_eq!(member_novelty(&m, &before, NoveltyDistance::Euclidean), [5.0, 5.0, 0.0]);
        assert_eq!(member_novelty(&m, &before, NoveltyDistance::Squared), [25.0, 25.0, 0.0]);
        // The archive grew near member 1: its unchanged BC is now less novel.
        let mut grown = before.clone();
        grown.add([6.0, 7.0], 1, Origin::EsPerturbation).unwrap();
        assert_eq!(member_novelty(&m, &grown, NoveltyDistance::Euclidean), [5.0, 1.0, 0.0]);
        // Re-evaluated elsewhere, member 0 is measured where it is now.
        let mut moved = m.clone();
        moved[0].bc = stored_bc(&result(true, [3.0, 0.0]));
        moved[1].bc = stored_bc(&result(false, [6.0, 7.0]));
        assert_eq!(member_novelty(&moved, &grown, NoveltyDistance::Euclidean), [4.0, 0.0, 0.0], "an invalid re-evaluation leaves no BC");
    }

    #[test]
    fn generation_0_scores_against_the_initial_bcs() {
        let empty = Archive::new(&NoveltyConfig { k: 15 }).unwrap();
        let m = members(&[Some([0.0, 0.0]), Some([0.0, 4.0]), None]);
        let grown = with_initial_bcs(&empty, 0, &m).unwrap();
        assert_eq!(empty.len(), 0, "the run's archive is left as it was");
        assert_eq!(grown.entries().iter().map(|e| (e.bc, e.origin)).collect::<Vec<_>>(), [([0.0, 0.0], Origin::Initial), ([0.0, 4.0], Origin::Initial)]);
        // Each member counts itself (distance 0) and the other: mean 2, not 0.
        assert_eq!(member_novelty(&m, &grown, NoveltyDistance::Euclidean), [2.0, 2.0, 0.0]);
        assert_eq!(member_novelty(&m, &empty, NoveltyDistance::Euclidean), [0.0; 3]);
    }

    #[test]
    fn the_archive_takes_the_parent_under_paper_and_the_perturbations_under_authors_code() {
        let perturbations = [result(true, [1.0, 0.0]), result(false, [2.0, 0.0]), result(true, [3.0, 0.0]), result(true, [4.0, 0.0])];
        let novelty = [0.5, 0.0, 1.5, 2.5];
        let updated = result(true, [9.0, 9.0]);

        let paper = EsConfig::for_preset(Preset::Paper).archive;
        assert_eq!(archive_joins(paper, &perturbations, &novelty, &updated, 7.0), [([9.0, 9.0], Origin::EsUpdate, 7.0)]);
        assert_eq!(archive_joins(paper, &perturbations, &novelty, &result(false, [9.0, 9.0]), 0.0), [], "an invalid parent evaluation joins nothing");

        let code = EsConfig::for_preset(Preset::AuthorsCode).archive;
        assert_eq!(
            archive_joins(code, &perturbations, &novelty, &updated, 7.0),
            [([1.0, 0.0], Origin::EsPerturbation, 0.5), ([3.0, 0.0], Origin::EsPerturbation, 1.5), ([4.0, 0.0], Origin::EsPerturbation, 2.5)],
            "every valid perturbation in order, the updated parent not"
        );
    }

    #[test]
    fn invalid_evaluations_score_zero_under_either_distance() {
        let a = archive(2, &[[0.0, 0.0], [0.0, 2.0]]);
        let r = [result(true, [0.0, 1.0]), result(false, [100.0, 100.0])];
        assert_eq!(novelty_of(&a, &r, NoveltyDistance::Euclidean), [1.0, 0.0]);
        assert_eq!(novelty_of(&a, &r, NoveltyDistance::Squared), [1.0, 0.0]);
        let r = [result(true, [0.0, 4.0])];
        assert_eq!(novelty_of(&a, &r, NoveltyDistance::Squared), [(16.0 + 4.0) / 2.0]);
    }

    #[test]
    fn the_meta_population_round_trips_through_json_exactly() {
        let cfg = EsConfig { meta_population: 3, ..EsConfig::for_preset(Preset::Paper) };
        let mut m = members(&[Some([0.1, -2.5e-7]), None, Some([1.0 / 3.0, 17.25])]);
        // Give member 2 some Adam history, and genes a decimal round trip could miss.
        let mut theta = m[2].individual.policy.params().to_vec();
        let gradient: Vec<f32> = (0..PARAM_COUNT).map(|j| (j as f32 * 0.37).sin() * 1e-3).collect();
        for _ in 0..2 {
            es::ascend(&mut theta, &gradient, &mut m[2].optimizer, &cfg).unwrap();
        }
        theta[0] = f32::from_bits(1);
        theta[1] = -0.0;
        m[2].individual = Individual::new(Policy::from_params(theta).unwrap(), Origin::EsUpdate, 41);
        let ns = NsEs { members: m };

        // Through checkpoint.json, where the state sits flattened beside the common part.
        let dir = tempfile::tempdir().unwrap();
        let progress = Progress {
            generation: 4,
            next_policy_id: 42,
            next_sim_job: 400,
            next_learn_job: 0,
            episodes: 400,
            env_steps: 200_000,
            best_goal_distance: f64::INFINITY,
            reached: false,
            wall_s: 1.0,
            metrics_lines: 4,
            archive_rows: 4,
            utilisation: Default::default(),
        };
        Checkpoint::new(progress, &[], &ChaCha8Rng::seed_from_u64(2), ns.save()).save(dir.path()).unwrap();
        let saved: SavedMetaPopulation = LoadedCheckpoint::load(dir.path()).unwrap().typed::<Checkpoint<SavedMetaPopulation>>().unwrap().method;
        assert_eq!(saved, ns.save());
        let back = NsEs::from_saved(&cfg, &saved).unwrap();
        assert_eq!(back.members.len(), 3);
        for (a, b) in back.members.iter().zip(&ns.members) {
            let bits = |p: &Policy| p.params().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&a.individual.policy), bits(&b.individual.policy));
            assert_eq!((a.individual.id, a.individual.origin), (b.individual.id, b.individual.origin));
            assert_eq!(a.optimizer, b.optimizer);
            assert_eq!(a.bc.map(|bc| bc.map(f64::to_bits)), b.bc.map(|bc| bc.map(f64::to_bits)));
        }
        assert_eq!(back.members[2].optimizer.steps, 2);

        let wrong = EsConfig { meta_population: 5, ..cfg };
        assert!(NsEs::from_saved(&wrong, &ns.save()).unwrap_err().to_string().contains("3 meta-population members"));
    }
}
