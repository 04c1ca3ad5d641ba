//! Typed settings of NS-ES, the evolution-strategies baseline (docs/reference.md#baselines).
//!
//! `paper` reads Conti et al. 2018 (uber-research/deep-neuroevolution, `nses.py`,
//! `es.py`, `optimizers.py`) where the NS-RL paper is silent; `authors-code` is the
//! NS-RL authors' `ns_es.py`. One generation: pick a parent from the meta-population
//! with probability proportional to its novelty, evaluate `pairs` mirrored pairs of
//! perturbations of it, step the parent along the estimated novelty gradient.

use serde::{Deserialize, Serialize};

use super::ga::{MAX_MUTATION_SCALE, MAX_POPULATION};
use super::preset::Preset;
use super::valid::{Field, Rule, Section, Valid};

/// What the perturbations' novelty becomes before it weights their noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Shaping {
    /// Conti / Salimans: ranks over all 2n values, scaled to [-0.5, 0.5].
    CentredRanks,
    /// The authors' code: the novelty values themselves.
    Raw,
}

/// How the parent is moved along the gradient estimate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Optimizer {
    /// Adam, one state per meta-population member (both sources keep one per member).
    Adam { beta1: f64, beta2: f64, epsilon: f64 },
    /// theta += lr * (g - l2 * theta): the plain step the authors' code has commented out.
    Sgd,
}

/// Which BCs of a generation join the archive.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ArchiveJoin {
    /// Conti: only the updated parent's BC (one more episode, of the updated parent).
    ParentOnly,
    /// The authors' code: the BCs of all 2n perturbations, after the generation is scored.
    AllPerturbations,
}

/// The distance novelty averages over the K nearest archive BCs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum NoveltyDistance {
    Euclidean,
    /// The authors' `ns_es.py` (and only it among their files) sorts squared distances.
    Squared,
}

/// Where the meta-population's novelty comes from when a parent is picked.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum MetaNovelty {
    /// Conti's `nses.py`: every member is run again (`get_mean_bc`: new episodes, 5 a
    /// member in their Humanoid config, one here where a BC is one episode) and that BC
    /// is scored against the archive; these BCs do not join the archive.
    ReEvaluate,
    /// The authors' code: each member's stored BC (from its last evaluation) is scored
    /// against the archive as it has grown; no episodes.
    StoredBc,
}

/// NS-ES (docs/reference.md#baselines).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EsConfig {
    /// Agents in the meta-population (M); each keeps its genes and optimiser state.
    pub meta_population: usize,
    /// Mirrored pairs per generation (n): 2n perturbation episodes.
    pub pairs: usize,
    /// Perturbation scale: the pairs are theta +- sigma * eps, eps ~ N(0, I).
    pub sigma: f64,
    /// Step size of the optimiser.
    pub lr: f64,
    /// Conti's `l2coeff`: `l2 * theta` is added to the negated gradient the optimiser
    /// descends, a weight decay inside the optimiser.
    pub l2: f64,
    pub shaping: Shaping,
    pub optimizer: Optimizer,
    pub archive: ArchiveJoin,
    pub distance: NoveltyDistance,
    pub meta_novelty: MetaNovelty,
}

/// Conti's Adam (`optimizers.py`): beta1, beta2, epsilon.
pub const CONTI_ADAM: Optimizer = Optimizer::Adam { beta1: 0.9, beta2: 0.999, epsilon: 1e-8 };
/// The authors' `Adam_optimizer` in `ns_es.py`: beta2 is 0.99 there.
pub const AUTHORS_ADAM: Optimizer = Optimizer::Adam { beta1: 0.9, beta2: 0.99, epsilon: 1e-8 };

impl EsConfig {
    /// `paper`: Conti et al. 2018's NS-ES, including their re-evaluation of the
    /// meta-population before each pick. `authors-code`: `ns_es.py`, which steps with
    /// its own Adam (`policy.adam_update`; the plain `policy.update` is commented out),
    /// so its optimiser is Adam (beta2 0.99), not SGD, and it has no L2 term.
    pub fn for_preset(preset: Preset) -> EsConfig {
        match preset {
            // nsrl+ improves NS-RL only: RunConfig refuses it for NS-ES.
            Preset::Paper | Preset::NsrlPlus => EsConfig {
                meta_population: 5,
                pairs: 50,
                sigma: 0.02,
                lr: 0.01,
                l2: 0.005,
                shaping: Shaping::CentredRanks,
                optimizer: CONTI_ADAM,
                archive: ArchiveJoin::ParentOnly,
                distance: NoveltyDistance::Euclidean,
                meta_novelty: MetaNovelty::ReEvaluate,
            },
            Preset::AuthorsCode => EsConfig {
                meta_population: 3,
                pairs: 50,
                sigma: 0.5,
                lr: 0.1,
                l2: 0.0,
                shaping: Shaping::Raw,
                optimizer: AUTHORS_ADAM,
                archive: ArchiveJoin::AllPerturbations,
                distance: NoveltyDistance::Squared,
                meta_novelty: MetaNovelty::StoredBc,
            },
        }
    }

    /// Perturbations evaluated per generation (2n): the episodes Table 1 counts.
    pub fn perturbations(&self) -> usize {
        2 * self.pairs
    }

    /// Every episode of one generation: the 2n perturbations, one of the updated
    /// parent (its BC joins the archive, or is the member's stored BC), and under
    /// [`MetaNovelty::ReEvaluate`] one per member to pick the parent.
    pub fn episodes_per_generation(&self) -> usize {
        self.perturbations() + 1 + self.reevaluations()
    }

    /// Episodes a generation spends measuring the meta-population before the pick.
    fn reevaluations(&self) -> usize {
        match self.meta_novelty {
            MetaNovelty::ReEvaluate => self.meta_population,
            MetaNovelty::StoredBc => 0,
        }
    }

    /// Generation 0's episodes beyond [`EsConfig::episodes_per_generation`]: it
    /// evaluates the initial meta-population once (M episodes, their BCs join the
    /// archive); under [`MetaNovelty::ReEvaluate`] those are that generation's
    /// re-evaluations, so nothing more.
    pub fn first_generation_extra(&self) -> usize {
        self.meta_population - self.reevaluations()
    }

    /// Every episode of a run's first `generations` generations.
    pub fn episodes_in(&self, generations: u64) -> u64 {
        if generations == 0 {
            return 0;
        }
        self.first_generation_extra() as u64 + generations * self.episodes_per_generation() as u64
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

impl Default for EsConfig {
    fn default() -> EsConfig {
        EsConfig::for_preset(Preset::default())
    }
}

/// The most mirrored pairs: 2n episodes per generation, as many as the largest GA
/// population's, and n x 6664 f32 of noise (133 MB at the bound) held by the evolver.
pub const MAX_PAIRS: u64 = MAX_POPULATION / 2;
/// The largest step size: Adam moves each gene by about `lr` per step, and genes
/// start N(0, 0.3^2), so a step of 10 replaces a policy by noise.
pub const MAX_LR: f64 = 10.0;
/// The largest L2 coefficient: at 1 the decay term is the genes themselves, while
/// centred-rank gradients are a few hundredths per gene at n = 50.
pub const MAX_L2: f64 = 1.0;
/// The largest Adam epsilon: it only keeps the step finite where the second moment
/// is 0; at 1 it outweighs every gradient of this search.
pub const MAX_ADAM_EPSILON: f64 = 1.0;

impl Section for EsConfig {
    fn fields(&self) -> Vec<Field> {
        let (beta1, beta2, epsilon) = match self.optimizer {
            Optimizer::Adam { beta1, beta2, epsilon } => (Some(beta1), Some(beta2), Some(epsilon)),
            Optimizer::Sgd => (None, None, None),
        };
        vec![
            // One member is plain ES on novelty; each member is an episode per
            // generation under re-evaluation, so no more than a GA population.
            Field::new("es.meta_population", self.meta_population, Valid::whole(1, MAX_POPULATION)),
            Field::new("es.pairs", self.pairs, Valid::whole(1, MAX_PAIRS)),
            // A zero scale makes both halves of every pair the parent: no gradient.
            Field::new("es.sigma", self.sigma, Valid::above(0.0, MAX_MUTATION_SCALE)),
            Field::new("es.lr", self.lr, Valid::above(0.0, MAX_LR)),
            Field::new("es.l2", self.l2, Valid::real(0.0, MAX_L2)),
            // Below 1 (rules): at 1 Adam's bias correction divides by zero.
            Field::maybe("es.optimizer.beta1", beta1, Valid::PROBABILITY),
            Field::maybe("es.optimizer.beta2", beta2, Valid::PROBABILITY),
            // Above 0: a zero second moment with a zero epsilon is 0 / 0.
            Field::maybe("es.optimizer.epsilon", epsilon, Valid::above(0.0, MAX_ADAM_EPSILON)),
        ]
    }

    fn rules(&self) -> Vec<Rule> {
        match self.optimizer {
            Optimizer::Adam { beta1, beta2, .. } => [("es.optimizer.beta1", beta1), ("es.optimizer.beta2", beta2)]
                .into_iter()
                .map(|(key, beta)| Rule::new(beta < 1.0, || format!("{key} = {beta:?} must be below 1: Adam's bias correction divides by 1 - beta^t")))
                .collect(),
            Optimizer::Sgd => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_hold_the_sources_numbers() {
        // Typed in from the sources: Conti et al. 2018 for `paper`, ns_es.py for `authors-code`.
        let expected = [
            (Preset::Paper, (5, 50, 0.02, 0.01, 0.005), (0.9, 0.999, 1e-8), (Shaping::CentredRanks, ArchiveJoin::ParentOnly, NoveltyDistance::Euclidean, MetaNovelty::ReEvaluate)),
            (Preset::AuthorsCode, (3, 50, 0.5, 0.1, 0.0), (0.9, 0.99, 1e-8), (Shaping::Raw, ArchiveJoin::AllPerturbations, NoveltyDistance::Squared, MetaNovelty::StoredBc)),
        ];
        for (preset, numbers, (beta1, beta2, epsilon), choices) in expected {
            let c = EsConfig::for_preset(preset);
            assert_eq!((c.meta_population, c.pairs, c.sigma, c.lr, c.l2), numbers, "{preset}");
            assert_eq!(c.optimizer, Optimizer::Adam { beta1, beta2, epsilon }, "{preset}");
            assert_eq!((c.shaping, c.archive, c.distance, c.meta_novelty), choices, "{preset}");
        }
        assert_eq!(EsConfig::default(), EsConfig::for_preset(Preset::Paper));
        for p in Preset::ALL {
            EsConfig::for_preset(p).validate().unwrap();
        }
    }

    #[test]
    fn episodes_per_generation_count_every_rollout() {
        // Table 1 counts 100 a generation: the 2n perturbations.
        let paper = EsConfig::for_preset(Preset::Paper);
        assert_eq!((paper.perturbations(), paper.episodes_per_generation()), (100, 100 + 1 + 5));
        let code = EsConfig::for_preset(Preset::AuthorsCode);
        assert_eq!((code.perturbations(), code.episodes_per_generation()), (100, 100 + 1));
        // Generation 0 also evaluates the initial meta-population: the re-evaluation
        // of that generation under `paper`, M more under `authors-code`.
        assert_eq!((paper.episodes_in(0), paper.episodes_in(1), paper.episodes_in(10)), (0, 106, 1_060));
        assert_eq!((code.episodes_in(0), code.episodes_in(1), code.episodes_in(10)), (0, 3 + 101, 3 + 1_010));
    }

    #[test]
    fn configs_round_trip_through_json_and_toml() {
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Sections {
            es: EsConfig,
        }
        for p in Preset::ALL {
            let es = EsConfig::for_preset(p);
            let json = serde_json::to_string(&es).unwrap();
            assert_eq!(serde_json::from_str::<EsConfig>(&json).unwrap(), es);
            let s = Sections { es };
            let text = toml::to_string(&s).unwrap();
            assert_eq!(toml::from_str::<Sections>(&text).unwrap(), s, "{text}");
        }
        let sgd = EsConfig { optimizer: Optimizer::Sgd, ..EsConfig::default() };
        let text = toml::to_string(&Sections { es: sgd.clone() }).unwrap();
        assert!(text.contains("kind = \"sgd\""), "{text}");
        assert!(text.contains("shaping = \"centred-ranks\"") && text.contains("meta_novelty = \"re-evaluate\""), "{text}");
        assert_eq!(toml::from_str::<Sections>(&text).unwrap().es, sgd);
        assert!(toml::from_str::<Sections>(&text.replace("sigma", "sigmaa")).is_err());
    }

    #[test]
    fn validation_names_the_bad_field() {
        let bad = |f: fn(&mut EsConfig)| {
            let mut c = EsConfig::default();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert_eq!(bad(|c| c.meta_population = 0), "es.meta_population = 0 is out of range: 1..=10000");
        assert_eq!(bad(|c| c.pairs = 0), "es.pairs = 0 is out of range: 1..=5000");
        assert_eq!(bad(|c| c.sigma = 0.0), "es.sigma = 0.0 is out of range: (0, 10]");
        assert!(bad(|c| c.lr = f64::NAN).starts_with("es.lr = NaN"));
        assert!(bad(|c| c.l2 = -0.1).starts_with("es.l2 = -0.1"));
        assert!(bad(|c| c.optimizer = Optimizer::Adam { beta1: 1.0, beta2: 0.999, epsilon: 1e-8 }).starts_with("es.optimizer.beta1 = 1.0 must be below 1"));
        assert!(bad(|c| c.optimizer = Optimizer::Adam { beta1: 0.9, beta2: 1.5, epsilon: 1e-8 }).starts_with("es.optimizer.beta2 = 1.5 is out of range"));
        assert!(bad(|c| c.optimizer = Optimizer::Adam { beta1: 0.9, beta2: 0.999, epsilon: 0.0 }).starts_with("es.optimizer.epsilon = 0.0"));
        // Adam's fields are listed (for --set) even when the optimiser is SGD.
        let sgd = EsConfig { optimizer: Optimizer::Sgd, ..EsConfig::default() };
        sgd.validate().unwrap();
        assert!(sgd.fields().iter().any(|f| f.key == "es.optimizer.beta2" && f.value.is_none()));
    }
}
