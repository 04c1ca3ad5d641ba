//! The evolver: novelty archive, GA operators and their settings. Links neither
//! MuJoCo nor libtorch; episodes run in sim-pool and DDPG in the learner.
//!
//! - [`novelty`]: the [`novelty::Archive`] of behaviour characteristics and K-nearest novelty.
//! - [`ga`]: elitism, binary tournaments on novelty, mutation.
//! - [`search`]: the baselines' building blocks: NSGA-II selection, local
//!   competition, bounded variation (NS-LC).
//! - [`bench`]: timings behind `evolver bench`.
//! - [`feed`]: the evolver's side of `sim-pool bench --pipeline` (`evolver feed`).
//! - [`results`]: Table 1 and Fig. 5 from run directories (`results`).
//! - [`experiment`]: grids of runs through launch/run.sh (`experiment`,
//!   launch/experiment.sh); [`new_run`]: the config a new run gets (`evolver init`).
//! - [`figures`]: the paper's figures as PNGs (`replay --report`, `results`).
//! - [`search`]: the search methods (NS-GA, NS-RL, NS-ES, NS-LC) behind one seam, and
//!   the generation loop they share, run over the processes of a run:
//!   [`hub`] (who is attached, run control), [`pool`] (evaluations on the sims,
//!   with [`dispatch`]'s bookkeeping), [`run_dir`] (what a run saves).

pub mod bench;
pub mod checkpoint;
pub mod dispatch;
pub mod experiment;
pub mod feed;
pub mod figures;
pub mod ga;
pub mod hub;
pub mod learners;
pub mod new_run;
pub mod novelty;
pub mod pool;
pub mod results;
pub mod run_dir;
pub mod search;
