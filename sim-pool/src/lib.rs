//! The simulator side of nsrl: MuJoCo Ant environments built from `shared`'s env
//! specs, and the episode runner that evaluates policies on them.

pub mod env;
pub mod mjcf;
