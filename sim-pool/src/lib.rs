//! The simulator side of nsrl: MuJoCo Ant environments built from `shared`'s env
//! specs, the episode runner that evaluates policies on them, and their tools.

pub mod bench;
pub mod env;
pub mod mjcf;
pub mod rollout;
pub mod worker;
