//! A run's whole configuration as typed structs, saved fully resolved (presets
//! expanded) as `RUN_DIR/config.toml`, which every process of the run reads.
//!
//! - [`preset`]: `paper` (default) and `authors-code`.
//! - [`ga`]: the GA and novelty settings (SPEC.md §3-4).
//! - [`rl`], [`ddpg`]: NS-RL's improvement step and its DDPG (SPEC.md §5).
//! - [`RunSection`] and [`crate::transport::TransportConfig`]: the run and its plumbing.

pub mod ddpg;
pub mod ga;
pub mod preset;
pub mod rl;

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

pub use ddpg::{DdpgConfig, ReplayKind, RewardBonus};
pub use ga::{GaConfig, Mutation, NoveltyConfig};
pub use preset::{Preset, UnknownPreset};
pub use rl::{Replacement, RlStepConfig};

use crate::env::{EnvName, EnvSpec};
use crate::transport::{RunId, TransportConfig};

/// File name of the resolved configuration inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";

/// Which search runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    NsGa,
    NsRl,
}

impl Algo {
    pub fn as_str(self) -> &'static str {
        match self {
            Algo::NsGa => "ns-ga",
            Algo::NsRl => "ns-rl",
        }
    }
}

impl std::str::FromStr for Algo {
    type Err = String;
    fn from_str(s: &str) -> Result<Algo, String> {
        match s {
            "ns-ga" => Ok(Algo::NsGa),
            "ns-rl" => Ok(Algo::NsRl),
            _ => Err(format!("unknown algorithm {s:?}; valid choices: ns-ga, ns-rl")),
        }
    }
}

/// What run this is and what it searches.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// 8 hex digits; names the run's shared memory.
    pub run_id: String,
    pub env: EnvName,
    pub algo: Algo,
    /// The preset the algorithm sections were expanded from.
    pub preset: String,
    pub seed: u64,
    /// Stop after this many generations if the goal is not reached first.
    pub generations: u32,
    /// Success when the final distance to the goal is below this.
    pub success_threshold: f64,
    /// Stop as soon as an episode reaches the goal.
    pub stop_at_goal: bool,
    /// Write a checkpoint every this many generations.
    pub checkpoint_every: u32,
}

impl RunSection {
    pub fn run_id(&self) -> anyhow::Result<RunId> {
        RunId::parse(&self.run_id)
    }

    pub fn env_spec(&self) -> EnvSpec {
        self.env.spec().with_success_threshold(self.success_threshold)
    }
}

/// Everything a run is: what config.toml holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub run: RunSection,
    pub transport: TransportConfig,
    pub ga: GaConfig,
    pub novelty: NoveltyConfig,
    pub rl: RlStepConfig,
    pub ddpg: DdpgConfig,
}

impl RunConfig {
    /// The configuration of a new run from a preset.
    pub fn from_preset(run: RunSection, preset: Preset) -> RunConfig {
        RunConfig {
            run: RunSection { preset: preset.name().to_string(), ..run },
            transport: TransportConfig::default(),
            ga: GaConfig::for_preset(preset),
            novelty: NoveltyConfig::for_preset(preset),
            rl: RlStepConfig::for_preset(preset),
            ddpg: DdpgConfig::preset(preset),
        }
    }

    pub fn validate(&self) -> anyhow::Result<()> {
        self.run.run_id()?;
        self.run.preset.parse::<Preset>().map_err(|e| anyhow::anyhow!("run.preset: {e}"))?;
        anyhow::ensure!(self.run.success_threshold > 0.0, "run.success_threshold must be positive");
        anyhow::ensure!(self.run.checkpoint_every >= 1, "run.checkpoint_every must be at least 1");
        self.transport.validate()?;
        self.ga.validate()?;
        self.novelty.validate()?;
        self.rl.validate(self.ga.population)?;
        self.ddpg.validate()?;
        Ok(())
    }

    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = run_dir.join(CONFIG_FILE);
        let text = toml::to_string_pretty(self).context("serialise config")?;
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    pub fn load(run_dir: &Path) -> anyhow::Result<RunConfig> {
        let path = run_dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {} (is {} a run directory?)", path.display(), run_dir.display()))?;
        let cfg: RunConfig = toml::from_str(&text).with_context(|| format!("bad config {}", path.display()))?;
        cfg.validate().with_context(|| format!("bad config {}", path.display()))?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_section() -> RunSection {
        RunSection {
            run_id: "0000abcd".into(),
            env: EnvName::AntPush,
            algo: Algo::NsRl,
            preset: String::new(),
            seed: 3,
            generations: 10,
            success_threshold: 5.0,
            stop_at_goal: true,
            checkpoint_every: 10,
        }
    }

    #[test]
    fn config_round_trips_through_its_file() {
        let dir = tempfile::tempdir().unwrap();
        for preset in Preset::ALL {
            let cfg = RunConfig::from_preset(run_section(), preset);
            cfg.validate().unwrap();
            cfg.save(dir.path()).unwrap();
            assert_eq!(RunConfig::load(dir.path()).unwrap(), cfg);
            assert_eq!(cfg.run.preset, preset.name());
        }
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        assert!(RunConfig::load(dir.path()).unwrap_err().to_string().contains("run directory"));
        std::fs::write(dir.path().join(CONFIG_FILE), "[run]\nseed = 1\n").unwrap();
        let err = format!("{:#}", RunConfig::load(dir.path()).unwrap_err());
        assert!(err.contains("config.toml"), "{err}");
        let mut cfg = RunConfig::from_preset(run_section(), Preset::Paper);
        cfg.ga.elites = 99;
        cfg.save(dir.path()).unwrap();
        let err = format!("{:#}", RunConfig::load(dir.path()).unwrap_err());
        assert!(err.contains("ga.elites"), "{err}");
    }
}
