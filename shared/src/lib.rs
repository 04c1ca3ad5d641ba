//! Data every nsrl process agrees on. Links neither MuJoCo nor libtorch.
//!
//! - [`env`]: the three Ant environments as typed specs (layout, goal, blocks,
//!   thresholds) and the episode shape (observation, action, length).
//! - [`policy`]: the policy MLP's flat parameter layout and its plain-Rust forward.
//! - [`slab`], [`messages`]: everything processes send each other.
//! - [`services`], [`transport`]: the iceoryx2 services of a run and how processes join it.

pub mod cli;
pub mod config;
pub mod env;
pub mod messages;
pub mod policy;
pub mod services;
pub mod slab;
pub mod transport;
