//! Critic snapshots in the run directory, so that a resumed run's learner goes on
//! with the critic it had instead of a fresh one (its replay comes back from the
//! recordings, see `serve::Learner::warm_up`).
//!
//! A learner saves its critics before it trains on the first job of each
//! generation: `RUN_DIR/learners/learner-<id>.before-gen-<G>.safetensors` holds what
//! it had learned from generations 0..G. The evolver resumes at a generation
//! boundary G; at its first job (of generation G) the learner loads the newest
//! snapshot taken before G or at it. A few are kept, so that an evolver resumed
//! from an older periodic checkpoint (after a kill -9) still finds one.

use std::path::{Path, PathBuf};

use anyhow::Context;

use crate::ddpg::Ddpg;

/// The folder of the snapshots inside a run directory.
pub const SNAPSHOT_DIR: &str = "learners";

pub struct Snapshots {
    dir: PathBuf,
    learner_id: u32,
    /// Snapshots kept per learner.
    keep: usize,
    /// The generation of the last snapshot saved; None until the first job.
    last_saved: Option<u32>,
}

impl Snapshots {
    pub fn new(run_dir: &Path, learner_id: u32, keep: usize) -> Snapshots {
        Snapshots { dir: run_dir.join(SNAPSHOT_DIR), learner_id, keep: keep.max(1), last_saved: None }
    }

    fn prefix(&self) -> String {
        format!("learner-{}.before-gen-", self.learner_id)
    }

    fn path(&self, generation: u32) -> PathBuf {
        self.dir.join(format!("{}{generation}.safetensors", self.prefix()))
    }

    /// This learner's snapshots, by generation, oldest first.
    pub fn list(&self) -> Vec<(u32, PathBuf)> {
        let prefix = self.prefix();
        let mut found: Vec<(u32, PathBuf)> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                let generation = name.strip_prefix(&prefix)?.strip_suffix(".safetensors")?.parse().ok()?;
                Some((generation, e.path()))
            })
            .collect();
        found.sort();
        found
    }

    /// Call before training on a job of `generation`. The first call continues
    /// from the newest readable snapshot taken at or before `generation`, if there
    /// is one (returns its generation; an unreadable one is reported and passed
    /// over); the first job of each newer generation saves one.
    pub fn before_job(&mut self, ddpg: &mut Ddpg, generation: u32) -> anyhow::Result<Option<u32>> {
        let mut restored = None;
        // Only the first job looks (it is also the first to save).
        if self.last_saved.is_none() {
            for (g, path) in self.list().into_iter().rev().filter(|(g, _)| *g <= generation) {
                match ddpg.load_critics(&path) {
                    Ok(()) => {
                        restored = Some(g);
                        break;
                    }
                    Err(e) => eprintln!("learner {}: passing over a critic snapshot it cannot load: {e:#}", self.learner_id),
                }
            }
        }
        if self.last_saved.is_none_or(|g| generation > g) {
            self.save(ddpg, generation)?;
            self.last_saved = Some(generation);
        }
        Ok(restored)
    }

    fn save(&self, ddpg: &Ddpg, generation: u32) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir).with_context(|| format!("cannot create {}", self.dir.display()))?;
        let path = self.path(generation);
        // Written aside and renamed: a learner killed mid-write leaves no torn file.
        let partial = path.with_extension("partial");
        ddpg.save_critics(&partial)?;
        std::fs::rename(&partial, &path).with_context(|| format!("cannot rename {} to {}", partial.display(), path.display()))?;
        let all = self.list();
        for (_, old) in all.iter().take(all.len().saturating_sub(self.keep)) {
            let _ = std::fs::remove_file(old);
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::{DdpgConfig, Preset};
    use tch::Device;

    fn learner(seed: u64) -> Ddpg {
        Ddpg::new(DdpgConfig::preset(Preset::Paper), Device::Cpu, seed).unwrap()
    }

    #[test]
    fn continues_from_the_newest_snapshot_not_after_its_generation_and_keeps_a_few() {
        let dir = tempfile::tempdir().unwrap();
        let mut first = learner(1);
        let mut snaps = Snapshots::new(dir.path(), 7, 3);
        // A fresh run: nothing to continue from; one snapshot per generation.
        assert_eq!(snaps.before_job(&mut first, 0).unwrap(), None);
        for generation in [0, 1, 1, 2, 3, 4] {
            snaps.before_job(&mut first, generation).unwrap();
        }
        let kept: Vec<u32> = snaps.list().into_iter().map(|(g, _)| g).collect();
        assert_eq!(kept, [2, 3, 4]);
        // Another learner id has none of these.
        assert!(Snapshots::new(dir.path(), 8, 3).list().is_empty());

        // Resumed at generation 3 (the evolver's checkpoint): snapshot 3, not 4.
        let mut again = learner(2);
        let mut resumed = Snapshots::new(dir.path(), 7, 3);
        assert_eq!(resumed.before_job(&mut again, 3).unwrap(), Some(3));
        assert_eq!(again.critic().to_flat().unwrap(), first.critic().to_flat().unwrap());
        // Only the first job looks.
        assert_eq!(resumed.before_job(&mut again, 4).unwrap(), None);
        // A damaged snapshot is passed over for the next older one.
        let snapshot_4 = dir.path().join(SNAPSHOT_DIR).join("learner-7.before-gen-4.safetensors");
        std::fs::write(&snapshot_4, b"not safetensors").unwrap();
        assert_eq!(Snapshots::new(dir.path(), 7, 3).before_job(&mut learner(4), 4).unwrap(), Some(3));
        // Resumed before every snapshot kept: a fresh critic.
        let mut early = learner(3);
        assert_eq!(Snapshots::new(dir.path(), 7, 3).before_job(&mut early, 1).unwrap(), None);
        assert!(!dir.path().join(SNAPSHOT_DIR).read_dir().unwrap().any(|e| e.unwrap().path().extension().is_some_and(|x| x == "partial")));
    }
}
