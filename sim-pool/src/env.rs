//! One Ant environment on MuJoCo: seeded reset, 5 physics steps per action, the
//! 30-float observation of docs/reference.md#observation.

use std::sync::Arc;

use anyhow::Context;
use mujoco_rs::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use shared::env::{EnvSpec, ACT_DIM, ANT_NQ, ANT_NV, EPISODE_STEPS, FRAME_SKIP, OBS_DIM, TIME_OBS_SCALE};

use crate::mjcf;

/// Reset noise: qpos += U(-QPOS_NOISE, QPOS_NOISE), qvel = N(0, QVEL_NOISE^2), ant only.
const QPOS_NOISE: f64 = 0.1;
const QVEL_NOISE: f64 = 0.1;

pub type Observation = [f32; OBS_DIM];
pub type Action = [f32; ACT_DIM];

/// The RNG stream of an episode's reset noise; other consumers of the same seed
/// (e.g. random actions) take other streams so they never correlate with it.
pub const RESET_NOISE_STREAM: u64 = 0;

/// A seeded RNG for one purpose of one episode.
pub fn episode_rng(seed: u64, stream: u64) -> ChaCha8Rng {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    rng.set_stream(stream);
    rng
}

/// What one episode ends with.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpisodeEnd {
    /// Final torso position (x, y, z).
    pub torso: [f64; 3],
    pub goal_distance: f64,
    pub success: bool,
}

pub struct AntEnv {
    spec: EnvSpec,
    data: MjData<Arc<MjModel>>,
    /// Env steps since reset.
    t: usize,
}

impl AntEnv {
    pub fn new(spec: EnvSpec) -> anyhow::Result<AntEnv> {
        let xml = mjcf::model_xml(&spec);
        let model = MjModel::from_xml_string(&xml).map_err(|e| anyhow::anyhow!("{e}")).with_context(|| format!("MuJoCo rejected the {} model", spec.name))?;
        let model = Arc::new(model);
        anyhow::ensure!(model.ffi().nu as usize == ACT_DIM, "model has {} actuators, expected {ACT_DIM}", model.ffi().nu);
        let data = MjData::new(model);
        Ok(AntEnv { spec, data, t: 0 })
    }

    pub fn spec(&self) -> &EnvSpec {
        &self.spec
    }

    pub fn model(&self) -> &MjModel {
        self.data.model()
    }

    pub fn data(&self) -> &MjData<Arc<MjModel>> {
        &self.data
    }

    pub fn data_mut(&mut self) -> &mut MjData<Arc<MjModel>> {
        &mut self.data
    }

    /// Env steps since the last reset.
    pub fn t(&self) -> usize {
        self.t
    }

    /// Resets to the model's rest pose plus the seeded noise; blocks go back to rest.
    pub fn reset(&mut self, seed: u64, obs: &mut Observation) {
        let mut rng = episode_rng(seed, RESET_NOISE_STREAM);
        let qvel_noise = Normal::new(0.0, QVEL_NOISE).expect("valid std");
        self.data.reset();
        for q in &mut self.data.qpos_mut()[..ANT_NQ] {
            *q += rng.gen_range(-QPOS_NOISE..QPOS_NOISE);
        }
        for v in &mut self.data.qvel_mut()[..ANT_NV] {
            *v = qvel_noise.sample(&mut rng);
        }
        self.data.forward();
        self.t = 0;
        self.observe(obs);
    }

    /// Applies `action` for FRAME_SKIP physics steps (MuJoCo clamps it to ctrlrange).
    pub fn step(&mut self, action: &Action, obs: &mut Observation) {
        for (c, &a) in self.data.ctrl_mut().iter_mut().zip(action) {
            *c = a as f64;
        }
        for _ in 0..FRAME_SKIP {
            self.data.step();
        }
        self.t += 1;
        self.observe(obs);
    }

    /// qpos[0..15], qvel[0..14], t * 0.001.
    pub fn observe(&self, obs: &mut Observation) {
        let (pos, rest) = obs.split_at_mut(ANT_NQ);
        let (vel, time) = rest.split_at_mut(ANT_NV);
        for (o, &q) in pos.iter_mut().zip(self.data.qpos()) {
            *o = q as f32;
        }
        for (o, &v) in vel.iter_mut().zip(self.data.qvel()) {
            *o = v as f32;
        }
        time[0] = self.t as f32 * TIME_OBS_SCALE;
    }

    /// Torso position from qpos (full precision).
    pub fn torso(&self) -> [f64; 3] {
        let q = self.data.qpos();
        [q[0], q[1], q[2]]
    }

    /// Runs one whole episode from `seed`, writing obs[0..=500] and act[0..500] in place.
    pub fn run_episode(
        &mut self,
        seed: u64,
        controller: &mut impl FnMut(&Observation, &mut Action),
        obs: &mut [Observation],
        act: &mut [Action],
    ) -> EpisodeEnd {
        assert!(obs.len() > EPISODE_STEPS && act.len() >= EPISODE_STEPS, "trajectory buffers too short");
        self.reset(seed, &mut obs[0]);
        for t in 0..EPISODE_STEPS {
            let (now, next) = obs.split_at_mut(t + 1);
            controller(&now[t], &mut act[t]);
            self.step(&act[t], &mut next[0]);
        }
        self.episode_end()
    }

    pub fn episode_end(&self) -> EpisodeEnd {
        let torso = self.torso();
        EpisodeEnd { torso, goal_distance: self.spec.goal_distance(torso), success: self.spec.is_success(torso) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::env::{AxisFreedom, EnvName};
    use shared::policy::Policy;

    fn buffers() -> (Vec<Observation>, Vec<Action>) {
        (vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1], vec![[0.0; ACT_DIM]; EPISODE_STEPS])
    }

    fn random_controller(seed: u64) -> impl FnMut(&Observation, &mut Action) {
        let mut rng = episode_rng(seed, 1);
        move |_, a| a.iter_mut().for_each(|x| *x = rng.gen_range(-30.0..30.0))
    }

    /// Centre and half-extents of a named geom in the compiled model.
    fn geom_box(env: &AntEnv, name: &str) -> Option<([f64; 3], [f64; 3])> {
        let m = env.model();
        let view = m.geom(name)?.view(m);
        Some(([view.pos[0], view.pos[1], view.pos[2]], [view.size[0], view.size[1], view.size[2]]))
    }

    fn body_pos(env: &AntEnv, name: &str) -> [f64; 3] {
        let m = env.model();
        let view = m.body(name).unwrap_or_else(|| panic!("no body {name}")).view(m);
        [view.pos[0], view.pos[1], view.pos[2]]
    }

    /// (x, y) of the cell centres of the layouts in docs/reference.md#mazes, typed in
    /// by hand: every cell that must hold a wall box, row by row (cell size 8, start
    /// cell at the origin).
    fn spec_wall_centres(name: EnvName) -> Vec<[f64; 2]> {
        let grid: &[(f64, &[f64])] = match name {
            // 11111 / 1r001 / 11101 / 10001 / 11111, start at row 1 col 1.
            EnvName::AntMaze => &[
                (-8.0, &[-8.0, 0.0, 8.0, 16.0, 24.0]),
                (0.0, &[-8.0, 24.0]),
                (8.0, &[-8.0, 0.0, 8.0, 24.0]),
                (16.0, &[-8.0, 24.0]),
                (24.0, &[-8.0, 0.0, 8.0, 16.0, 24.0]),
            ],
            // 11111 / 10r11 / 10B01 / 11011 / 11111, start at row 1 col 2.
            EnvName::AntPush => &[
                (-8.0, &[-16.0, -8.0, 0.0, 8.0, 16.0]),
                (0.0, &[-16.0, 8.0, 16.0]),
                (8.0, &[-16.0, 16.0]),
                (16.0, &[-16.0, -8.0, 8.0, 16.0]),
                (24.0, &[-16.0, -8.0, 0.0, 8.0, 16.0]),
            ],
            // 1111 / 1r01 / 10B1 / 1--1 / 1001 / 1111, start at row 1 col 1.
            EnvName::AntFall => &[
                (-8.0, &[-8.0, 0.0, 8.0, 16.0]),
                (0.0, &[-8.0, 16.0]),
                (8.0, &[-8.0, 16.0]),
                (16.0, &[-8.0, 16.0]),
                (24.0, &[-8.0, 16.0]),
                (32.0, &[-8.0, 0.0, 8.0, 16.0]),
            ],
        };
        grid.iter().flat_map(|&(y, xs)| xs.iter().map(move |&x| [x, y])).collect()
    }

    fn wall_geoms(env: &AntEnv) -> Vec<([f64; 3], [f64; 3])> {
        let spec = env.spec();
        let mut out = Vec::new();
        for ((i, j), _) in spec.layout.iter() {
            if let Some(g) = geom_box(env, &mjcf::wall_name(i, j)) {
                out.push(g);
            }
        }
        out
    }

    #[test]
    fn models_compile_with_ant_first() {
        for name in EnvName::ALL {
            let env = AntEnv::new(name.spec()).unwrap();
            let m = env.model().ffi();
            let block_dofs = name.spec().block.map_or(0, |b| b.axes.iter().filter(|a| **a != AxisFreedom::Fixed).count());
            assert_eq!(m.nq as usize, ANT_NQ + block_dofs, "{name}");
            assert_eq!(m.nv as usize, ANT_NV + block_dofs, "{name}");
            assert_eq!(m.opt.timestep, 0.02);
            assert_eq!(m.nu as usize, ACT_DIM);
        }
    }

    #[test]
    fn walls_match_spec_layouts() {
        for name in EnvName::ALL {
            let env = AntEnv::new(name.spec()).unwrap();
            let floor = if name == EnvName::AntFall { 4.0 } else { 0.0 };
            let mut got: Vec<[f64; 2]> = wall_geoms(&env)
                .into_iter()
                .map(|(pos, half)| {
                    assert_eq!(half, [4.0, 4.0, 2.0], "{name} wall size");
                    assert_eq!(pos[2], floor + 2.0, "{name} wall height");
                    [pos[0], pos[1]]
                })
                .collect();
            let mut want = spec_wall_centres(name);
            got.sort_by(|a, b| a.partial_cmp(b).unwrap());
            want.sort_by(|a, b| a.partial_cmp(b).unwrap());
            assert_eq!(got, want, "{name} wall cells");
            // Start and goal cells are free of walls.
            let goal = name.spec().goal;
            for (pos, half) in wall_geoms(&env) {
                for p in [[0.0, 0.0], goal] {
                    assert!((p[0] - pos[0]).abs() >= half[0] || (p[1] - pos[1]).abs() >= half[1], "{name}: wall over {p:?}");
                }
            }
            assert_eq!(body_pos(&env, mjcf::TORSO_BODY), [0.0, 0.0, 0.75 + floor]);
        }
    }

    #[test]
    fn blocks_platforms_and_chasm_match_spec() {
        let push = AntEnv::new(EnvName::AntPush.spec()).unwrap();
        assert_eq!(body_pos(&push, &mjcf::block_name(2, 2)), [0.0, 8.0, 2.0]);
        let (_, half) = geom_box(&push, &mjcf::block_name(2, 2)).unwrap();
        assert_eq!(half, [4.0, 4.0, 2.0]);
        let m = push.model();
        assert!((m.body(&mjcf::block_name(2, 2)).unwrap().view(m).mass[0] - 0.0002).abs() < 1e-12);

        let fall = AntEnv::new(EnvName::AntFall.spec()).unwrap();
        assert_eq!(body_pos(&fall, &mjcf::block_name(2, 2)), [8.0, 8.0, 6.0]);
        let (_, half) = geom_box(&fall, &mjcf::block_name(2, 2)).unwrap();
        assert!((half[0] - 3.96).abs() < 1e-9 && (half[1] - 3.96).abs() < 1e-9 && half[2] == 2.0);
        // Platforms everywhere but the chasm cells (0,16) and (8,16), i.e. row 3, columns 1 and 2.
        let spec = fall.spec().clone();
        for ((i, j), _) in spec.layout.iter() {
            let platform = geom_box(&fall, &mjcf::platform_name(i, j));
            let [x, y] = spec.cell_center(i, j);
            if [x, y] == [0.0, 16.0] || [x, y] == [8.0, 16.0] {
                assert!(platform.is_none(), "platform over the chasm at ({x}, {y})");
            } else {
                let (pos, half) = platform.unwrap_or_else(|| panic!("no platform at ({x}, {y})"));
                assert_eq!(pos, [x, y, 2.0]);
                assert_eq!(half, [4.0, 4.0, 2.0]);
            }
        }
    }

    #[test]
    fn same_seed_same_trajectory_other_seed_differs() {
        let mut env = AntEnv::new(EnvName::AntMaze.spec()).unwrap();
        let policy = Policy::random(&mut episode_rng(5, 0));
        let mut run = |seed| {
            let (mut obs, mut act) = buffers();
            env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
            (obs, act)
        };
        let (a, b, c) = (run(11), run(11), run(12));
        let bits = |o: &Vec<Observation>| o.iter().flatten().map(|v| v.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&a.0), bits(&b.0));
        assert_eq!(a.1, b.1);
        assert_ne!(bits(&a.0), bits(&c.0));
    }

    #[test]
    fn observation_layout() {
        let mut env = AntEnv::new(EnvName::AntPush.spec()).unwrap();
        let mut obs = [0.0; OBS_DIM];
        env.reset(3, &mut obs);
        assert_eq!(obs[29], 0.0);
        let torso_id = env.model().body(mjcf::TORSO_BODY).unwrap().id;
        let mut controller = random_controller(3);
        let mut act = [0.0; ACT_DIM];
        for t in 1..=20 {
            controller(&obs, &mut act);
            env.step(&act, &mut obs);
            assert_eq!(obs[29], t as f32 * 0.001);
            // xpos is computed before integration inside mj_step: refresh it for the comparison.
            env.data_mut().forward();
            let xpos = env.data().xpos()[torso_id];
            assert_eq!([obs[0], obs[1], obs[2]], [xpos[0] as f32, xpos[1] as f32, xpos[2] as f32]);
            // qpos[3..7] is the torso quaternion: unit length.
            let q: f32 = obs[3..7].iter().map(|v| v * v).sum();
            assert!((q - 1.0).abs() < 1e-3, "{q}");
            assert_eq!(obs[15..29], env.data().qvel()[..14].iter().map(|&v| v as f32).collect::<Vec<_>>()[..]);
        }
    }

    #[test]
    fn reset_noise_is_seeded_and_bounded() {
        let mut env = AntEnv::new(EnvName::AntMaze.spec()).unwrap();
        let mut obs = [0.0; OBS_DIM];
        env.reset(1, &mut obs);
        let qpos0: Vec<f64> = env.model().qpos0().to_vec();
        for (k, q) in env.data().qpos()[..ANT_NQ].iter().enumerate() {
            assert!((q - qpos0[k]).abs() <= 0.1, "qpos[{k}]");
        }
        assert!(env.data().qvel()[..ANT_NV].iter().any(|v| *v != 0.0));
        let first = obs;
        env.reset(1, &mut obs);
        assert_eq!(first, obs);
        env.reset(2, &mut obs);
        assert_ne!(first, obs);
    }

    #[test]
    fn torso_never_inside_a_wall() {
        for name in [EnvName::AntMaze, EnvName::AntPush] {
            let mut env = AntEnv::new(name.spec()).unwrap();
            let walls = env.spec().walls();
            let (mut obs, mut act) = buffers();
            for seed in 0..6 {
                let policy = Policy::random(&mut episode_rng(seed, 7));
                env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
                for o in &obs {
                    let (x, y) = (o[0] as f64, o[1] as f64);
                    assert!(!walls.iter().any(|w| w.geom.contains_xy(x, y)), "{name} seed {seed}: torso at ({x}, {y}) inside a wall");
                }
            }
        }
    }

    /// Pushes the torso with an external force towards +y for `steps` env steps.
    fn drive_torso(env: &mut AntEnv, force: [f64; 3], steps: usize) {
        let torso_id = env.model().body(mjcf::TORSO_BODY).unwrap().id;
        let mut obs = [0.0; OBS_DIM];
        for _ in 0..steps {
            env.data_mut().xfrc_applied_mut()[torso_id][..3].copy_from_slice(&force);
            env.step(&[0.0; ACT_DIM], &mut obs);
        }
    }

    #[test]
    fn push_block_moves_when_driven_into() {
        let mut env = AntEnv::new(EnvName::AntPush.spec()).unwrap();
        let mut obs = [0.0; OBS_DIM];
        env.reset(0, &mut obs);
        let block_y_before = env.data().qpos()[ANT_NQ + 1];
        assert_eq!(block_y_before, 0.0);
        // The block's near face is at y = 4; the ant starts at the origin.
        drive_torso(&mut env, [0.0, 30.0, 0.0], 40);
        let block_y = env.data().qpos()[ANT_NQ + 1];
        assert!(env.torso()[1] > 3.0, "torso did not reach the block: {:?}", env.torso());
        assert!(block_y > 0.1, "block did not move: dy = {block_y}");
    }

    #[test]
    fn fall_torso_over_chasm_drops_below_platform() {
        let mut env = AntEnv::new(EnvName::AntFall.spec()).unwrap();
        let mut obs = [0.0; OBS_DIM];
        env.reset(0, &mut obs);
        // Place the ant over the chasm cell (0, 16) at its start height, at rest.
        let start_z = env.torso()[2];
        env.data_mut().qpos_mut()[..3].copy_from_slice(&[0.0, 16.0, start_z]);
        env.data_mut().qvel_mut()[..ANT_NV].fill(0.0);
        env.data_mut().forward();
        drive_torso(&mut env, [0.0; 3], 30);
        assert!(env.torso()[2] < 4.0, "torso at z = {} over the chasm", env.torso()[2]);
        // On a platform the same ant stays above the top.
        env.reset(0, &mut obs);
        drive_torso(&mut env, [0.0; 3], 30);
        assert!(env.torso()[2] > 4.0, "torso at z = {} on the platform", env.torso()[2]);
    }
}
