//! Learner snapshots in the run directory, so that a resumed run's learner goes on
//! exactly where it was instead of with a fresh critic (its replay comes back from
//! the recordings, see `serve::Learner::warm_up`).
//!
//! A snapshot is a [`LearnerState`]: the critic, the target critic, the critic's
//! Adam moments and step counts, and the actor's Adam moments and step counts where
//! they persist across copies (`ddpg.reset_actor_optimizer = false`, the
//! authors-code preset). It is one safetensors file, metadata `format` =
//! [`FORMAT`], tensors `critic`, `target_critic`, `critic_adam.exp_avg`,
//! `critic_adam.exp_avg_sq` (F32, flat in parameter order), `critic_adam.steps`
//! (I64, one per tensor) and the same three `actor_adam.*` when present.
//!
//! A learner saves one before it trains on the first job of each generation:
//! `RUN_DIR/learners/learner-<id>.before-gen-<G>.safetensors` holds what it had
//! learned from generations 0..G; and one when it leaves between jobs (labelled
//! for the generation after its last job: with one learner, the state after a
//! whole generation, which a run resumed at the next generation needs). The
//! evolver resumes at a generation boundary G; at its first job (of generation G)
//! the learner loads the newest snapshot taken before G or at it. A few are kept,
//! so that an evolver resumed from an older periodic checkpoint (after a kill -9)
//! still finds one. Files are written atomically; one that cannot be read is passed
//! over for the next older one.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use anyhow::{bail, ensure, Context};
use safetensors::tensor::{Dtype, SafeTensors, TensorView};

use crate::adam::AdamState;
use crate::ddpg::{Ddpg, LearnerState};

/// The folder of the snapshots inside a run directory.
pub const SNAPSHOT_DIR: &str = "learners";
/// The `format` metadata of a snapshot file.
pub const FORMAT: &str = "nsrl.learner-state.v2";
const FORMAT_KEY: &str = "format";
const CRITIC: &str = "critic";
const TARGET_CRITIC: &str = "target_critic";
const CRITIC_ADAM: &str = "critic_adam";
const ACTOR_ADAM: &str = "actor_adam";

/// A learner state as the bytes of a snapshot file.
pub fn to_bytes(state: &LearnerState) -> anyhow::Result<Vec<u8>> {
    let mut tensors: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    let mut f32s = |name: String, v: &[f32]| tensors.push((name, Dtype::F32, vec![v.len()], v.iter().flat_map(|x| x.to_le_bytes()).collect()));
    f32s(CRITIC.into(), &state.critic);
    f32s(TARGET_CRITIC.into(), &state.target_critic);
    let adams = [(CRITIC_ADAM, Some(&state.critic_adam)), (ACTOR_ADAM, state.actor_adam.as_ref())];
    for (prefix, adam) in adams.iter().filter_map(|(p, a)| a.map(|a| (p, a))) {
        f32s(format!("{prefix}.exp_avg"), &adam.exp_avg);
        f32s(format!("{prefix}.exp_avg_sq"), &adam.exp_avg_sq);
    }
    for (prefix, adam) in adams.iter().filter_map(|(p, a)| a.map(|a| (p, a))) {
        tensors.push((format!("{prefix}.steps"), Dtype::I64, vec![adam.steps.len()], adam.steps.iter().flat_map(|x| x.to_le_bytes()).collect()));
    }
    let views = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| Ok((name.clone(), TensorView::new(*dtype, shape.clone(), bytes)?)))
        .collect::<Result<Vec<_>, safetensors::SafeTensorError>>()
        .map_err(|e| anyhow::anyhow!("cannot lay out a learner snapshot: {e:?}"))?;
    let metadata = Some(HashMap::from([(FORMAT_KEY.to_string(), FORMAT.to_string())]));
    safetensors::serialize(views, &metadata).map_err(|e| anyhow::anyhow!("cannot serialise a learner snapshot: {e:?}"))
}

/// The learner state in a snapshot file's bytes; refuses anything else, by name.
pub fn from_bytes(bytes: &[u8]) -> anyhow::Result<LearnerState> {
    let (_, metadata) = SafeTensors::read_metadata(bytes).map_err(|e| anyhow::anyhow!("not a safetensors file: {e:?}"))?;
    let format = metadata.metadata().as_ref().and_then(|m| m.get(FORMAT_KEY)).map(String::as_str);
    ensure!(format == Some(FORMAT), "format {format:?}, expected {FORMAT:?} (a snapshot of an older learner holds no Adam state)");
    let file = SafeTensors::deserialize(bytes).map_err(|e| anyhow::anyhow!("not a safetensors file: {e:?}"))?;
    let raw = |name: &str, dtype: Dtype| -> anyhow::Result<Option<Vec<u8>>> {
        match file.tensor(name) {
            Ok(t) if t.dtype() == dtype && t.shape().len() == 1 => Ok(Some(t.data().to_vec())),
            Ok(t) => bail!("tensor {name:?} is {:?} {:?}, expected a flat {dtype:?}", t.dtype(), t.shape()),
            Err(_) => Ok(None),
        }
    };
    let f32s = |name: &str| -> anyhow::Result<Option<Vec<f32>>> {
        Ok(raw(name, Dtype::F32)?.map(|b| b.chunks_exact(4).map(|c| f32::from_le_bytes(c.try_into().expect("4 bytes"))).collect()))
    };
    let needed = |name: &str| -> anyhow::Result<Vec<f32>> { f32s(name)?.with_context(|| format!("no tensor {name:?}")) };
    let adam = |prefix: &str| -> anyhow::Result<Option<AdamState>> {
        let steps = raw(&format!("{prefix}.steps"), Dtype::I64)?.map(|b| b.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().expect("8 bytes"))).collect());
        match (f32s(&format!("{prefix}.exp_avg"))?, f32s(&format!("{prefix}.exp_avg_sq"))?, steps) {
            (Some(exp_avg), Some(exp_avg_sq), Some(steps)) => Ok(Some(AdamState { exp_avg, exp_avg_sq, steps })),
            (None, None, None) => Ok(None),
            _ => bail!("{prefix} is incomplete"),
        }
    };
    Ok(LearnerState {
        critic: needed(CRITIC)?,
        target_critic: needed(TARGET_CRITIC)?,
        critic_adam: adam(CRITIC_ADAM)?.context("no critic_adam tensors")?,
        actor_adam: adam(ACTOR_ADAM)?,
    })
}

/// Writes `ddpg`'s state to `path`, atomically.
pub fn save(ddpg: &Ddpg, path: &Path) -> anyhow::Result<()> {
    shared::atomic_file::write(path, &to_bytes(&ddpg.state()?)?)
}

/// Loads the state at `path` into `ddpg` (nothing changes when it cannot).
pub fn load(ddpg: &mut Ddpg, path: &Path) -> anyhow::Result<()> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read {}", path.display()))?;
    let state = from_bytes(&bytes).with_context(|| format!("{}", path.display()))?;
    ddpg.restore(&state).with_context(|| format!("{}", path.display()))
}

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
                match load(ddpg, &path) {
                    Ok(()) => {
                        restored = Some(g);
                        break;
                    }
                    Err(e) => eprintln!("learner {}: passing over a snapshot it cannot load: {e:#}", self.learner_id),
                }
            }
        }
        if self.last_saved.is_none_or(|g| generation > g) {
            self.save(ddpg, generation)?;
        }
        Ok(restored)
    }

    /// Call when leaving between jobs, the last one done of `last_generation`: saves
    /// the state as the one before `last_generation + 1` (unless one is saved already).
    pub fn on_leaving(&mut self, ddpg: &Ddpg, last_generation: u32) -> anyhow::Result<()> {
        let next = last_generation.saturating_add(1);
        if self.last_saved.is_none_or(|g| next > g) {
            self.save(ddpg, next)?;
        }
        Ok(())
    }

    fn save(&mut self, ddpg: &Ddpg, generation: u32) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir).with_context(|| format!("cannot create {}", self.dir.display()))?;
        save(ddpg, &self.path(generation))?;
        self.last_saved = Some(generation);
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
        assert_eq!(again.state().unwrap(), first.state().unwrap());
        // Only the first job looks.
        assert_eq!(resumed.before_job(&mut again, 4).unwrap(), None);
        // A damaged snapshot is passed over for the next older one.
        let snapshot_4 = dir.path().join(SNAPSHOT_DIR).join("learner-7.before-gen-4.safetensors");
        std::fs::write(&snapshot_4, b"not safetensors").unwrap();
        assert_eq!(Snapshots::new(dir.path(), 7, 3).before_job(&mut learner(4), 4).unwrap(), Some(3));
        // Resumed before every snapshot kept: a fresh critic.
        let mut early = learner(3);
        assert_eq!(Snapshots::new(dir.path(), 7, 3).before_job(&mut early, 1).unwrap(), None);
        // Written atomically: no temp file is left beside them.
        assert!(!dir.path().join(SNAPSHOT_DIR).read_dir().unwrap().any(|e| e.unwrap().path().extension().is_some_and(|x| x == "tmp")));
    }

    /// A learner with a replay of seeded random episodes, trained a little.
    fn trained(preset: Preset, seed: u64) -> Ddpg {
        use rand::{Rng, SeedableRng};
        let mut ddpg = Ddpg::new(DdpgConfig { batch_size: 32, ..DdpgConfig::preset(preset) }, Device::Cpu, seed).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..3 {
            let obs: Vec<[f32; 30]> = (0..=40).map(|_| std::array::from_fn(|_| rng.gen_range(-1.0..1.0))).collect();
            let act: Vec<[f32; 8]> = (0..40).map(|_| std::array::from_fn(|_| rng.gen_range(-30.0..30.0))).collect();
            ddpg.push_episode(&obs, &act).unwrap();
        }
        let policy: Vec<f32> = (0..shared::policy::PARAM_COUNT).map(|_| rng.gen_range(-0.03..0.03)).collect();
        ddpg.improve(&policy, [1.0, 2.0], 12).unwrap();
        ddpg
    }

    #[test]
    fn a_snapshot_round_trip_restores_a_learner_whose_next_job_is_the_original_s() {
        let dir = tempfile::tempdir().unwrap();
        for preset in [Preset::Paper, Preset::AuthorsCode] {
            let mut original = trained(preset, 1);
            let path = dir.path().join(format!("{preset}.safetensors"));
            save(&original, &path).unwrap();
            let state = original.state().unwrap();
            assert_eq!(from_bytes(&std::fs::read(&path).unwrap()).unwrap(), state);
            // Another critic seed: only the snapshot makes it the original.
            let mut restored = trained(preset, 2);
            assert_ne!(restored.state().unwrap(), state);
            load(&mut restored, &path).unwrap();
            assert_eq!(restored.state().unwrap(), state);
            let policy = vec![0.01f32; shared::policy::PARAM_COUNT];
            let next = |d: &mut Ddpg| {
                d.reseed_sampling(7);
                d.improve(&policy, [-1.0, 0.5], 9).unwrap().0
            };
            let (a, b) = (next(&mut original), next(&mut restored));
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{preset}: the next job differs");
            assert_eq!(original.state().unwrap(), restored.state().unwrap());
        }
    }

    #[test]
    fn damaged_or_foreign_snapshot_bytes_are_refused_by_name() {
        let bytes = to_bytes(&trained(Preset::AuthorsCode, 1).state().unwrap()).unwrap();
        let err = format!("{:#}", from_bytes(&bytes[..bytes.len() - 9]).unwrap_err());
        assert!(err.contains("safetensors"), "{err}");
        // A critic-only file of the older learner: no format, no Adam state.
        let critic = vec![0u8; 8];
        let old = safetensors::serialize([("critic", TensorView::new(Dtype::F32, vec![2], &critic).unwrap())], &None).unwrap();
        let err = format!("{:#}", from_bytes(&old).unwrap_err());
        assert!(err.contains("holds no Adam state"), "{err}");
        // Half an optimiser's tensors.
        let state = trained(Preset::Paper, 1).state().unwrap();
        let mut tensors: Vec<(String, Vec<u8>, usize)> = vec![
            ("critic".into(), state.critic.iter().flat_map(|v| v.to_le_bytes()).collect(), state.critic.len()),
            ("target_critic".into(), state.target_critic.iter().flat_map(|v| v.to_le_bytes()).collect(), state.critic.len()),
        ];
        tensors.push(("critic_adam.exp_avg".into(), tensors[0].1.clone(), state.critic.len()));
        let views: Vec<(String, TensorView)> = tensors.iter().map(|(n, b, len)| (n.clone(), TensorView::new(Dtype::F32, vec![*len], b).unwrap())).collect();
        let meta = Some(HashMap::from([(FORMAT_KEY.to_string(), FORMAT.to_string())]));
        let err = format!("{:#}", from_bytes(&safetensors::serialize(views, &meta).unwrap()).unwrap_err());
        assert!(err.contains("critic_adam is incomplete"), "{err}");
    }

    #[test]
    fn leaving_saves_the_state_for_the_next_generation_once() {
        let dir = tempfile::tempdir().unwrap();
        let mut ddpg = trained(Preset::Paper, 1);
        let mut snaps = Snapshots::new(dir.path(), 2, 5);
        snaps.before_job(&mut ddpg, 4).unwrap();
        ddpg.improve(&vec![0.0; shared::policy::PARAM_COUNT], [1.0, 1.0], 3).unwrap();
        snaps.on_leaving(&ddpg, 4).unwrap();
        let kept: Vec<u32> = snaps.list().into_iter().map(|(g, _)| g).collect();
        assert_eq!(kept, [4, 5]);
        // A run resumed at generation 5 continues with the state after generation 4's jobs.
        let mut resumed = trained(Preset::Paper, 3);
        assert_eq!(Snapshots::new(dir.path(), 2, 5).before_job(&mut resumed, 5).unwrap(), Some(5));
        assert_eq!(resumed.state().unwrap(), ddpg.state().unwrap());
        // Leaving again after generation 4 (nothing new done) overwrites nothing newer.
        let before = std::fs::read(dir.path().join(SNAPSHOT_DIR).join("learner-2.before-gen-5.safetensors")).unwrap();
        let mut later = Snapshots::new(dir.path(), 2, 5);
        later.before_job(&mut resumed, 5).unwrap();
        later.on_leaving(&resumed, 4).unwrap();
        assert_eq!(std::fs::read(dir.path().join(SNAPSHOT_DIR).join("learner-2.before-gen-5.safetensors")).unwrap(), before);
    }
}
