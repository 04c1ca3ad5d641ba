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

mod archive;
mod checkpoint;
pub use archive::{read_archive, ArchiveEntry, Bc, Origin};
pub use checkpoint::{checkpoint_path, LoadedCheckpoint};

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
    /// Busy and attached seconds of the generations before `generation` (the run's
    /// `sim_busy_run`, `learner_busy_run`); zero in checkpoints made before it was kept.
    #[serde(default)]
    pub utilisation: Utilisation,
}

impl Progress {
    /// Whether the run has ended: it reached the goal (and `run.stop_at_goal` stops
    /// it there) or it has run its `run.generations`. A run that has not can be resumed.
    pub fn finished(&self, run: &crate::config::RunSection) -> bool {
        run.finished(self.generation, self.reached)
    }

    /// Whether the run reached the goal and `run.stop_at_goal` ended it there: no
    /// budget takes it further.
    pub fn stopped_at_goal(&self, run: &crate::config::RunSection) -> bool {
        run.stopped_at_goal(self.reached)
    }
}

/// Busy and attached seconds of sims and learners over some generations: what the
/// utilisation keys of a metrics line divide (their docs on [`GenerationMetrics`]
/// say what each counts).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Utilisation {
    pub sim_busy_s: f64,
    pub sim_attached_s: f64,
    pub learner_busy_s: f64,
    pub learner_attached_s: f64,
}

impl Utilisation {
    /// Busy over attached seconds of the sims; None when no sim was attached.
    pub fn sim_busy(&self) -> Option<f64> {
        busy_share(self.sim_busy_s, self.sim_attached_s)
    }

    pub fn learner_busy(&self) -> Option<f64> {
        busy_share(self.learner_busy_s, self.learner_attached_s)
    }

    /// What was added between `earlier` and `self` (two readings of running totals).
    pub fn since(&self, earlier: &Utilisation) -> Utilisation {
        Utilisation {
            sim_busy_s: self.sim_busy_s - earlier.sim_busy_s,
            sim_attached_s: self.sim_attached_s - earlier.sim_attached_s,
            learner_busy_s: self.learner_busy_s - earlier.learner_busy_s,
            learner_attached_s: self.learner_attached_s - earlier.learner_attached_s,
        }
    }

    pub fn add(&mut self, more: &Utilisation) {
        self.sim_busy_s += more.sim_busy_s;
        self.sim_attached_s += more.sim_attached_s;
        self.learner_busy_s += more.learner_busy_s;
        self.learner_attached_s += more.learner_attached_s;
    }
}

fn busy_share(busy: f64, attached: f64) -> Option<f64> {
    (attached > 0.0).then(|| busy / attached)
}

/// Keys whose values are measured times (or ratios of them): two runs of one seed
/// differ in these, whatever else they repeat. Comparisons of runs leave them out.
pub const MEASURED_KEYS: [&str; 10] =
    ["wall_s", "unix_time", "sim_s", "learner_s", "evolver_s", "sim_busy", "sim_busy_run", "learner_busy", "learner_busy_run", "updates_per_s"];

/// The scopes a metrics key's doc comment starts with, and what each means: every
/// field's doc reads `<scope>, <unit>: <meaning>` (checked, and tabulated in
/// docs/metrics.md, by [`crate::metrics_doc`]).
pub const SCOPES: [(&str, &str); 4] = [
    ("Per generation", "this generation alone"),
    ("Cumulative", "the run so far, from generation 0 (a resumed run carries it on from its checkpoint)"),
    ("Since start", "since this evolver process started: a resumed run counts from 0 again"),
    ("At the end", "the state when the generation ended"),
];

// Every field's doc comment below is a key's reference entry (docs/metrics.md is
// generated from them): `<scope>, <unit>: <meaning>`, scope one of SCOPES.

/// One generation's line in metrics.jsonl: what every method reports, then the
/// method's own fields (`M`, flattened into the same object). Keys added after
/// runs were made have `serde(default)`, so older lines still read.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct GenerationMetrics<M> {
    /// Per generation, index: the generation this line describes, from 0.
    pub generation: u32,
    /// Cumulative, episodes: the evaluations sims ran, each job counted once (those
    /// whose slab failed its check too).
    pub episodes: u64,
    /// Cumulative, env steps: simulated in the evaluations whose slab passed its check.
    pub env_steps: u64,
    /// Cumulative, seconds: the search's wall time, from the first generation of each
    /// evolver process of the run to the end of this one.
    pub wall_s: f64,
    /// At the end, Unix seconds: the system clock when the line was written (seconds
    /// since 1970-01-01 UTC); 0 in lines written before it was recorded.
    #[serde(default)]
    pub unix_time: f64,
    /// Per generation, novelty: the highest novelty of the BCs the method scored.
    pub best_novelty: f64,
    /// Per generation, novelty: the mean novelty of the BCs the method scored.
    pub mean_novelty: f64,
    /// Cumulative, maze units: the smallest final distance to the goal of any episode.
    pub best_goal_distance: f64,
    /// Per generation, boolean: an episode of this generation reached the goal.
    pub reached: bool,
    /// Per generation, seconds: wall time the evolver spent waiting for evaluations on the sims.
    pub sim_s: f64,
    /// Per generation, seconds: wall time the evolver spent waiting for learn jobs on the learners.
    pub learner_s: f64,
    /// Per generation, seconds: the rest of the generation's wall time, the evolver's
    /// own work (novelty, selection, variation).
    pub evolver_s: f64,
    /// Per generation, share of attached time: the sims' busy seconds over their attached
    /// seconds; null when no sim was attached. Busy: the `sim_seconds` of each slab of
    /// this run's evaluation jobs (accepted or a duplicate; not replayed ones) that the
    /// evolver read during the generation from a sim attached then, where
    /// `sim_seconds` is the sim's monotonic clock from the episode's start to its
    /// slab's header being written. Attached: over the sims, the part of the generation each was a member
    /// of the run as the evolver saw it, from its first heartbeat the evolver read to
    /// its leaving (a leaving heartbeat, or `transport.peer_timeout_ms` of silence).
    /// At most 1 but for a late duplicate of an earlier generation's job.
    #[serde(default)]
    pub sim_busy: Option<f64>,
    /// Cumulative, share of attached time: `sim_busy` over every generation so far, their
    /// busy seconds summed over their attached seconds summed; null when none had a sim.
    #[serde(default)]
    pub sim_busy_run: Option<f64>,
    /// Per generation, share of attached time: the learners' busy seconds over their
    /// attached seconds (counted as for `sim_busy`); null when no learner was attached.
    /// Busy: the `seconds` of each learn result the evolver took this generation, the
    /// learner's monotonic clock from taking the job to sending its result (waiting
    /// for the job's replay, the DDPG updates, the state snapshot). Learners idle by
    /// design while the sims evaluate.
    #[serde(default)]
    pub learner_busy: Option<f64>,
    /// Cumulative, share of attached time: `learner_busy` over every generation so far;
    /// null when none had a learner.
    #[serde(default)]
    pub learner_busy_run: Option<f64>,
    /// At the end, sims: attached when the generation ended.
    pub sims: usize,
    /// At the end, learners: attached when the generation ended.
    pub learners: usize,
    /// Per generation, episodes by sim id: this generation's episodes by the sim that ran them.
    pub sim_episodes: BTreeMap<u32, u64>,
    /// Per generation, learn jobs by learner id: this generation's learn jobs whose
    /// result the evolver took, by the learner that did them.
    pub learner_jobs: BTreeMap<u32, u64>,
    /// Since start, slabs: lost in transport (gaps in a sim's sequence numbers).
    pub lost_slabs: u64,
    /// Since start, slabs: refused by their check (out-of-range fields, non-finite numbers).
    pub bad_slabs: u64,
    /// Since start, learn results: refused by their check (non-finite weights,
    /// diagnostics that are out of range or do not add up).
    pub bad_results: u64,
    /// Since start, policies: with non-finite weights, never evaluated.
    pub bad_policies: u64,
    /// Since start, slabs: recorded episodes a replay tool published into the run,
    /// counted and never taken for results.
    pub replayed_slabs: u64,
    /// Since start, evaluation jobs: issued again because their sim left or missed
    /// `transport.job_deadline_ms`.
    pub reissued_jobs: u64,
    /// Since start, slabs: late or repeated results of evaluation jobs already done, dropped.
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
    /// Per generation, novelty: the mean novelty of the k policies chosen for
    /// improvement (Fig. 4); null when the step did not run.
    pub k_novelty_before: Option<f64>,
    /// Per generation, novelty: the mean novelty of the improved policies that came
    /// back, as scored for replacement (Fig. 4); null when the step did not run.
    pub k_novelty_after: Option<f64>,
    /// Per generation, ratio: how far the learners moved the improved policies that
    /// came back, the mean of |theta' - theta| / |theta| over their weights (one
    /// mutation of `authors-code` and `nsrl+` moves a policy about 0.095); null when
    /// the step did not run.
    #[serde(default)]
    pub k_weight_change: Option<f64>,
    /// Per generation, policies: improved policies that replaced their originals
    /// (`rl.schedule = overlapped`: that the next population kept unchanged, as an
    /// elite or an unmutated child).
    pub replaced: usize,
    /// Per generation, share: the fraction of the generation's evaluations (its
    /// population's and the improved policies') whose policy is an RL-improved one or
    /// descends from one.
    #[serde(default)]
    pub rl_descended: f64,
    /// Per generation, improvements: how many RL improvements the line of descent of
    /// the generation's evaluation nearest the goal has (parent to child, back to
    /// the initial policy); in the generation that reaches the goal, the line of the
    /// policy that got nearest it. 0: the GA alone made that policy.
    #[serde(default)]
    pub closest_rl_improvements: u32,
    /// Per generation, text: "ran", or why the step did not run (or ran for some).
    pub rl_step: String,
    #[serde(flatten)]
    pub learner: LearnerDiagnostics,
}

/// How the learners' DDPG went in one generation's learn jobs: over the results
/// the evolver took, as the learners reported them (docs/reference.md#ddpg).
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
#[serde(default)]
pub struct LearnerDiagnostics {
    /// Per generation, squared return: the critic's loss, the mean of (y - Q(s, a, g))^2
    /// over every DDPG update of the generation's learn jobs (each job's mean weighted
    /// by its updates); null when no update ran.
    pub critic_loss: Option<f64>,
    /// Per generation, return: the actor's loss, the mean of -Q(s, pi(s), g) over every
    /// update (as `critic_loss`); null when no update ran.
    pub actor_loss: Option<f64>,
    /// Per generation, return: the mean of Q(s, a, g) over the sampled transitions of
    /// every update (as `critic_loss`); null when no update ran.
    pub mean_q: Option<f64>,
    /// Per generation, transitions: the largest replay a learn job of the generation
    /// trained on (0: a job found it empty); null when no job came back.
    pub replay_size: Option<u64>,
    /// Per generation, updates: DDPG updates the generation's learn jobs ran (jobs
    /// undone or without data ran none); null when no job came back.
    pub updates: Option<u64>,
    /// Per generation, updates/s: `updates` over the learners' seconds inside them
    /// (their monotonic clocks): the rate one learner trains at; null when no update ran.
    pub updates_per_s: Option<f64>,
}

/// NS-ES's generation: the parent picked from the meta-population and its update.
/// Its novelty (here and in `best_novelty`/`mean_novelty`, the perturbations') is in
/// the run's `es.distance`: squared distances under `authors-code`.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct EsMetrics {
    /// Per generation, index: the meta-population member picked as the parent.
    pub parent: usize,
    /// Per generation, novelty by member: each meta-population member's novelty against
    /// the archive when the parent was picked.
    pub meta_novelty: Vec<f64>,
    /// Per generation, novelty: of the updated parent's BC (its evaluation after the step).
    pub parent_novelty_after: f64,
    /// Per generation, weight units: the Euclidean norm of the step's parameter change.
    pub step_norm: f64,
}

/// NS-LC's generation: NSGA-II over (novelty, local competition). Generation 0
/// evaluates and ranks the initial population, which stands in for the offspring.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize, JsonSchema)]
pub struct LcMetrics {
    /// Per generation, fronts: non-dominated fronts among parents and offspring.
    pub fronts: usize,
    /// Per generation, individuals: in the first front.
    pub first_front: usize,
    /// Per generation, LC score: the offspring's mean local competition (the preset's
    /// `lc.competition`: a neighbour count, or a share of neighbours near the goal).
    pub mean_lc: f64,
    /// Per generation, LC score: the offspring's highest local competition.
    pub best_lc: f64,
    /// Per generation, individuals: offspring among the survivors (the next parents).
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
            method: RlMetrics {
                k_novelty_before: Some(1.5),
                k_novelty_after: None,
                k_weight_change: Some(0.1),
                replaced: 2,
                rl_step: "ran".into(),
                rl_descended: 0.25,
                closest_rl_improvements: 1,
                learner: LearnerDiagnostics { critic_loss: Some(0.5), replay_size: Some(4000), ..Default::default() },
            },
            ..Default::default()
        };
        let line = serde_json::to_vec(&m).unwrap();
        let v: Value = serde_json::from_slice(&line).unwrap();
        assert_eq!(v["replaced"], 2, "method fields sit beside the common ones: {v}");
        assert_eq!(v["k_novelty_after"], Value::Null);
        assert_eq!((v["critic_loss"].as_f64(), v["replay_size"].as_u64()), (Some(0.5), Some(4000)), "diagnostics sit flat too: {v}");
        assert_eq!(v["mean_q"], Value::Null);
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
            utilisation: Utilisation::default(),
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
        assert!(summary_keys(Algo::NsRl).contains(&"critic_loss".to_string()));
    }

    #[test]
    fn lines_and_checkpoints_written_before_the_newer_keys_still_read() {
        let mut v = serde_json::to_value(GenerationMetrics::<RlMetrics> { generation: 2, ..Default::default() }).unwrap();
        let newer = ["unix_time", "sim_busy", "sim_busy_run", "learner_busy", "learner_busy_run", "critic_loss", "actor_loss", "mean_q", "replay_size", "updates", "updates_per_s"];
        for key in newer {
            v.as_object_mut().unwrap().remove(key).unwrap_or_else(|| panic!("no {key}"));
        }
        let line = serde_json::to_vec(&v).unwrap();
        let any = AnyGenerationMetrics::parse(&line).unwrap();
        assert_eq!((any.generation, any.unix_time, any.sim_busy), (2, 0.0, None));
        assert_eq!(any.method_fields::<RlMetrics>().unwrap().learner, LearnerDiagnostics::default());

        let progress = Progress {
            generation: 1,
            next_policy_id: 0,
            next_sim_job: 0,
            next_learn_job: 0,
            episodes: 0,
            env_steps: 0,
            best_goal_distance: 1.0,
            reached: false,
            wall_s: 0.0,
            metrics_lines: 1,
            archive_rows: 0,
            utilisation: Utilisation { sim_busy_s: 1.0, ..Default::default() },
        };
        let mut v = serde_json::to_value(progress).unwrap();
        v.as_object_mut().unwrap().remove("utilisation").unwrap();
        let old: Progress = serde_json::from_value(v).unwrap();
        assert_eq!(old, Progress { utilisation: Utilisation::default(), ..progress });
    }

    #[test]
    fn utilisation_is_busy_over_attached_and_null_without_attached_time() {
        let mut run = Utilisation::default();
        assert_eq!((run.sim_busy(), run.learner_busy()), (None, None));
        let before = Utilisation { sim_busy_s: 10.0, sim_attached_s: 20.0, learner_busy_s: 1.0, learner_attached_s: 4.0 };
        let after = Utilisation { sim_busy_s: 16.0, sim_attached_s: 28.0, learner_busy_s: 1.0, learner_attached_s: 4.0 };
        let generation = after.since(&before);
        assert_eq!(generation.sim_busy(), Some(0.75));
        assert_eq!(generation.learner_busy(), None, "no learner attached in between");
        run.add(&before);
        run.add(&generation);
        assert_eq!(run, after);
        assert_eq!(run.learner_busy(), Some(0.25));
    }

    #[test]
    fn measured_keys_are_keys_of_a_line() {
        let all: Vec<String> = Algo::ALL.into_iter().flat_map(summary_keys).collect();
        for key in MEASURED_KEYS {
            assert!(all.iter().any(|k| k == key), "{key} is in no method's line");
        }
    }
}
