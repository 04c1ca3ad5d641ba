//! checkpoint.json as any reader finds it: JSON whose common part ([`Progress`]) is
//! checked, the search method's part left as it is for the evolver to type. The
//! newest checkpoint is read, else the previous one (`checkpoint.prev.json`).

use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Deserialize;

use super::{Progress, CHECKPOINT_FILE, PREVIOUS_CHECKPOINT_FILE, UNREADABLE_CHECKPOINT_FILE};
use crate::cli::OrBadInput;

/// A checkpoint as read from disk, before the method that reads its own part is
/// known: JSON with the common part checked, the rest as it is.
#[derive(Clone, Debug, PartialEq)]
pub struct LoadedCheckpoint {
    pub progress: Progress,
    pub json: serde_json::Value,
}

/// The newest checkpoint's path.
pub fn checkpoint_path(run_dir: &Path) -> PathBuf {
    run_dir.join(CHECKPOINT_FILE)
}

impl LoadedCheckpoint {
    /// The whole checkpoint as `T` (the evolver's `Checkpoint<its method's state>`).
    pub fn typed<T: serde::de::DeserializeOwned>(&self) -> serde_json::Result<T> {
        serde_json::from_value(self.json.clone())
    }

    /// Whether the run has checkpointed: it has run and can only be resumed.
    pub fn exists(run_dir: &Path) -> bool {
        checkpoint_path(run_dir).exists() || run_dir.join(PREVIOUS_CHECKPOINT_FILE).exists()
    }

    /// One checkpoint file, with its common part checked.
    pub fn read(path: &Path) -> anyhow::Result<LoadedCheckpoint> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {} (the run has no checkpoint to resume from)", path.display()))?;
        let json: serde_json::Value = serde_json::from_slice(&bytes).with_context(|| format!("{} is corrupt", path.display()))?;
        let progress = Progress::deserialize(&json).with_context(|| format!("{} is corrupt", path.display()))?;
        Ok(LoadedCheckpoint { progress, json })
    }

    /// The newest checkpoint or, when it is unreadable, the previous one (with a
    /// one-line warning); whether the previous one it is.
    fn load_either(run_dir: &Path) -> anyhow::Result<(LoadedCheckpoint, bool)> {
        let newest = match LoadedCheckpoint::read(&checkpoint_path(run_dir)) {
            Ok(c) => return Ok((c, false)),
            Err(e) => e,
        };
        let previous_path = run_dir.join(PREVIOUS_CHECKPOINT_FILE);
        // Neither readable: the run directory given cannot be resumed (bad input).
        if !previous_path.exists() {
            return Err(newest).or_bad_input();
        }
        let previous = LoadedCheckpoint::read(&previous_path).with_context(|| format!("{newest:#}; and the previous checkpoint is unreadable too")).or_bad_input()?;
        tracing::warn!("{newest:#}; going on from {} (generation {})", previous_path.display(), previous.progress.generation);
        Ok((previous, true))
    }

    /// The checkpoint a resume goes on from: the newest, else the previous one.
    pub fn load(run_dir: &Path) -> anyhow::Result<LoadedCheckpoint> {
        LoadedCheckpoint::load_either(run_dir).map(|(c, _)| c)
    }

    /// [`LoadedCheckpoint::load`] for the run's owner (the evolver, holding the run's
    /// lock): when it falls back on the previous checkpoint, the unreadable newest is
    /// moved aside and the previous one put in its place, so the next save keeps a
    /// good previous and every reader of the run directory sees the checkpoint the run
    /// goes on from.
    pub fn load_to_resume(run_dir: &Path) -> anyhow::Result<LoadedCheckpoint> {
        let (checkpoint, fell_back) = LoadedCheckpoint::load_either(run_dir)?;
        if fell_back {
            let newest = checkpoint_path(run_dir);
            if newest.exists() {
                let aside = run_dir.join(UNREADABLE_CHECKPOINT_FILE);
                std::fs::rename(&newest, &aside).with_context(|| format!("cannot move {} aside to {}", newest.display(), aside.display()))?;
            }
            let bytes = std::fs::read(run_dir.join(PREVIOUS_CHECKPOINT_FILE)).context("cannot read the previous checkpoint again")?;
            crate::atomic_file::write(&newest, &bytes)?;
        }
        Ok(checkpoint)
    }
}
