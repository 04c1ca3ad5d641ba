//! The process-level tests: the release binaries and scripts run as a user runs them,
//! over real iceoryx2 shared memory, with tiny budgets. One test binary, one module per
//! subject (`cargo test --release --test process bridge::` runs one module): one link
//! instead of one per file, and the light tests run beside the heavy ones, which take
//! `common::serial()` in turn.

mod common;

mod attach;
mod bad_input;
mod bridge;
mod cli;
mod crafted_mcap;
mod experiment;
mod extend;
mod faults;
mod foxglove;
mod harness;
mod launch;
mod layout;
mod learner;
mod ns_es;
mod ns_lc;
mod ns_rl;
mod ns_rl_resume;
mod nsrl_plus;
mod pipeline;
mod preset_pins;
mod presets;
mod quickstart;
mod recording;
mod results;
mod resume_kill;
mod rl_overlap;
mod run_dir;
mod search;
mod set;
mod setup_check;
