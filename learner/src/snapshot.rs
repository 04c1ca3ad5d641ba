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
//! A learner saves one when it finishes each learn job, before its result goes out:
//! `RUN_DIR/learners/learner-<id>.before-job-<J>.safetensors` holds its state before
//! learn job J (after every job below J that it did), and one before its first job.
//! Whenever the job in hand is not the one right after the job it finished (a
//! learner restarted after kill -9, a run resumed from its checkpoint, a job
//! re-issued after another learner died), it loads the newest snapshot taken at or
//! before that job. A snapshot is 0.1 MB; enough are kept to reach back to the
//! oldest checkpoint a resume can start from. Files are written atomically; one that
//! cannot be read is passed over for the next older one.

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
    /// The learn job whose "before" state the learner holds now; None until it
    /// knows (a learner that just started).
    holds_before: Option<u64>,
}

impl Snapshots {
    pub fn new(run_dir: &Path, learner_id: u32, keep: usize) -> Snapshots {
        Snapshots { dir: run_dir.join(SNAPSHOT_DIR), learner_id, keep: keep.max(2), holds_before: None }
    }

    fn prefix(&self) -> String {
        format!("learner-{}.before-job-", self.learner_id)
    }

    fn path(&self, job_id: u64) -> PathBuf {
        self.dir.join(format!("{}{job_id}.safetensors", self.prefix()))
    }

    /// This learner's snapshots, by the learn job they come before, oldest first.
    pub fn list(&self) -> Vec<(u64, PathBuf)> {
        let prefix = self.prefix();
        let mut found: Vec<(u64, PathBuf)> = std::fs::read_dir(&self.dir)
            .into_iter()
            .flatten()
            .flatten()
            .filter_map(|e| {
                let name = e.file_name().into_string().ok()?;
                let job_id = name.strip_prefix(&prefix)?.strip_suffix(".safetensors")?.parse().ok()?;
                Some((job_id, e.path()))
            })
            .collect();
        found.sort();
        found
    }

    /// Call before training on learn job `job_id`. Unless the learner holds the state
    /// it had right before this job (it finished the job before it), it continues
    /// from the newest readable snapshot taken at or before this job, if there is
    /// one (returns the job it was taken before; an unreadable one is reported and
    /// passed over). A learner restarted after kill -9, or one whose run was
    /// resumed, so goes on exactly where its predecessor was before the job; with
    /// several learners, "before" counts only the jobs this learner did.
    pub fn before_job(&mut self, ddpg: &mut Ddpg, job_id: u64) -> anyhow::Result<Option<u64>> {
        let mut restored = None;
        if self.holds_before != Some(job_id) {
            for (j, path) in self.list().into_iter().rev().filter(|(j, _)| *j <= job_id) {
                match load(ddpg, &path) {
                    Ok(()) => {
                        restored = Some(j);
                        break;
                    }
                    Err(e) => tracing::warn!("learner {}: passing over a snapshot it cannot load: {e:#}", self.learner_id),
                }
            }
        }
        self.holds_before = Some(job_id);
        if !self.path(job_id).exists() {
            self.save(ddpg, job_id)?;
        }
        Ok(restored)
    }

    /// Call once learn job `job_id` is done, before its result goes out: the state
    /// now is the one before the next job, and is saved as such, so that whatever
    /// happens to this process next, a successor can go on from it.
    pub fn after_job(&mut self, ddpg: &Ddpg, job_id: u64) -> anyhow::Result<()> {
        self.save(ddpg, job_id + 1)?;
        self.holds_before = Some(job_id + 1);
        Ok(())
    }

    fn save(&mut self, ddpg: &Ddpg, before_job: u64) -> anyhow::Result<()> {
        std::fs::create_dir_all(&self.dir).with_context(|| format!("cannot create {}", self.dir.display()))?;
        save(ddpg, &self.path(before_job))?;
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

    #[test]
    fn a_learner_that_lost_its_place_continues_from_the_newest_snapshot_at_or_before_its_job() {
        let dir = tempfile::tempdir().unwrap();
        let mut first = trained(Preset::Paper, 1);
        let mut snaps = Snapshots::new(dir.path(), 7, 3);
        let policy = vec![0.01f32; shared::policy::PARAM_COUNT];
        // A fresh run: nothing to continue from; the state before its first job is kept.
        assert_eq!(snaps.before_job(&mut first, 0).unwrap(), None);
        let mut states = vec![first.state().unwrap()];
        for job in 0..4 {
            assert_eq!(snaps.before_job(&mut first, job).unwrap(), None, "job {job} follows the one it finished");
            // As a learn job does: sampling seeded by the job.
            first.reseed_sampling(job);
            first.improve(&policy, [1.0, job as f32], 3).unwrap();
            snaps.after_job(&first, job).unwrap();
            states.push(first.state().unwrap());
        }
        let kept: Vec<u64> = snaps.list().into_iter().map(|(j, _)| j).collect();
        assert_eq!(kept, [2, 3, 4]);
        // Another learner id has none of these.
        assert!(Snapshots::new(dir.path(), 8, 3).list().is_empty());

        // Restarted (or resumed) at job 3: the state the first had before it.
        let mut again = trained(Preset::Paper, 2);
        let mut restarted = Snapshots::new(dir.path(), 7, 3);
        assert_eq!(restarted.before_job(&mut again, 3).unwrap(), Some(3));
        assert_eq!(again.state().unwrap(), states[3]);
        // Its next job after finishing 3 needs nothing loaded.
        again.reseed_sampling(3);
        again.improve(&policy, [1.0, 3.0], 3).unwrap();
        restarted.after_job(&again, 3).unwrap();
        assert_eq!(restarted.before_job(&mut again, 4).unwrap(), None);
        assert_eq!(again.state().unwrap(), states[4]);
        // A job further on (another learner did 4..6): the newest at or before it.
        assert_eq!(restarted.before_job(&mut again, 6).unwrap(), Some(4));
        // A damaged snapshot is passed over for the next older one.
        std::fs::write(dir.path().join(SNAPSHOT_DIR).join("learner-7.before-job-4.safetensors"), b"not safetensors").unwrap();
        let mut third = trained(Preset::Paper, 3);
        assert_eq!(Snapshots::new(dir.path(), 7, 3).before_job(&mut third, 4).unwrap(), Some(3));
        assert_eq!(third.state().unwrap(), states[3]);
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
}
