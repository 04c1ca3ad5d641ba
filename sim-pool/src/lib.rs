//! The simulator side of nsrl: MuJoCo Ant environments built from `shared`'s env
//! specs, the episode runner that evaluates policies on them, and their tools
//! (among them the Foxglove scene of a run's recordings).

pub mod bc_spread;
pub mod bench;
pub mod env;
pub mod mjcf;
pub mod rollout;
pub mod scene;
pub mod worker;
