//! Data every nsrl process agrees on. Links neither MuJoCo nor libtorch.
//!
//! - [`env`]: the three Ant environments as typed specs (layout, goal, blocks,
//!   thresholds) and the episode shape (observation, action, length).
//! - [`policy`]: the policy MLP's flat parameter layout and its plain-Rust forward.

pub mod env;
pub mod policy;
