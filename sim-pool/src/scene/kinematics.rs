//! Body poses of a recorded episode: MuJoCo's forward kinematics of its qpos.
//!
//! A slab's observations hold the ant's whole qpos (qpos[0..15], docs/reference.md#observation),
//! so the ant's poses come straight from them. A movable block's qpos is not observed:
//! it is recovered by running the episode again from its seed and recorded actions
//! (the envs are deterministic), and that run is checked against the recording: its
//! observations must equal the recorded ones within [`RESIM_TOLERANCE`].

use mujoco_rs::prelude::*;
use shared::env::{EnvSpec, ANT_NQ, OBS_DIM};
use shared::slab::TrajectorySlab;

use crate::env::{AntEnv, Observation};
use crate::mjcf;

/// Largest difference between a re-simulated and a recorded observation entry for
/// the re-simulation to stand for the recorded episode. On the build that recorded
/// it the two are equal bit for bit; another build of MuJoCo may round differently.
pub const RESIM_TOLERANCE: f32 = 1e-4;

/// Whether `body` is in the ant's tree (not the world, not a block).
pub fn in_ant(model: &MjModel, body: usize) -> bool {
    model.name_to_id(MjtObjBase::mjOBJ_BODY, mjcf::TORSO_BODY).is_some_and(|torso| model.body_rootid()[body] as usize == torso)
}

/// A body's pose in the world: position and orientation (w, x, y, z, MuJoCo's order).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pose {
    pub pos: [f64; 3],
    pub quat: [f64; 4],
}

/// What running a recorded episode again gave.
#[derive(Clone, Debug, PartialEq)]
pub struct Resimulated {
    /// qpos past the ant's (the blocks') after each of steps 0..=steps.
    pub extra_qpos: Vec<Vec<f64>>,
    /// The largest |re-simulated - recorded| over every observation entry and step.
    pub max_obs_diff: f32,
}

impl Resimulated {
    pub fn matches_recording(&self) -> bool {
        self.max_obs_diff <= RESIM_TOLERANCE
    }
}

/// Forward kinematics on one env's model.
pub struct Kinematics {
    env: AntEnv,
}

impl Kinematics {
    pub fn new(spec: EnvSpec) -> anyhow::Result<Kinematics> {
        Ok(Kinematics { env: AntEnv::new(spec)? })
    }

    pub fn model(&self) -> &MjModel {
        self.env.model()
    }

    /// Whether the model has qpos the observations do not hold (movable blocks).
    pub fn has_unobserved_qpos(&self) -> bool {
        self.env.model().ffi().nq as usize > ANT_NQ
    }

    /// Every body but the world, by id: the frames a pose list is in the order of.
    pub fn body_names(&self) -> Vec<String> {
        let m = self.env.model();
        (1..m.ffi().nbody as usize).map(|b| m.id_to_name(MjtObjBase::mjOBJ_BODY, b).map_or_else(|| format!("body_{b}"), str::to_string)).collect()
    }

    /// For each of [`Kinematics::body_names`], whether it is a body of the ant (and
    /// not of a block).
    pub fn ant_bodies(&self) -> Vec<bool> {
        let m = self.env.model();
        (1..m.ffi().nbody as usize).map(|b| in_ant(m, b)).collect()
    }

    /// Poses of every body but the world (in [`Kinematics::body_names`]' order) for
    /// the ant's qpos from an observation and the rest of qpos from `extra_qpos`
    /// (the model's rest values where None).
    pub fn poses(&mut self, obs: &Observation, extra_qpos: Option<&[f64]>) -> Vec<Pose> {
        let qpos0: Vec<f64> = self.env.model().qpos0().to_vec();
        let data = self.env.data_mut();
        let qpos = data.qpos_mut();
        for (q, &o) in qpos.iter_mut().zip(&obs[..ANT_NQ]) {
            *q = o as f64;
        }
        let extra = extra_qpos.unwrap_or(&qpos0[ANT_NQ..]);
        qpos[ANT_NQ..].copy_from_slice(extra);
        data.kinematics();
        data.xpos().iter().zip(data.xquat()).skip(1).map(|(&pos, &quat)| Pose { pos, quat }).collect()
    }

    /// Poses of every body at the model's rest pose (blocks where they start).
    pub fn rest_poses(&mut self) -> Vec<Pose> {
        let qpos0 = self.env.model().qpos0().to_vec();
        let mut obs = [0.0; OBS_DIM];
        for (o, q) in obs.iter_mut().zip(&qpos0[..ANT_NQ]) {
            *o = *q as f32;
        }
        self.poses(&obs, Some(&qpos0[ANT_NQ..]))
    }

    /// Runs a recorded episode again from its seed with its recorded actions.
    pub fn resimulate(&mut self, slab: &TrajectorySlab) -> Resimulated {
        let steps = slab.transitions();
        let mut obs = [0.0; OBS_DIM];
        let mut extra_qpos = Vec::with_capacity(steps + 1);
        let mut max_obs_diff = 0.0f32;
        let mut compare = |env: &AntEnv, obs: &Observation, t: usize| {
            for (a, b) in obs.iter().zip(&slab.obs[t]) {
                max_obs_diff = max_obs_diff.max((a - b).abs());
            }
            extra_qpos.push(env.data().qpos()[ANT_NQ..].to_vec());
        };
        self.env.reset(slab.header.episode_seed, &mut obs);
        compare(&self.env, &obs, 0);
        for t in 0..steps {
            self.env.step(&slab.act[t], &mut obs);
            compare(&self.env, &obs, t + 1);
        }
        Resimulated { extra_qpos, max_obs_diff }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::episode_rng;
    use shared::env::{CellBox, EnvName, EPISODE_STEPS};
    use shared::policy::Policy;

    /// A slab as a sim makes it: one episode of a random policy.
    fn recorded(name: EnvName, seed: u64) -> Box<TrajectorySlab> {
        let mut env = AntEnv::new(name.spec()).unwrap();
        let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
        let policy = Policy::random(&mut episode_rng(seed, 7));
        env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut slab.obs, &mut slab.act);
        slab.header.episode_seed = seed;
        slab.header.steps = EPISODE_STEPS as u32;
        slab
    }

    #[test]
    fn the_ant_s_poses_are_its_observed_qpos() {
        let slab = recorded(EnvName::AntMaze, 3);
        let mut k = Kinematics::new(EnvName::AntMaze.spec()).unwrap();
        assert!(!k.has_unobserved_qpos());
        let torso = k.body_names().iter().position(|n| n == mjcf::TORSO_BODY).unwrap();
        for t in [0, 250, EPISODE_STEPS] {
            let poses = k.poses(&slab.obs[t], None);
            assert_eq!(poses.len(), k.body_names().len());
            // The free joint is the torso's pose itself: qpos[0..3] and qpos[3..7].
            let o = &slab.obs[t];
            assert_eq!(poses[torso].pos, [o[0] as f64, o[1] as f64, o[2] as f64]);
            let norm = o[3..7].iter().map(|&v| (v as f64).powi(2)).sum::<f64>().sqrt();
            for (got, &want) in poses[torso].quat.iter().zip(&o[3..7]) {
                assert!((got - want as f64 / norm).abs() < 1e-12, "{:?} vs {:?}", poses[torso].quat, &o[3..7]);
            }
        }
        // The legs move with the joints: other steps, other leg poses.
        let shin = k.body_names().iter().position(|n| n == "shin_1").unwrap();
        assert_ne!(k.poses(&slab.obs[0], None)[shin], k.poses(&slab.obs[EPISODE_STEPS], None)[shin]);
    }

    #[test]
    fn a_re_simulated_episode_is_the_recorded_one() {
        for name in [EnvName::AntPush, EnvName::AntFall] {
            let slab = recorded(name, 5);
            let mut k = Kinematics::new(name.spec()).unwrap();
            assert!(k.has_unobserved_qpos(), "{name}");
            let resim = k.resimulate(&slab);
            assert_eq!(resim.max_obs_diff, 0.0, "{name}: the same build re-simulates bit for bit");
            assert!(resim.matches_recording());
            assert_eq!(resim.extra_qpos.len(), EPISODE_STEPS + 1);
            // Blocks start at rest.
            assert!(resim.extra_qpos[0].iter().all(|&q| q == 0.0), "{name}: {:?}", resim.extra_qpos[0]);
            // Another seed is another episode: the check notices.
            let mut other = slab.clone();
            other.header.episode_seed = 6;
            assert!(!k.resimulate(&other).matches_recording(), "{name}");
        }
    }

    #[test]
    fn rest_poses_put_the_block_where_the_spec_does() {
        let spec = EnvName::AntPush.spec();
        let mut k = Kinematics::new(spec.clone()).unwrap();
        let names = k.body_names();
        let poses = k.rest_poses();
        for (CellBox { cell: (i, j), geom }, _) in spec.movable_blocks() {
            let b = names.iter().position(|n| *n == mjcf::block_name(i, j)).unwrap();
            assert_eq!(poses[b].pos, geom.center);
            assert_eq!(poses[b].quat, [1.0, 0.0, 0.0, 0.0]);
        }
    }
}
