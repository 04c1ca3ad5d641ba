//! The parts of a run's `config.toml` that every process reads. The evolver writes
//! the whole file (every section, presets expanded) into the run directory; each
//! process deserialises the sections it needs.

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

use crate::env::{EnvName, EnvSpec};
use crate::transport::{RunId, TransportConfig};

/// File name of the resolved configuration inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";

/// Which search runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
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

/// The sections every process needs.
#[derive(Clone, Debug, Deserialize)]
pub struct CommonConfig {
    pub run: RunSection,
    pub transport: TransportConfig,
}

impl CommonConfig {
    pub fn load(run_dir: &Path) -> anyhow::Result<CommonConfig> {
        let path = run_dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path)
            .with_context(|| format!("cannot read {} (is {} a run directory?)", path.display(), run_dir.display()))?;
        let config: CommonConfig = toml::from_str(&text).with_context(|| format!("bad config {}", path.display()))?;
        config.transport.validate()?;
        config.run.run_id()?;
        Ok(config)
    }
}
