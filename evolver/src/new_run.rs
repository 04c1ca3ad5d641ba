//! The config.toml of a new run, as `evolver init` writes it from its flags: the
//! preset expanded, `--set` applied, every range and rule checked. `launch/experiment.sh`
//! computes the same config for each cell of a grid, to refuse bad `--set` values before
//! any cell starts and to tell a cell made with other settings from its own.

use shared::config::{Algo, Preset, RunConfig, RunSection};
use shared::env::EnvName;
use shared::transport::RunId;

/// `--generations` when none is given (`evolver init`, `launch/run.sh`, `launch/experiment.sh`).
pub const DEFAULT_GENERATIONS: u32 = 1000;
/// A new run checkpoints every this many generations (`run.checkpoint_every`), and
/// also before its first generation, when interrupted and when it ends.
pub const CHECKPOINT_EVERY: u32 = 10;

/// What a new run is asked to be.
#[derive(Clone, Debug, PartialEq)]
pub struct NewRun<'a> {
    pub env: EnvName,
    pub algo: Algo,
    pub preset: Preset,
    pub seed: u64,
    pub generations: u32,
    pub success_threshold: f64,
    pub stop_at_goal: bool,
    /// `--set KEY=VALUE` assignments, applied in order.
    pub overrides: &'a [String],
}

impl NewRun<'_> {
    /// The run with `launch/run.sh`'s defaults for what it does not pass to `evolver init`.
    pub fn launched(env: EnvName, algo: Algo, preset: Preset, seed: u64, generations: u32, overrides: &[String]) -> NewRun<'_> {
        NewRun { env, algo, preset, seed, generations, success_threshold: shared::env::DEFAULT_SUCCESS_THRESHOLD, stop_at_goal: true, overrides }
    }

    /// The run's whole config under `run_id`; a bad `--set` or a broken rule is bad input.
    pub fn config(&self, run_id: RunId) -> anyhow::Result<RunConfig> {
        let config = RunConfig::from_preset(
            RunSection {
                run_id: run_id.hex(),
                env: self.env,
                algo: self.algo,
                preset: self.preset.name().to_string(),
                seed: self.seed,
                generations: self.generations,
                success_threshold: self.success_threshold,
                stop_at_goal: self.stop_at_goal,
                checkpoint_every: CHECKPOINT_EVERY,
            },
            self.preset,
        );
        let config = shared::config::overrides::apply(&config, self.overrides)?;
        config.validate()?;
        Ok(config)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_launched_run_takes_its_overrides_and_refuses_bad_ones() {
        let sets = ["ga.population=10".to_string(), "rl.k=3".to_string()];
        let run = NewRun::launched(EnvName::AntPush, Algo::NsGa, Preset::AuthorsCode, 7, 2, &sets);
        let cfg = run.config(RunId(0xabcd)).unwrap();
        assert_eq!((cfg.run.env, cfg.run.algo, cfg.run.preset.as_str(), cfg.run.seed, cfg.run.generations), (EnvName::AntPush, Algo::NsGa, "authors-code", 7, 2));
        assert_eq!((cfg.ga.population, cfg.rl.k, cfg.run.run_id.as_str()), (10, 3, "0000abcd"));
        assert!(cfg.run.stop_at_goal);
        let bad = ["ga.population=10".to_string(), "rl.k=11".to_string()];
        let err = NewRun { overrides: &bad, algo: Algo::NsRl, ..run }.config(RunId(1)).unwrap_err();
        assert!(shared::cli::is_bad_input(&err) && err.to_string() == "rl.k = 11 cannot exceed ga.population = 10", "{err:#}");
    }
}
