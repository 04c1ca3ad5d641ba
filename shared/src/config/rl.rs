//! NS-RL's improvement step (Algorithm 1, lines 13-31; docs/reference.md#rl-step), beside the DDPG
//! that does the training.

use serde::{Deserialize, Serialize};

use super::preset::Preset;
use super::valid::{Field, Section, Valid};

/// When an improved policy takes its original's place in the population.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Replacement {
    /// The paper: only if its novelty is higher than the original's.
    IfMoreNovel,
    /// The authors' code: always.
    Always,
}

/// Which goal each improved policy is trained towards (line 14).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Goals {
    /// Both sources: one goal, the BC of the generation's most novel individual.
    #[default]
    MostNovel,
    /// `nsrl+`: the i-th least novel individual is trained towards the BC of the
    /// i-th most novel, so the k improvements push towards k points of the frontier.
    PerPolicy,
    /// Each improved individual is trained towards a point `rl.outward_step` beyond
    /// its own BC, away from the mean of its K nearest known BCs: where novelty
    /// grows fastest from where it already goes (with `rl.improve = "most-novel"`,
    /// the frontier pushed outward).
    Outward,
}

/// Which individuals the improvement step trains (line 15).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Improve {
    /// Both sources: the k least novel.
    #[default]
    LeastNovel,
    /// The k most novel: the frontier, whose policies already go somewhere new.
    MostNovel,
}

/// How far beyond its own BC an [`Goals::Outward`] goal lies: half a maze cell
/// (docs/reference.md#mazes), a step a walking policy can take in one episode.
pub const OUTWARD_STEP: f64 = 4.0;

/// The largest outward step: a maze spans a few tens of units.
pub const MAX_OUTWARD_STEP: f64 = 1000.0;

fn outward_step() -> f64 {
    OUTWARD_STEP
}

/// When the improvement step runs against the evaluations (docs/reference.md#rl-overlap).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Schedule {
    /// Algorithm 1: evaluate, then improve while the sims wait, then evaluate the improved.
    #[default]
    Sequential,
    /// Steady state: a generation's learn jobs train while the next generation's
    /// population is evaluated, and their policies join that generation's selection pool.
    Overlapped,
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RlStepConfig {
    /// The k lowest-novelty individuals are improved each generation.
    pub k: usize,
    pub replacement: Replacement,
    /// Tournaments of the next generation see a replaced individual's new novelty
    /// (paper) or the novelty it had before improvement (the authors' code swaps
    /// policies after the scores are recorded).
    pub select_on_improved_novelty: bool,
    /// Absent from run directories older than the field: those had one goal.
    #[serde(default)]
    pub goals: Goals,
    /// Whether the improvement step waits for the evaluations or runs beside them;
    /// a config.toml from before the field ran sequentially.
    #[serde(default)]
    pub schedule: Schedule,
    /// Absent from run directories older than the field: those improved the least novel.
    #[serde(default)]
    pub improve: Improve,
    /// How far beyond its BC an outward goal lies (only `rl.goals = "outward"` uses it).
    #[serde(default = "outward_step")]
    pub outward_step: f64,
}

impl RlStepConfig {
    pub fn for_preset(preset: Preset) -> RlStepConfig {
        let authors_code = RlStepConfig { k: 10, replacement: Replacement::Always, select_on_improved_novelty: false, goals: Goals::MostNovel, schedule: Schedule::Sequential, improve: Improve::LeastNovel, outward_step: OUTWARD_STEP };
        match preset {
            Preset::Paper => RlStepConfig { replacement: Replacement::IfMoreNovel, select_on_improved_novelty: true, ..authors_code },
            Preset::AuthorsCode => authors_code,
            Preset::NsrlPlus => RlStepConfig { goals: Goals::PerPolicy, schedule: Schedule::Overlapped, ..authors_code },
        }
    }

    /// The section's own ranges; `rl.k <= ga.population` is a rule of [`super::RunConfig`].
    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

impl Section for RlStepConfig {
    fn fields(&self) -> Vec<Field> {
        // At least one policy is improved, else NS-RL silently is NS-GA; at most
        // the whole population (a rule of the run, which knows the population).
        vec![
            Field::new("rl.k", self.k, Valid::whole(1, super::ga::MAX_POPULATION)),
            Field::new("rl.outward_step", self.outward_step, Valid::above(0.0, MAX_OUTWARD_STEP)),
        ]
    }
}
