//! A run's whole configuration, as saved in `RUN_DIR/config.toml`: the run itself,
//! the transport, and the algorithm sections expanded from the chosen preset.

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};
use shared::config::{RunSection, CONFIG_FILE};
use shared::transport::TransportConfig;

use crate::config::{GaConfig, NoveltyConfig};

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub run: RunSection,
    pub transport: TransportConfig,
    pub ga: GaConfig,
    pub novelty: NoveltyConfig,
}

impl RunConfig {
    pub fn validate(&self) -> anyhow::Result<()> {
        self.run.run_id()?;
        self.transport.validate()?;
        self.ga.validate()?;
        self.novelty.validate()?;
        anyhow::ensure!(self.run.success_threshold > 0.0, "run.success_threshold must be positive");
        anyhow::ensure!(self.run.checkpoint_every >= 1, "run.checkpoint_every must be at least 1");
        Ok(())
    }

    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = run_dir.join(CONFIG_FILE);
        let text = toml::to_string_pretty(self).context("serialise config")?;
        std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
    }

    pub fn load(run_dir: &Path) -> anyhow::Result<RunConfig> {
        let path = run_dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display()))?;
        let cfg: RunConfig = toml::from_str(&text).with_context(|| format!("bad config {}", path.display()))?;
        cfg.validate().with_context(|| format!("bad config {}", path.display()))?;
        Ok(cfg)
    }
}
