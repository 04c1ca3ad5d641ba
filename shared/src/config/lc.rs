//! Typed settings of NS-LC, the paper's baseline of novelty search with local
//! competition (docs/reference.md#baselines): NSGA-II over two maximised objectives,
//! novelty and local competition, parents and offspring competing for survival.
//!
//! The two presets differ in what local competition is and in how offspring are made:
//!
//! - `paper`: Lehman & Stanley 2011's LC (how many of the K nearest neighbours have
//!   lower fitness), Deb et al. 2002's crowded tournaments, the project's own GA
//!   mutation (docs/reference.md#ga), parents re-scored each generation.
//! - `authors-code`: the authors' `ns_lc.py` (shilx001/NoveltySearch_Improvement,
//!   commit 422457df), which runs pymoo 0.4's NSGA-II: genes bounded to ±10,000 and
//!   drawn uniformly there (`real_random`), SBX crossover (`real_sbx`, prob 0.9,
//!   eta 15), polynomial mutation (`real_pm`, eta 20, pymoo's per-variable default
//!   1 / n_var), and objectives kept from evaluation (pymoo's survival reuses `F`).
//!   Its "LC" is the share of the 15 nearest archive points farther than 0.1 from
//!   the goal, minimised; here its maximised mirror (see [`Competition::AuthorsCode`]).

use serde::{Deserialize, Serialize};

use super::ga::{Mutation, MutationKeys, MAX_POPULATION, PAPER_MUTATION_SIGMA};
use super::preset::Preset;
use super::valid::{Field, Section, Valid};
use super::MAX_SUCCESS_THRESHOLD;
use crate::policy::PARAM_COUNT;

/// How local competition scores an individual; larger is better in both readings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Competition {
    /// Lehman & Stanley 2011: how many of its `k` nearest neighbours in BC space
    /// (archive and current population, itself excluded) have lower fitness,
    /// fitness being minus the final distance to the goal.
    Paper { k: usize },
    /// `ns_lc.py`'s `cal_novelty_v2`: `lc = #(of the k nearest archive points, those
    /// farther than goal_radius from the goal) / k`, minimised. Scored here as
    /// `1 - lc`, maximised. NSGA-II reads objectives only through comparisons
    /// (dominance, crowding's sort) and gaps divided by their range (crowding);
    /// minimising lc and maximising 1 - lc give the same comparisons and the same
    /// normalised gaps, so the same ranks and crowding distances. With an empty
    /// archive the code sets lc = 0; the count gives 1 - 0 here.
    AuthorsCode { k: usize, goal_radius: f64 },
}

impl Competition {
    pub fn k(&self) -> usize {
        match *self {
            Competition::Paper { k } | Competition::AuthorsCode { k, .. } => k,
        }
    }
}

/// How a generation's offspring are made from tournament winners.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Variation {
    /// Each offspring is one crowded-tournament winner with `mutation` applied, as
    /// the project's GA mutates (docs/reference.md#ga); genes start N(0, 0.3^2) like
    /// the GA's, unbounded. Lehman & Stanley's NS-LC mutates every offspring.
    Ga { mutation: Mutation },
    /// pymoo's real-coded NSGA-II as `ns_lc.py` sets it up: genes bounded to
    /// `[-gene_bound, gene_bound]` and initialised uniformly there; winners mated in
    /// pairs by SBX (with probability `crossover_prob` per pair, index
    /// `crossover_eta`), then polynomial mutation of each gene with probability
    /// `mutation_gene_prob` (index `mutation_eta`).
    Bounded {
        gene_bound: f64,
        crossover_prob: f64,
        crossover_eta: f64,
        mutation_gene_prob: f64,
        mutation_eta: f64,
    },
}

/// NS-LC's settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LcConfig {
    /// Parents kept each generation (N).
    pub population: usize,
    /// Offspring evaluated each generation; survivors are the best N of parents and
    /// offspring together.
    pub offspring: usize,
    pub competition: Competition,
    pub variation: Variation,
    /// Re-measure the parents' novelty and local competition against the grown
    /// archive before each survivor selection (Lehman & Stanley); false keeps the
    /// objectives each had when evaluated (pymoo reuses its stored `F`).
    pub rescore_parents: bool,
}

/// The paper's NS-LC population and offspring per generation (§V.C: 50 episodes
/// per generation, population 50); `ns_lc.py` has `pop_size=50, n_offsprings=50`.
pub const LC_POPULATION: usize = 50;
/// The neighbourhood: the K of novelty (docs/reference.md#novelty). Lehman & Stanley
/// measure novelty and LC over one neighbourhood; `ns_lc.py` takes 15 for both.
pub const LC_K: usize = 15;
/// `ns_lc.py`: `lc = np.sum(distance_to_goal > 0.1) / 15.0`.
pub const AUTHORS_GOAL_RADIUS: f64 = 0.1;
/// `ns_lc.py`'s problem: `xl = -10000, xu = 10000` for every gene.
pub const AUTHORS_GENE_BOUND: f64 = 10_000.0;
/// `ns_lc.py`: `get_crossover("real_sbx", prob=0.9, eta=15)`.
pub const AUTHORS_CROSSOVER_PROB: f64 = 0.9;
pub const AUTHORS_CROSSOVER_ETA: f64 = 15.0;
/// `ns_lc.py`: `get_mutation("real_pm", eta=20)`; pymoo 0.4's polynomial mutation
/// then takes `prob = 1 / n_var` per variable (pymoo 0.6's `PM(prob=0.9)` is the
/// share of individuals mutated, its per-variable default again about 1 / n_var).
pub const AUTHORS_MUTATION_ETA: f64 = 20.0;
pub const AUTHORS_MUTATION_GENE_PROB: f64 = 1.0 / PARAM_COUNT as f64;

impl LcConfig {
    pub fn for_preset(preset: Preset) -> LcConfig {
        match preset {
            // nsrl+ improves NS-RL only: RunConfig refuses it for NS-LC.
            Preset::Paper | Preset::NsrlPlus => LcConfig {
                population: LC_POPULATION,
                offspring: LC_POPULATION,
                competition: Competition::Paper { k: LC_K },
                variation: Variation::Ga { mutation: Mutation::Additive { sigma: PAPER_MUTATION_SIGMA } },
                rescore_parents: true,
            },
            Preset::AuthorsCode => LcConfig {
                population: LC_POPULATION,
                offspring: LC_POPULATION,
                competition: Competition::AuthorsCode { k: LC_K, goal_radius: AUTHORS_GOAL_RADIUS },
                variation: Variation::Bounded {
                    gene_bound: AUTHORS_GENE_BOUND,
                    crossover_prob: AUTHORS_CROSSOVER_PROB,
                    crossover_eta: AUTHORS_CROSSOVER_ETA,
                    mutation_gene_prob: AUTHORS_MUTATION_GENE_PROB,
                    mutation_eta: AUTHORS_MUTATION_ETA,
                },
                rescore_parents: false,
            },
        }
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

impl Default for LcConfig {
    fn default() -> LcConfig {
        LcConfig::for_preset(Preset::default())
    }
}

/// The widest gene box: genes are f32, whose spacing near 10^6 is 0.06, so the
/// operators' steps (a share of the box) still land on distinct values there; the
/// authors' 10,000 is well inside.
pub const MAX_GENE_BOUND: f64 = 1e6;
/// The largest SBX or polynomial-mutation distribution index: pymoo refuses more
/// than 100 (its strict bounds); steps shrink as 1 / (eta + 2) of the box.
pub const MAX_DISTRIBUTION_INDEX: f64 = 100.0;
/// The most neighbours LC may look at: as for novelty.k, each query keeps its k
/// nearest in a sorted buffer.
pub const MAX_LC_K: u64 = 1_000;

impl Section for LcConfig {
    fn fields(&self) -> Vec<Field> {
        let goal_radius = match self.competition {
            Competition::AuthorsCode { goal_radius, .. } => Some(goal_radius),
            Competition::Paper { .. } => None,
        };
        let mut fields = vec![
            // A binary tournament needs two individuals to compare.
            Field::new("lc.population", self.population, Valid::whole(2, MAX_POPULATION)),
            Field::new("lc.offspring", self.offspring, Valid::whole(1, MAX_POPULATION)),
            Field::new("lc.competition.k", self.competition.k(), Valid::whole(1, MAX_LC_K)),
            // A distance in the arena, as the success threshold is.
            Field::maybe("lc.competition.goal_radius", goal_radius, Valid::above(0.0, MAX_SUCCESS_THRESHOLD)),
        ];
        let (mutation, bounded) = match &self.variation {
            Variation::Ga { mutation } => (Some(mutation), None),
            Variation::Bounded { gene_bound, crossover_prob, crossover_eta, mutation_gene_prob, mutation_eta } => {
                (None, Some((*gene_bound, *crossover_prob, *crossover_eta, *mutation_gene_prob, *mutation_eta)))
            }
        };
        let keys = MutationKeys {
            sigma: "lc.variation.mutation.sigma",
            gene_prob: "lc.variation.mutation.gene_prob",
            std: "lc.variation.mutation.std",
        };
        // Unset variants keep their keys in the table, so `--set` finds their ranges.
        fields.extend(keys.fields(mutation));
        fields.extend([
            Field::maybe("lc.variation.gene_bound", bounded.map(|b| b.0), Valid::above(0.0, MAX_GENE_BOUND)),
            Field::maybe("lc.variation.crossover_prob", bounded.map(|b| b.1), Valid::PROBABILITY),
            Field::maybe("lc.variation.crossover_eta", bounded.map(|b| b.2), Valid::real(0.0, MAX_DISTRIBUTION_INDEX)),
            Field::maybe("lc.variation.mutation_gene_prob", bounded.map(|b| b.3), Valid::PROBABILITY),
            Field::maybe("lc.variation.mutation_eta", bounded.map(|b| b.4), Valid::real(0.0, MAX_DISTRIBUTION_INDEX)),
        ]);
        fields
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_hold_the_sources_numbers() {
        let paper = LcConfig::default();
        assert_eq!((paper.population, paper.offspring), (50, 50));
        assert_eq!(paper.competition, Competition::Paper { k: 15 });
        assert_eq!(paper.variation, Variation::Ga { mutation: Mutation::Additive { sigma: 0.05 } });
        assert!(paper.rescore_parents);

        let code = LcConfig::for_preset(Preset::AuthorsCode);
        assert_eq!((code.population, code.offspring), (50, 50));
        assert_eq!(code.competition, Competition::AuthorsCode { k: 15, goal_radius: 0.1 });
        assert_eq!(
            code.variation,
            Variation::Bounded {
                gene_bound: 10_000.0,
                crossover_prob: 0.9,
                crossover_eta: 15.0,
                mutation_gene_prob: 1.0 / 6664.0,
                mutation_eta: 20.0,
            }
        );
        assert!(!code.rescore_parents);
        for p in Preset::ALL {
            LcConfig::for_preset(p).validate().unwrap();
        }
    }

    #[test]
    fn configs_round_trip_through_toml_and_json() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Sections {
            lc: LcConfig,
        }
        for p in Preset::ALL {
            let s = Sections { lc: LcConfig::for_preset(p) };
            let text = toml::to_string(&s).unwrap();
            assert_eq!(toml::from_str::<Sections>(&text).unwrap(), s, "{text}");
            let json = serde_json::to_string(&s.lc).unwrap();
            assert_eq!(serde_json::from_str::<LcConfig>(&json).unwrap(), s.lc, "{json}");
        }
        let text = "[lc]\npopulation = 10\noffspring = 20\nrescore_parents = true\n\
                    [lc.competition]\nkind = \"paper\"\nk = 5\n\
                    [lc.variation]\nkind = \"ga\"\n[lc.variation.mutation]\nkind = \"multiplicative\"\ngene_prob = 0.5\nstd = 0.2\n";
        let s: Sections = toml::from_str(text).unwrap();
        assert_eq!(s.lc.competition, Competition::Paper { k: 5 });
        assert_eq!(s.lc.variation, Variation::Ga { mutation: Mutation::Multiplicative { gene_prob: 0.5, std: 0.2 } });
        assert!(toml::from_str::<Sections>(&text.replace("offspring", "children")).is_err());
    }

    #[test]
    fn every_key_is_in_the_table_set_or_not() {
        let keys = |c: &LcConfig| -> Vec<(&'static str, bool)> { c.fields().iter().map(|f| (f.key, f.value.is_some())).collect() };
        let paper = keys(&LcConfig::for_preset(Preset::Paper));
        let code = keys(&LcConfig::for_preset(Preset::AuthorsCode));
        let names = |k: &[(&'static str, bool)]| k.iter().map(|f| f.0).collect::<Vec<_>>();
        assert_eq!(names(&paper), names(&code));
        let set = |k: &[(&'static str, bool)], key: &str| k.iter().find(|f| f.0 == key).unwrap().1;
        assert!(set(&paper, "lc.variation.mutation.sigma") && !set(&code, "lc.variation.mutation.sigma"));
        assert!(!set(&paper, "lc.variation.mutation.std"));
        assert!(!set(&paper, "lc.variation.gene_bound") && set(&code, "lc.variation.gene_bound"));
        assert!(!set(&paper, "lc.competition.goal_radius") && set(&code, "lc.competition.goal_radius"));
        assert!(set(&paper, "lc.competition.k") && set(&code, "lc.competition.k"));
    }

    #[test]
    fn validation_names_the_bad_field() {
        let bad = |preset: Preset, f: fn(&mut LcConfig)| {
            let mut c = LcConfig::for_preset(preset);
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert_eq!(bad(Preset::Paper, |c| c.population = 1), "lc.population = 1 is out of range: 2..=10000");
        assert!(bad(Preset::Paper, |c| c.offspring = 0).starts_with("lc.offspring = 0"));
        assert!(bad(Preset::Paper, |c| c.competition = Competition::Paper { k: 0 }).starts_with("lc.competition.k = 0"));
        assert!(bad(Preset::Paper, |c| c.variation = Variation::Ga { mutation: Mutation::Additive { sigma: -1.0 } })
            .starts_with("lc.variation.mutation.sigma = -1.0"));
        assert!(bad(Preset::AuthorsCode, |c| c.competition = Competition::AuthorsCode { k: 15, goal_radius: 0.0 })
            .starts_with("lc.competition.goal_radius = 0.0"));
        let bounded = |f: fn(&mut [f64; 5])| {
            let mut v = [AUTHORS_GENE_BOUND, 0.9, 15.0, 0.5, 20.0];
            f(&mut v);
            let mut c = LcConfig::for_preset(Preset::AuthorsCode);
            c.variation = Variation::Bounded {
                gene_bound: v[0],
                crossover_prob: v[1],
                crossover_eta: v[2],
                mutation_gene_prob: v[3],
                mutation_eta: v[4],
            };
            c.validate().unwrap_err().to_string()
        };
        assert!(bounded(|v| v[0] = f64::INFINITY).starts_with("lc.variation.gene_bound = inf"));
        assert!(bounded(|v| v[1] = 1.5).starts_with("lc.variation.crossover_prob = 1.5"));
        assert!(bounded(|v| v[2] = -1.0).starts_with("lc.variation.crossover_eta = -1.0"));
        assert!(bounded(|v| v[3] = f64::NAN).starts_with("lc.variation.mutation_gene_prob = NaN"));
        assert!(bounded(|v| v[4] = 101.0).starts_with("lc.variation.mutation_eta = 101.0"));
    }
}
