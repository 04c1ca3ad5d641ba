//! The learner: NS-RL's goal-conditioned DDPG (docs/reference.md#ddpg) in tch.
//!
//! - [`actor`]: the policy MLP in `shared::policy`'s flat layout, as tch tensors.
//! - [`critic`]: the UVFA critic Q(s, a, g).
//!   Its hyperparameters are `shared::config::DdpgConfig` (presets `paper`, `authors-code`).
//! - [`replay`]: the replay buffer and its reusable minibatch tensors.
//! - [`adam`]: Adam over tch tensors with its moments and step counts in the open.
//! - [`ddpg`]: the update and the improvement step, and the learner state it carries.
//! - [`device`]: device choice (CUDA loading) and torch threads.
//! - [`bench`]: update throughput against a bare tch loop.
//! - [`serve`]: the learner process of a run (`learner serve`).
//! - [`snapshot`]: learner-state snapshots in the run directory, for resumed runs.
//! - [`value_check`]: a critic's Q against the discounted returns of held-out episodes.

pub mod actor;
pub mod adam;
pub mod bench;
pub mod critic;
pub mod ddpg;
pub mod device;
pub mod params;
pub mod replay;
pub mod serve;
pub mod snapshot;
pub mod value_check;

pub use actor::TchActor;
pub use critic::Critic;
pub use ddpg::{Ddpg, ImproveStats, LearnerState};
pub use device::{DeviceChoice, TorchSettings};
pub use replay::{Batch, ReplayBuffer, Transition};
