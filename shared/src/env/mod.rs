//! The Ant environments of HIRO (docs/reference.md#envs) as data. `sim-pool` turns an
//! [`EnvSpec`] into MJCF; the evolver and learner use the same spec for goals,
//! success and the maze picture.

mod catalog;
mod layout;
mod name;
mod spec;

pub use name::{EnvName, UnknownEnv};
pub use layout::{Cell, Layout, LayoutError};
pub use spec::{AxisFreedom, BoxGeom, CellBox, EnvSpec, MovableBlock, TORSO_REST_Z};

/// Observation length: qpos[0..15], qvel[0..14], t * 0.001.
pub const OBS_DIM: usize = 30;
/// One motor per ant joint.
pub const ACT_DIM: usize = 8;
/// Motors' ctrlrange is ±ACTION_BOUND (gear 1).
pub const ACTION_BOUND: f32 = 30.0;
/// Env steps per episode; no early termination.
pub const EPISODE_STEPS: usize = 500;
/// Physics steps per env step.
pub const FRAME_SKIP: usize = 5;
/// Physics timestep (RK4), so one env step is 0.1 s.
pub const PHYSICS_TIMESTEP: f64 = 0.02;
/// obs[29] = t * TIME_OBS_SCALE.
pub const TIME_OBS_SCALE: f32 = 0.001;
/// obs[TORSO_XY] is the torso's world (x, y): what the BC, the goals and the reward read.
pub const TORSO_XY: std::ops::Range<usize> = 0..2;
/// Ant qpos / qvel entries that come first in the model and are observed.
pub const ANT_NQ: usize = 15;
pub const ANT_NV: usize = 14;
/// HIRO's success threshold on the final distance to the goal.
pub const DEFAULT_SUCCESS_THRESHOLD: f64 = 5.0;
