//! The run directory's contract, read by the evolver, the recorder, `results`,
//! `replay --report`, the launch scripts and the tests: the names of its files and the
//! shape of a metrics.jsonl line. Defined here once; the recorder's summary schema is
//! derived from [`GenerationMetrics`] ([`summary_schema`]), and every reader parses
//! lines into it instead of naming keys by hand.
//!
//! Also the names of what `results` writes from run directories into its output
//! folder ([`RESULTS_MARKDOWN_FILE`], [`RESULTS_JSON_FILE`], [`episodes_to_goal_figure`],
//! [`archive_figure`]).
//!
//! A metrics line is one flat JSON object: the fields every search method has
//! ([`GenerationMetrics`]) followed by the method's own ([`RlMetrics`], [`EsMetrics`],
//! [`LcMetrics`]; NS-GA has none), so `jq .best_goal_distance` works on any run.

use std::collections::BTreeMap;

use schemars::JsonSchema;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::config::Algo;
use crate::env::EnvName;
pub use crate::config::CONFIG_FILE;
pub use crate::transport::ICEORYX_CONFIG_FILE;

/// A line per generation ([`GenerationMetrics`]).
pub const METRICS_FILE: &str = "metrics.jsonl";
/// A row per BC, in the order they joined the archive, with the novelty it scored.
pub const ARCHIVE_FILE: &str = "archive.csv";
pub const ARCHIVE_HEADER: &str = "x,y,generation,origin,novelty";
/// The lock file of the evolver that owns a run directory (holds its pid).
pub const LOCK_FILE: &str = "evolver.lock";
/// The newest checkpoint; the one before it; an unreadable newest moved aside on resume.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";
pub const PREVIOUS_CHECKPOINT_FILE: &str = "checkpoint.prev.json";
pub const UNREADABLE_CHECKPOINT_FILE: &str = "checkpoint.unreadable.json";
/// Each process's log, as launch/run.sh starts them.
pub const LOGS_DIR: &str = "logs";
/// In [`LOGS_DIR`]: what launch/run.sh printed, when launch/experiment.sh started it.
pub const LAUNCH_LOG_FILE: &str = "run.sh.log";
/// The lock (flock, holding its pid) of the `experiment` process that runs this run
/// as a cell of a grid: no two experiments on one grid run the same cell. It is held
/// exclusively for the cell's whole run; readers that only look take it shared, for
/// an instant.
pub const EXPERIMENT_LOCK_FILE: &str = "experiment.lock";

/// `results`' Table 1 (and the figures' sections) and the same as JSON, in its output folder.
pub const RESULTS_MARKDOWN_FILE: &str = "results.md";
pub const RESULTS_JSON_FILE: &str = "results.json";

/// `results`' Fig. 5 of one env: episodes to goal, a box per method and preset.
pub fn episodes_to_goal_figure(env: EnvName) -> String {
    format!("episodes_to_goal_{env}.png")
}

/// `results`' Figs. 6-8 of one env: the archive of each method's median run at
/// 20/40/60/80/100% of its generations.
pub fn archive_figure(env: EnvName) -> String {
    format!("archive_{env}.png")
}

/// The common part of a checkpoint (checkpoint.json): where the run stands. The
/// evolver's checkpoint adds the archive, the RNG and the search method's own state
/// to the same JSON object; tools read just this.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Progress {
    /// The next generation to run.
    pub generation: u32,
    pub next_policy_id: u64,
    pub next_sim_job: u64,
    pub next_learn_job: u64,
    pub episodes: u64,
    pub env_steps: u64,
    /// `+inf` until a goal distance is seen.
    #[serde(with = "crate::json_float::any_f64")]
    pub best_goal_distance: f64,
    pub reached: bool,
    /// Wall time of the run before this checkpoint.
    #[serde(with = "crate::json_float::any_f64")]
    pub wall_s: f64,
    /// Lines of metrics.jsonl and rows of archive.csv that belong to the generations before `generation`.
    pub metrics_lines: usize,
    pub archive_rows: usize,
}

impl Progress {
    /// Whether the run has ended: it reached the goal (and `run.stop_at_goal` stops
    /// it there) or it has run its `run.generations`. A run that has not can be resumed.
    pub fn finished(&self, run: &crate::config::RunSection) -> bool {
        (self.reached && run.stop_at_goal) || self.generation >= run.generations
    }
}

/// One generation's line in metrics.jsonl: what every method reports, then the
/// method's own fields (`M`, flattened into the same object).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GenerationMetrics<M> {
    pub generation: u32,
    /// Episodes evaluated so far in the run, every evaluation counted once.
    pub episodes: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    /// Highest and mean novelty of the BCs the method scored this generation.
    pub best_novelty: f64,
    pub mean_novelty: f64,
    /// Smallest final distance to the goal seen so far.
    pub best_goal_distance: f64,
    /// An episode of this generation reached the goal.
    pub reached: bool,
    /// Time this generation spent waiting for sims, for learners, and in the evolver itself.
    pub sim_s: f64,
    pub learner_s: f64,
    pub evolver_s: f64,
    /// Sims and learners attached at the end of the generation.
    pub sims: usize,
    pub learners: usize,
    /// This generation's episodes by the sim that ran them.
    pub sim_episodes: BTreeMap<u32, u64>,
    /// This generation's learn jobs by the learner that did them.
    pub learner_jobs: BTreeMap<u32, u64>,
    /// Slabs lost in transport, so far.
    pub lost_slabs: u64,
    /// Slabs refused by their check (out-of-range fields, non-finite numbers), so far.
    pub bad_slabs: u64,
    /// Learners' results refused (non-finite weights), so far.
    pub bad_results: u64,
    /// Policies with non-finite weights, never evaluated, so far.
    pub bad_policies: u64,
    /// Recorded slabs a replay tool published into the run: counted, never results.
    pub replayed_slabs: u64,
    pub reissued_jobs: u64,
    pub duplicate_results: u64,
    #[serde(flatten)]
    pub method: M,
}

/// A reader's view of any method's line: the common fields typed, the method's as JSON.
pub type AnyGenerationMetrics = GenerationMetrics<serde_json::Map<String, Value>>;

impl AnyGenerationMetrics {
    /// Parses one metrics.jsonl line (or a recorded summary).
    pub fn parse(line: &[u8]) -> serde_json::Result<AnyGenerationMetrics> {
        serde_json::from_slice(line)
    }

    /// The method's fields as their own type (e.g. [`RlMetrics`] of an NS-RL line).
    pub fn method_fields<M: serde::de::DeserializeOwned>(&self) -> serde_json::Result<M> {
        serde_json::from_value(Value::Object(self.method.clone()))
    }
}

/// NS-GA reports nothing beyond the common fields.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GaMetrics {}

/// NS-RL's improvement step (Algorithm 1, lines 13-31) in one generation.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct RlMetrics {
    /// Mean novelty of the k policies chosen for improvement, before and after (Fig. 4);
    /// null when the step did not run.
    pub k_novelty_before: Option<f64>,
    pub k_novelty_after: Option<f64>,
    /// How many improved policies replaced their originals.
    pub replaced: usize,
    /// "ran", or why the step did not run (or ran for some) this generation.
    pub rl_step: String,
}

/// NS-ES's generation: the parent picked from the meta-population and its update.
/// Its novelty (here and in `best_novelty`/`mean_novelty`, the perturbations') is in
/// the run's `es.distance`: squared distances under `authors-code`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EsMetrics {
    /// Index of the meta-population member picked as this generation's parent.
    pub parent: usize,
    /// Novelty of each meta-population member against the archive when the parent was picked.
    pub meta_novelty: Vec<f64>,
    /// Novelty of the updated parent's BC (its evaluation after the step).
    pub parent_novelty_after: f64,
    /// Euclidean norm of the parameter change of the step.
    pub step_norm: f64,
}

/// NS-LC's generation: NSGA-II over (novelty, local competition). Generation 0
/// evaluates and ranks the initial population, which stands in for the offspring.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LcMetrics {
    /// Non-dominated fronts among parents + offspring, and the first front's size.
    pub fronts: usize,
    pub first_front: usize,
    /// Mean and highest local-competition score of the offspring.
    pub mean_lc: f64,
    pub best_lc: f64,
    /// Offspring among the survivors (the next parents).
    pub offspring_survived: usize,
}

/// The `/nsrl/generations` schema of a recording: a JSON Schema of a metrics.jsonl
/// line of a run of `algo`, derived from [`GenerationMetrics`].
pub fn summary_schema(algo: Algo) -> Value {
    let schema = match algo {
        Algo::NsGa => schemars::schema_for!(GenerationMetrics<GaMetrics>),
        Algo::NsRl => schemars::schema_for!(GenerationMetrics<RlMetrics>),
        Algo::NsEs => schemars::schema_for!(GenerationMetrics<EsMetrics>),
        Algo::NsLc => schemars::schema_for!(GenerationMetrics<LcMetrics>),
    };
    let mut schema = serde_json::to_value(schema).expect("a schema is JSON");
    schema["title"] = Value::from(crate::recording::SUMMARY_SCHEMA_NAME);
    schema["description"] = Value::from(format!("One generation of an nsrl {} run: a line of RUN_DIR/{METRICS_FILE} as the evolver wrote it.", algo.as_str()));
    schema
}

/// The keys of a metrics line of `algo`, in the schema's order.
pub fn summary_keys(algo: Algo) -> Vec<String> {
    summary_schema(algo)["properties"].as_object().map(|p| p.keys().cloned().collect()).unwrap_or_default()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_line_is_flat_and_reads_back_as_any_method() {
        let m = GenerationMetrics {
            generation: 3,
            episodes: 240,
            best_goal_distance: f64::MAX,
            method: RlMetrics { k_novelty_before: Some(1.5), k_novelty_after: None, replaced: 2, rl_step: "ran".into() },
            ..Default::default()
        };
        let line = serde_json::to_vec(&m).unwrap();
        let v: Value = serde_json::from_slice(&line).unwrap();
        assert_eq!(v["replaced"], 2, "method fields sit beside the common ones: {v}");
        assert_eq!(v["k_novelty_after"], Value::Null);
        let any = AnyGenerationMetrics::parse(&line).unwrap();
        assert_eq!(any.episodes, 240);
        assert_eq!(any.method_fields::<RlMetrics>().unwrap(), m.method);
        assert!(any.method_fields::<EsMetrics>().is_err(), "an RL line is no ES line");
    }

    #[test]
    fn a_run_is_finished_at_the_goal_or_its_last_generation() {
        let cfg = crate::config::RunConfig::from_preset(
            crate::config::RunSection {
                run_id: "0000abcd".into(),
                env: crate::env::EnvName::AntMaze,
                algo: Algo::NsGa,
                preset: String::new(),
                seed: 1,
                generations: 3,
                success_threshold: 5.0,
                stop_at_goal: true,
                checkpoint_every: 10,
            },
            crate::config::Preset::Paper,
        );
        let at = |generation, reached| Progress {
            generation,
            next_policy_id: 0,
            next_sim_job: 0,
            next_learn_job: 0,
            episodes: 0,
            env_steps: 0,
            best_goal_distance: f64::INFINITY,
            reached,
            wall_s: 0.0,
            metrics_lines: generation as usize,
            archive_rows: 0,
        };
        let mut run = cfg.run;
        assert!(!at(2, false).finished(&run) && at(3, false).finished(&run) && at(1, true).finished(&run));
        run.stop_at_goal = false;
        assert!(!at(1, true).finished(&run) && at(3, true).finished(&run));
    }

    #[test]
    fn the_schema_lists_exactly_the_fields_a_line_has() {
        fn keys_of<M: Serialize + Default>() -> Vec<String> {
            let v = serde_json::to_value(GenerationMetrics::<M>::default()).unwrap();
            let mut keys: Vec<String> = v.as_object().unwrap().keys().cloned().collect();
            keys.sort();
            keys
        }
        for (algo, keys) in [
            (Algo::NsGa, keys_of::<GaMetrics>()),
            (Algo::NsRl, keys_of::<RlMetrics>()),
            (Algo::NsEs, keys_of::<EsMetrics>()),
            (Algo::NsLc, keys_of::<LcMetrics>()),
        ] {
            let mut schema_keys = summary_keys(algo);
            schema_keys.sort();
            assert_eq!(schema_keys, keys, "{algo:?}");
        }
        let rl = summary_schema(Algo::NsRl);
        assert_eq!(rl["properties"]["k_novelty_before"]["type"], serde_json::json!(["number", "null"]));
        assert_eq!(rl["properties"]["sim_episodes"]["type"], "object");
        assert_eq!(rl["title"], crate::recording::SUMMARY_SCHEMA_NAME);
        assert!(!summary_keys(Algo::NsGa).contains(&"replaced".to_string()));
    }
}
