//! The evolver: novelty archive, GA operators and their settings. Links neither
//! MuJoCo nor libtorch; episodes run in sim-pool and DDPG in the learner. The
//! recording and what is read offline (replay, results, figures) are the `recorder`
//! crate's.
//!
//! - [`novelty`]: the [`novelty::Archive`] of behaviour characteristics and K-nearest novelty.
//! - [`ga`]: elitism, binary tournaments on novelty, mutation.
//! - [`search`]: the baselines' building blocks: NSGA-II selection, local
//!   competition, bounded variation (NS-LC).
//! - [`bench`]: timings behind `evolver bench`.
//! - [`feed`]: the evolver's side of `sim-pool bench --pipeline` (`evolver feed`).
//! - [`experiment`]: grids of runs through launch/run.sh (`experiment`,
//!   launch/experiment.sh); [`new_run`]: the config a new run gets (`evolver init`).
//! - [`search`]: the search methods (NS-GA, NS-RL, NS-ES, NS-LC) behind one seam, and
//!   the generation loop they share, run over the processes of a run:
//!   [`hub`] (who is attached, run control), [`pool`] (evaluations on the sims,
//!   with [`dispatch`]'s bookkeeping), [`run_dir`] (what a run saves).

pub mod bench;
pub mod checkpoint;
pub mod dispatch;
pub mod experiment;
pub mod feed;
pub mod ga;
pub mod hub;
pub mod learners;
pub mod new_run;
pub mod novelty;
pub mod pool;
pub mod run_dir;
pub mod search;
