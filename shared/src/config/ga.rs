//! Typed settings of the novelty archive and the GA (docs/reference.md#novelty, #ga).
//!
//! Where the paper and the authors' code disagree there is one [`Preset`] each;
//! `paper` is the default. Every number the evolver's operators use is a field
//! here, so a run's config file records the whole experiment.

use serde::{Deserialize, Serialize};

use super::preset::Preset;
use super::valid::{Field, Rule, Section, Valid};

/// How a selected child's genes are perturbed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum Mutation {
    /// The authors' code: each gene, with probability `gene_prob`, is multiplied by
    /// N(1, std^2). With std 0.1 a gene practically never changes sign (a negative
    /// factor is a 10-sigma draw), which is why the `paper` preset is additive.
    Multiplicative { gene_prob: f64, std: f64 },
    /// The `paper` preset's psi: theta + sigma * N(0, 1) on every gene.
    Additive { sigma: f64 },
}

/// The GA of docs/reference.md#ga (no crossover).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GaConfig {
    /// Individuals per generation (N).
    pub population: usize,
    /// The E most novel individuals, copied unchanged into the next generation.
    pub elites: usize,
    /// Individuals drawn (with replacement) per tournament; the most novel wins.
    pub tournament_size: usize,
    /// Probability that a non-elite child is mutated at all (Algorithm 1's alpha);
    /// an unmutated child is an exact copy of its parent.
    pub mutation_prob: f64,
    pub mutation: Mutation,
    /// Standard deviation of the initial population's genes (NS-GA, NS-RL). Absent
    /// from run directories older than the field: those ran with the sources' 0.3.
    #[serde(default = "sources_init_std")]
    pub init_std: f64,
    /// The initial genes of the first layer's weights from the torso's (x, y)
    /// (`env::TORSO_XY`) are drawn with `init_std` times this. Absent from run
    /// directories older than the field: those ran with 1, the sources' genes.
    #[serde(default = "sources_init_position_scale")]
    pub init_position_scale: f64,
    /// Selection by the lineage (docs/reference.md#lineage-score): elites and
    /// tournaments compare (1 - w) x an individual's own novelty + w x its parent's
    /// score, an initial individual's score being its novelty. 0 (both sources, and
    /// the field's value in run directories older than it): novelty alone.
    #[serde(default)]
    pub lineage_weight: f64,
}

/// Both sources draw initial genes N(0, 0.3^2): `shared::policy::INIT_STD` (a test
/// holds the two equal).
pub const SOURCES_INIT_STD: f64 = 0.3;

fn sources_init_std() -> f64 {
    SOURCES_INIT_STD
}

/// `nsrl+`'s initial genes (docs/reference.md#nsrl-plus). Measured on Ant-Maze (6
/// random policies each, `sim-pool rollout`): at 0.3, 70% of actions sit within 10%
/// of ±30, where 30 tanh(.)'s gradient vanishes and DDPG cannot turn the policy; at
/// 0.2, 11%, and the ant still ends 0.7 from the start (1.4 at 0.3); at 0.1 it
/// hardly moves (0.2) and novelty search has nothing to start from. The
/// multiplicative mutation is scale-free, so the GA is unchanged.
pub const NSRL_PLUS_INIT_STD: f64 = 0.2;

/// Both sources draw the weights from the torso's (x, y) as every other gene.
pub const SOURCES_INIT_POSITION_SCALE: f64 = 1.0;

fn sources_init_position_scale() -> f64 {
    SOURCES_INIT_POSITION_SCALE
}

/// `nsrl+`'s scale of the initial weights from the torso's (x, y)
/// (docs/reference.md#nsrl-plus): four cells (32) of position then move a hidden unit
/// as much as one unit of another input does. x and y reach ±20 in an episode, where
/// angles, heights and the time stay within about ±1.5, so at the sources' scale a
/// policy's gait changes with every cell it walks, and walking far means finding a
/// gait that keeps working as it goes. Halved twice on December 25, 2026: of Ant-Maze
/// seeds 1-5, 1 reached the goal within 5,000 episodes at 0.125, 2 at 0.0625 and 3 at
/// 0.03125 (held-out seeds 6-10: 2 of 5). The multiplicative mutation is scale-free, so the GA keeps the scale
/// (with an additive one it would regrow).
pub const NSRL_PLUS_INIT_POSITION_SCALE: f64 = 0.03125;

/// `nsrl+`'s weight of a lineage's earlier episodes in the selection score
/// (docs/reference.md#lineage-score): a walking policy's BC moves as far with another
/// reset draw as with another policy (`sim-pool bc-spread`), so one episode selects
/// mostly on noise; at 0.5 a line's last few episodes count, the newest most.
pub const NSRL_PLUS_LINEAGE_WEIGHT: f64 = 0.5;

/// Algorithm 1 names a "mutation rate alpha" but never gives its value, and says the
/// hyperparameters are in the code. The code's GA has exactly one mutation rate,
/// `mut_rate = 0.9` (applied per gene there); the paper's text applies alpha per
/// individual. Taking the code's number for the paper's reading keeps the two presets
/// apart only where the sources really differ, and leaves 1 in 10 tournament winners
/// unmutated, re-measured under new reset noise, which elitism alone does not give.
pub const PAPER_MUTATION_PROB: f64 = 0.9;

/// Ours (docs/reference.md#open): a reasonable start for genes initialised N(0, 0.3^2).
pub const PAPER_MUTATION_SIGMA: f64 = 0.05;

impl GaConfig {
    pub fn for_preset(preset: Preset) -> GaConfig {
        let shared = GaConfig {
            population: 50,
            elites: 5,
            tournament_size: 2,
            mutation_prob: PAPER_MUTATION_PROB,
            mutation: Mutation::Additive { sigma: PAPER_MUTATION_SIGMA },
            init_std: SOURCES_INIT_STD,
            init_position_scale: SOURCES_INIT_POSITION_SCALE,
            lineage_weight: 0.0,
        };
        let authors_code = GaConfig {
            mutation_prob: 1.0,
            mutation: Mutation::Multiplicative { gene_prob: 0.9, std: 0.1 },
            ..shared.clone()
        };
        match preset {
            Preset::Paper => shared,
            Preset::AuthorsCode => authors_code,
            Preset::NsrlPlus => GaConfig {
                init_std: NSRL_PLUS_INIT_STD,
                init_position_scale: NSRL_PLUS_INIT_POSITION_SCALE,
                lineage_weight: NSRL_PLUS_LINEAGE_WEIGHT,
                ..authors_code
            },
        }
    }

    /// Children per generation that come from tournaments (N - E).
    pub fn children(&self) -> usize {
        self.population - self.elites
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

/// The largest population: each individual is 6664 f32 (26 KB) in every process
/// that holds the population and one EvalJob per generation; 10,000 of them are
/// 266 MB per copy and hours of simulation per generation.
pub const MAX_POPULATION: u64 = 10_000;
/// The largest Gaussian scale: genes start N(0, 0.3^2) and actions saturate at
/// |x W| of a few units, so a scale of 10 already replaces a policy by noise. Far
/// below f32's range, in which the GA draws.
pub const MAX_MUTATION_SCALE: f64 = 10.0;
/// The range of a mutation's scale (sigma, std), wherever one is given.
pub const MUTATION_SCALE: Valid = Valid::real(0.0, MAX_MUTATION_SCALE);

/// The full keys of a [`Mutation`]'s fields in the section that holds it.
#[derive(Clone, Copy, Debug)]
pub struct MutationKeys {
    pub sigma: &'static str,
    pub gene_prob: &'static str,
    pub std: &'static str,
}

impl MutationKeys {
    /// A mutation's numeric fields under these keys with their ranges; the other
    /// variant's (all of them for None: the section chose no mutation) unset. One
    /// table for every section that holds a mutation (the GA's, NS-LC's).
    pub fn fields(self, mutation: Option<&Mutation>) -> Vec<Field> {
        let (sigma, gene_prob, std) = match mutation {
            Some(&Mutation::Additive { sigma }) => (Some(sigma), None, None),
            Some(&Mutation::Multiplicative { gene_prob, std }) => (None, Some(gene_prob), Some(std)),
            None => (None, None, None),
        };
        vec![
            Field::maybe(self.sigma, sigma, MUTATION_SCALE),
            Field::maybe(self.gene_prob, gene_prob, Valid::PROBABILITY),
            Field::maybe(self.std, std, MUTATION_SCALE),
        ]
    }
}

impl Section for GaConfig {
    fn fields(&self) -> Vec<Field> {
        let mut fields = vec![
            // A tournament needs two individuals to compare.
            Field::new("ga.population", self.population, Valid::whole(2, MAX_POPULATION)),
            // Below the population (a rule): at least one child comes from a tournament.
            Field::new("ga.elites", self.elites, Valid::whole(0, MAX_POPULATION - 1)),
            // Drawn with replacement, so it may exceed the population; past that
            // the most novel individual always wins.
            Field::new("ga.tournament_size", self.tournament_size, Valid::whole(1, MAX_POPULATION)),
            Field::new("ga.mutation_prob", self.mutation_prob, Valid::PROBABILITY),
            // 0 would start every individual as the same all-zero policy.
            Field::new("ga.init_std", self.init_std, Valid::above(0.0, MAX_MUTATION_SCALE)),
            // 0 would start every policy blind to where it is.
            Field::new("ga.init_position_scale", self.init_position_scale, Valid::above(0.0, 1.0)),
            // Below 1 (a rule): at 1 a line's score would never see its own episodes.
            Field::new("ga.lineage_weight", self.lineage_weight, Valid::PROBABILITY),
        ];
        let keys = MutationKeys { sigma: "ga.mutation.sigma", gene_prob: "ga.mutation.gene_prob", std: "ga.mutation.std" };
        fields.extend(keys.fields(Some(&self.mutation)));
        fields
    }

    fn rules(&self) -> Vec<Rule> {
        vec![
            Rule::new(self.elites < self.population, || {
                format!("ga.elites = {} must be less than ga.population = {}: elites alone make no new generation", self.elites, self.population)
            }),
            Rule::new(self.lineage_weight < 1.0, || {
                format!("ga.lineage_weight = {} must be below 1: at 1 a lineage's score never takes in its own episodes", self.lineage_weight)
            }),
        ]
    }
}

impl Default for GaConfig {
    fn default() -> GaConfig {
        GaConfig::for_preset(Preset::default())
    }
}

/// Novelty = mean distance to the `k` nearest archive BCs (docs/reference.md#novelty).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NoveltyConfig {
    pub k: usize,
}

impl NoveltyConfig {
    /// Both sources use K = 15; the preset argument keeps call sites uniform.
    pub fn for_preset(_preset: Preset) -> NoveltyConfig {
        NoveltyConfig { k: 15 }
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

impl Section for NoveltyConfig {
    fn fields(&self) -> Vec<Field> {
        // Each novelty query keeps its k nearest in a sorted buffer, and novelty is
        // their mean: both sources use 15; past 1,000 the mean is over the whole
        // archive of the first generations and each query is that much slower.
        vec![Field::new("novelty.k", self.k, Valid::whole(1, 1_000))]
    }
}

impl Default for NoveltyConfig {
    fn default() -> NoveltyConfig {
        NoveltyConfig::for_preset(Preset::default())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_hold_the_spec_numbers() {
        let code = GaConfig::for_preset(Preset::AuthorsCode);
        assert_eq!((code.population, code.elites, code.tournament_size, code.children()), (50, 5, 2, 45));
        assert_eq!(code.mutation_prob, 1.0);
        assert_eq!(code.mutation, Mutation::Multiplicative { gene_prob: 0.9, std: 0.1 });

        let paper = GaConfig::default();
        assert_eq!((paper.population, paper.elites, paper.tournament_size), (50, 5, 2));
        assert_eq!(paper.mutation_prob, PAPER_MUTATION_PROB);
        assert_eq!(paper.mutation, Mutation::Additive { sigma: 0.05 });
        assert_eq!((paper.init_std, code.init_std), (SOURCES_INIT_STD, SOURCES_INIT_STD));
        assert_eq!(SOURCES_INIT_STD as f32, crate::policy::INIT_STD);
        let plus = GaConfig::for_preset(Preset::NsrlPlus);
        assert_eq!(
            plus,
            GaConfig { init_std: NSRL_PLUS_INIT_STD, init_position_scale: NSRL_PLUS_INIT_POSITION_SCALE, lineage_weight: NSRL_PLUS_LINEAGE_WEIGHT, ..code }
        );
        assert_eq!((paper.lineage_weight, code.lineage_weight), (0.0, 0.0));
        assert_eq!((paper.init_position_scale, code.init_position_scale), (1.0, 1.0));

        assert_eq!(NoveltyConfig::default().k, 15);
        for p in Preset::ALL {
            GaConfig::for_preset(p).validate().unwrap();
            NoveltyConfig::for_preset(p).validate().unwrap();
        }
    }

    #[test]
    fn configs_round_trip_through_json() {
        for p in Preset::ALL {
            let ga = GaConfig::for_preset(p);
            let text = serde_json::to_string(&ga).unwrap();
            assert_eq!(serde_json::from_str::<GaConfig>(&text).unwrap(), ga);
        }
        let json = r#"{"population":10,"elites":1,"tournament_size":3,"mutation_prob":0.5,
                       "mutation":{"kind":"additive","sigma":0.2}}"#;
        let ga: GaConfig = serde_json::from_str(json).unwrap();
        assert_eq!(ga.mutation, Mutation::Additive { sigma: 0.2 });
        assert_eq!(ga.init_std, SOURCES_INIT_STD, "a config written before init_std existed ran with the sources' scale");
        assert_eq!(ga.init_position_scale, 1.0, "so did one written before init_position_scale existed");
        assert!(serde_json::from_str::<GaConfig>(&json.replace("\"elites\"", "\"elite\"")).is_err());
    }

    #[test]
    fn configs_round_trip_through_toml() {
        // The evolver writes its sections into the run's config.toml.
        #[derive(Debug, PartialEq, Serialize, Deserialize)]
        struct Sections {
            preset: Preset,
            ga: GaConfig,
            novelty: NoveltyConfig,
        }
        for p in Preset::ALL {
            let s = Sections { preset: p, ga: GaConfig::for_preset(p), novelty: NoveltyConfig::for_preset(p) };
            let text = toml::to_string(&s).unwrap();
            assert!(text.contains(&format!("preset = \"{p}\"")), "{text}");
            assert_eq!(toml::from_str::<Sections>(&text).unwrap(), s, "{text}");
        }
    }

    #[test]
    fn validation_names_the_bad_field() {
        let bad = |f: fn(&mut GaConfig)| {
            let mut c = GaConfig::default();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert!(bad(|c| c.elites = 51).contains("ga.elites"));
        assert!(bad(|c| c.population = 0).contains("ga.population"));
        assert!(bad(|c| c.tournament_size = 0).contains("ga.tournament_size"));
        assert!(bad(|c| c.mutation_prob = 1.5).contains("ga.mutation_prob"));
        assert!(bad(|c| c.init_std = 0.0).contains("ga.init_std"));
        assert!(bad(|c| c.mutation = Mutation::Additive { sigma: -1.0 }).contains("sigma"));
        assert!(bad(|c| c.mutation = Mutation::Multiplicative { gene_prob: 0.9, std: f64::NAN }).contains("std"));
        assert!(NoveltyConfig { k: 0 }.validate().is_err());
    }
}
