//! A run's whole configuration as typed structs, saved fully resolved (presets
//! expanded) as `RUN_DIR/config.toml`, which every process of the run reads.
//!
//! - [`preset`]: `paper` (default) and `authors-code`.
//! - [`ga`]: the GA and novelty settings (docs/reference.md#novelty, #ga).
//! - [`lc`]: NS-LC, the novelty-search-with-local-competition baseline (docs/reference.md#baselines).
//! - [`rl`], [`ddpg`]: NS-RL's improvement step and its DDPG (docs/reference.md#rl-step).
//! - [`es`]: the NS-ES baseline (docs/reference.md#baselines).
//! - [`RunSection`] and [`crate::transport::TransportConfig`]: the run and its plumbing.

pub mod ddpg;
pub mod es;
pub mod ga;
pub mod lc;
pub mod overrides;
pub mod preset;
pub mod rl;
pub mod transport;
pub mod valid;

use std::path::Path;

use anyhow::Context;
use serde::{Deserialize, Serialize};

pub use ddpg::{DdpgConfig, ReplayKind, RewardBonus, MAX_AWAC_TEMPERATURE, MAX_AWAC_WEIGHT};
pub use es::{ArchiveJoin, EsConfig, MetaNovelty, NoveltyDistance, Optimizer, Shaping};
pub use ga::{GaConfig, Mutation, MutationKeys, NoveltyConfig, MUTATION_SCALE};
pub use lc::{Competition, LcConfig, Variation};
pub use preset::{Preset, UnknownPreset};
pub use rl::{Goals, Improve, Replacement, RlStepConfig, Schedule};
pub use valid::{Field, Num, Rule, Section, Valid};

use crate::cli::{bad_input, OrBadInput};
use crate::env::{EnvName, EnvSpec};
use crate::transport::{RunId, TransportConfig, ICEORYX_CONFIG_FILE};

/// File name of the resolved configuration inside a run directory.
pub const CONFIG_FILE: &str = "config.toml";

/// Which search runs: one line per method here, the method itself in
/// `evolver/src/search/` (ARCHITECTURE.md lists what a method touches).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Algo {
    NsGa,
    NsRl,
    NsEs,
    NsLc,
}

impl Algo {
    pub const ALL: [Algo; 4] = [Algo::NsGa, Algo::NsRl, Algo::NsEs, Algo::NsLc];

    pub fn as_str(self) -> &'static str {
        match self {
            Algo::NsGa => "ns-ga",
            Algo::NsRl => "ns-rl",
            Algo::NsEs => "ns-es",
            Algo::NsLc => "ns-lc",
        }
    }

    /// Table 1's name of the method.
    pub fn label(self) -> &'static str {
        match self {
            Algo::NsGa => "NS-GA",
            Algo::NsRl => "NS-RL",
            Algo::NsEs => "NS-ES",
            Algo::NsLc => "NS-LC",
        }
    }

    /// The config sections only this method (and its twin, see
    /// [`Algo::may_set_sections_of`]) reads: `--set` of one of them for another method
    /// is refused. NS-LC and NS-ES read their own sections, not [ga].
    pub fn own_sections(self) -> &'static [&'static str] {
        match self {
            Algo::NsGa => &["ga"],
            Algo::NsRl => &["rl", "ddpg"],
            Algo::NsEs => &["es"],
            Algo::NsLc => &["lc"],
        }
    }

    /// Whether `--set` may change `owner`'s own sections in a run of this method: its
    /// own, and each other's for NS-GA and NS-RL: NS-RL's GA is NS-GA's, and NS-GA is
    /// NS-RL without the improvement step (its ablation), so a pair of twin runs
    /// shares one command line.
    pub fn may_set_sections_of(self, owner: Algo) -> bool {
        let twins = [Algo::NsGa, Algo::NsRl];
        owner == self || (twins.contains(&self) && twins.contains(&owner))
    }

    /// The methods that may set `owner`'s own sections, for messages: "ns-ga and ns-rl".
    pub fn setters_of(owner: Algo) -> String {
        let names: Vec<&str> = Algo::ALL.into_iter().filter(|a| a.may_set_sections_of(owner)).map(Algo::as_str).collect();
        names.join(" and ")
    }
}

impl std::fmt::Display for Algo {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for Algo {
    type Err = String;
    fn from_str(s: &str) -> Result<Algo, String> {
        Algo::ALL.into_iter().find(|a| a.as_str() == s).ok_or_else(|| {
            let names: Vec<&str> = Algo::ALL.iter().map(|a| a.as_str()).collect();
            format!("unknown algorithm {s:?}; valid choices: {}", names.join(", "))
        })
    }
}

/// What run this is and what it searches.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    /// 8 hex digits; names the run's shared memory.
    pub run_id: String,
    pub env: EnvName,
    pub algo: Algo,
    /// The preset the algorithm sections were expanded from.
    pub preset: String,
    pub seed: u64,
    /// Stop after this many generations if the goal is not reached first.
    pub generations: u32,
    /// Success when the final distance to the goal is below this.
    pub success_threshold: f64,
    /// Stop as soon as an episode reaches the goal.
    pub stop_at_goal: bool,
    /// Write a checkpoint every this many generations.
    pub checkpoint_every: u32,
}

impl RunSection {
    pub fn run_id(&self) -> anyhow::Result<RunId> {
        RunId::parse(&self.run_id).or_bad_input()
    }

    pub fn env_spec(&self) -> EnvSpec {
        self.env.spec().with_success_threshold(self.success_threshold)
    }

    /// Whether a run that has reached the goal (or not) is stopped there: no budget
    /// takes it further.
    pub fn stopped_at_goal(&self, reached: bool) -> bool {
        reached && self.stop_at_goal
    }

    /// Whether a run at `generation` (generations done) has ended: it stopped at its
    /// goal or has run its budget. One that has not can be resumed or run on.
    pub fn finished(&self, generation: u32, reached: bool) -> bool {
        self.stopped_at_goal(reached) || generation >= self.generations
    }
}

/// The most generations a run may ask for: a million are 50 M episodes at the
/// paper's population, years of simulation (the paper's runs take under 1,000).
pub const MAX_GENERATIONS: u64 = 1_000_000;
/// The largest success radius: the widest arena is about 40 units across, so
/// beyond 1,000 every episode succeeds and the threshold means nothing.
pub const MAX_SUCCESS_THRESHOLD: f64 = 1_000.0;

impl Section for RunSection {
    fn fields(&self) -> Vec<Field> {
        vec![
            // config.toml is TOML, whose integers are i64.
            Field::new("run.seed", self.seed, Valid::whole(0, i64::MAX as u64)),
            Field::new("run.generations", self.generations, Valid::whole(1, MAX_GENERATIONS)),
            Field::new("run.success_threshold", self.success_threshold, Valid::above(0.0, MAX_SUCCESS_THRESHOLD)),
            Field::new("run.checkpoint_every", self.checkpoint_every, Valid::whole(1, MAX_GENERATIONS)),
        ]
    }

    fn rules(&self) -> Vec<Rule> {
        vec![
            Rule::new(RunId::parse(&self.run_id).is_ok(), || format!("run.run_id = {:?} is not 8 hex digits", self.run_id)),
            Rule::new(self.preset.parse::<Preset>().is_ok(), || {
                format!("run.preset = {:?}: {}", self.preset, UnknownPreset(self.preset.clone()))
            }),
        ]
    }
}

/// Keys `--set` may not change: (key, the flag of `evolver init` that sets it, why).
pub const FLAG_KEYS: [(&str, &str, &str); 2] = [
    ("run.preset", "--preset", "a preset is expanded into every section; relabelling it would keep the other preset's numbers"),
    ("run.run_id", "--run-id", "it also names the run's shared memory in iceoryx2.toml, which is written from the flag"),
];

/// Everything a run is: what config.toml holds.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunConfig {
    pub run: RunSection,
    pub transport: TransportConfig,
    pub ga: GaConfig,
    pub novelty: NoveltyConfig,
    pub rl: RlStepConfig,
    pub ddpg: DdpgConfig,
    /// NS-ES's settings: present only in an ns-es run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub es: Option<EsConfig>,
    /// NS-LC's settings: present only in an ns-lc run.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub lc: Option<LcConfig>,
}

impl RunConfig {
    /// The configuration of a new run from a preset; a method's own section only
    /// for that method.
    pub fn from_preset(run: RunSection, preset: Preset) -> RunConfig {
        let algo = run.algo;
        RunConfig {
            run: RunSection { preset: preset.name().to_string(), ..run },
            transport: TransportConfig::default(),
            ga: GaConfig::for_preset(preset),
            novelty: NoveltyConfig::for_preset(preset),
            rl: RlStepConfig::for_preset(preset),
            ddpg: DdpgConfig::preset(preset),
            es: (algo == Algo::NsEs).then(|| EsConfig::for_preset(preset)),
            lc: (algo == Algo::NsLc).then(|| LcConfig::for_preset(preset)),
        }
    }

    /// A method's own section, present exactly when the run is of that method.
    fn method_sections(&self) -> Vec<(&'static str, Algo, Option<&dyn Section>)> {
        vec![
            ("es", Algo::NsEs, self.es.as_ref().map(|s| s as &dyn Section)),
            ("lc", Algo::NsLc, self.lc.as_ref().map(|s| s as &dyn Section)),
        ]
    }

    /// Every range and rule of every section, and the rules between sections;
    /// the first violation is one line of bad input.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }

    /// Writes config.toml. One that exists (a stopped run's budget changed by
    /// `evolver extend`) is replaced whole or not at all, keeping its mode: a crash
    /// then must not leave a run with half a config.
    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = run_dir.join(CONFIG_FILE);
        let text = toml::to_string_pretty(self).context("serialise config")?;
        if path.exists() {
            crate::atomic_file::write(&path, text.as_bytes())
        } else {
            std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))
        }
    }

    /// Reads and checks a run directory's config.toml. Everything wrong with it
    /// (no such file, TOML that does not parse, a value out of range, a run id
    /// iceoryx2.toml does not share) is the user's: bad input.
    pub fn load(run_dir: &Path) -> anyhow::Result<RunConfig> {
        let path = run_dir.join(CONFIG_FILE);
        let text = std::fs::read_to_string(&path).map_err(|e| {
            bad_input(format!("cannot read {} (is {} a run directory?): {e}", path.display(), run_dir.display()))
        })?;
        let cfg: RunConfig = toml::from_str(&text).map_err(|e| {
            let line = e.span().map_or(String::new(), |s| format!(" line {}", text[..s.start].lines().count().max(1)));
            let message: Vec<&str> = e.message().lines().map(str::trim).filter(|l| !l.is_empty()).collect();
            bad_input(format!("bad config {}{line}: {}", path.display(), message.join(": ")))
        })?;
        cfg.validate().with_context(|| format!("bad config {}", path.display()))?;
        cfg.check_iceoryx_config(run_dir)?;
        Ok(cfg)
    }

    /// The run id in config.toml must be the one iceoryx2.toml names the run's shared
    /// memory by (where the run directory has one): a run id edited by hand would
    /// have this process look for a run no one else is in.
    fn check_iceoryx_config(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = run_dir.join(ICEORYX_CONFIG_FILE);
        let Ok(text) = std::fs::read_to_string(&path) else { return Ok(()) };
        let expected = self.run.run_id()?.prefix();
        let prefix = toml::from_str::<toml::Table>(&text)
            .ok()
            .and_then(|t| t.get("global")?.get("prefix")?.as_str().map(str::to_string));
        if !prefix.as_deref().is_some_and(|p| self.run.run_id().is_ok_and(|run| run.names_domain(p))) {
            return Err(bad_input(format!(
                "{} is not one run: config.toml has run.run_id = {:?} but {} has prefix {:?} (expected {expected:?}); the run id is fixed by `evolver init`",
                run_dir.display(),
                self.run.run_id,
                path.display(),
                prefix.unwrap_or_default(),
            )));
        }
        Ok(())
    }
}

impl RunConfig {
    /// The most individuals one generation publishes as its population (what the
    /// recorder must take), with the key that sets it: NS-LC publishes the
    /// individuals it evaluates, `lc.population` in generation 0 and `lc.offspring`
    /// after it; NS-ES its meta-population; the GA's methods their `ga.population`.
    pub fn published_population(&self) -> (&'static str, usize) {
        match (&self.lc, &self.es) {
            (Some(lc), _) if lc.offspring > lc.population => ("lc.offspring", lc.offspring),
            (Some(lc), _) => ("lc.population", lc.population),
            (None, Some(es)) => ("es.meta_population", es.meta_population),
            (None, None) => ("ga.population", self.ga.population),
        }
    }

    fn sections(&self) -> Vec<&dyn Section> {
        let mut all: Vec<&dyn Section> = vec![&self.run, &self.transport, &self.ga, &self.novelty, &self.rl, &self.ddpg];
        all.extend(self.method_sections().into_iter().filter_map(|(_, _, s)| s));
        all
    }
}

impl Section for RunConfig {
    fn fields(&self) -> Vec<Field> {
        self.sections().iter().flat_map(|s| s.fields()).collect()
    }

    fn rules(&self) -> Vec<Rule> {
        let mut rules: Vec<Rule> = self.sections().iter().flat_map(|s| s.rules()).collect();
        rules.push(Rule::new(self.run.algo != Algo::NsRl || self.rl.k <= self.ga.population, || {
            format!("rl.k = {} cannot exceed ga.population = {}", self.rl.k, self.ga.population)
        }));
        let algo = self.run.algo;
        rules.push(Rule::new(self.run.preset != Preset::NsrlPlus.name() || matches!(algo, Algo::NsRl | Algo::NsGa), move || {
            format!("run.preset = \"nsrl+\" improves NS-RL (and NS-GA, its ablation); run.algo = {:?} has the presets paper and authors-code", algo.as_str())
        }));
        for (name, owner, section) in self.method_sections() {
            rules.push(Rule::new(section.is_some() == (owner == algo), move || match section {
                Some(_) => format!("[{name}] holds {owner}'s settings but run.algo = {algo:?}", algo = algo.as_str()),
                None => format!("run.algo = {:?} needs its [{name}] section", algo.as_str()),
            }));
        }
        rules
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run_section() -> RunSection {
        RunSection {
            run_id: "0000abcd".into(),
            env: EnvName::AntPush,
            algo: Algo::NsRl,
            preset: String::new(),
            seed: 3,
            generations: 10,
            success_threshold: 5.0,
            stop_at_goal: true,
            checkpoint_every: 10,
        }
    }

    #[test]
    fn config_round_trips_through_its_file() {
        let dir = tempfile::tempdir().unwrap();
        for preset in Preset::ALL {
            let cfg = RunConfig::from_preset(run_section(), preset);
            cfg.validate().unwrap();
            cfg.save(dir.path()).unwrap();
            assert_eq!(RunConfig::load(dir.path()).unwrap(), cfg);
            assert_eq!(cfg.run.preset, preset.name());
        }
    }

    #[test]
    fn the_published_population_is_the_largest_a_generation_evaluates() {
        let mut cfg = RunConfig::from_preset(run_section(), Preset::Paper);
        cfg.ga.population = 7;
        assert_eq!(cfg.published_population(), ("ga.population", 7));
        cfg = RunConfig::from_preset(RunSection { algo: Algo::NsLc, ..run_section() }, Preset::Paper);
        cfg.ga.population = 7;
        let lc = cfg.lc.as_mut().unwrap();
        (lc.population, lc.offspring) = (20, 30);
        assert_eq!(cfg.published_population(), ("lc.offspring", 30));
        cfg.lc.as_mut().unwrap().offspring = 5;
        assert_eq!(cfg.published_population(), ("lc.population", 20));
    }

    #[test]
    fn bad_files_name_the_problem() {
        let dir = tempfile::tempdir().unwrap();
        assert!(RunConfig::load(dir.path()).unwrap_err().to_string().contains("run directory"));
        std::fs::write(dir.path().join(CONFIG_FILE), "[run]\nseed = 1\n").unwrap();
        let err = format!("{:#}", RunConfig::load(dir.path()).unwrap_err());
        assert!(err.contains("config.toml"), "{err}");
        let mut cfg = RunConfig::from_preset(run_section(), Preset::Paper);
        cfg.ga.elites = 99;
        cfg.save(dir.path()).unwrap();
        let err = format!("{:#}", RunConfig::load(dir.path()).unwrap_err());
        assert!(err.contains("ga.elites"), "{err}");
    }

    /// Whatever is wrong with a run directory's config is bad input, on one line.
    fn load_refusal(dir: &Path) -> String {
        let err = RunConfig::load(dir).unwrap_err();
        assert!(crate::cli::is_bad_input(&err), "{err:#}");
        let line = format!("{err:#}");
        assert!(!line.contains('\n'), "{line}");
        line
    }

    #[test]
    fn hand_edited_files_get_the_same_checks() {
        let dir = tempfile::tempdir().unwrap();
        assert!(load_refusal(dir.path()).contains("run directory"));
        let cfg = RunConfig::from_preset(run_section(), Preset::Paper);
        cfg.save(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(CONFIG_FILE)).unwrap();
        let edit = |from: &str, to: &str| {
            assert!(text.contains(from), "{from}");
            std::fs::write(dir.path().join(CONFIG_FILE), text.replace(from, to)).unwrap();
            load_refusal(dir.path())
        };
        assert!(edit("population = 50", "population = 100000000").ends_with("ga.population = 100000000 is out of range: 2..=10000"));
        assert!(edit("heartbeat_ms = 200", "heartbeat_ms = 0").contains("transport.heartbeat_ms = 0"));
        assert!(edit("[ga]", "[ga").contains("line "));
        assert!(edit("population = 50", "population = 4294967296999999999999").contains("config.toml"));

        // config.toml and iceoryx2.toml must name the same run.
        std::fs::write(dir.path().join(CONFIG_FILE), &text).unwrap();
        crate::transport::write_iceoryx_config(dir.path(), RunId(0xabcd)).unwrap();
        RunConfig::load(dir.path()).unwrap();
        assert!(edit("run_id = \"0000abcd\"", "run_id = \"0000beef\"").contains("iceoryx2.toml"));
    }

    #[test]
    fn ranges_and_rules_cover_every_section() {
        let cfg = RunConfig::from_preset(run_section(), Preset::AuthorsCode);
        let keys: Vec<&str> = cfg.fields().iter().map(|f| f.key).collect();
        for key in ["run.generations", "transport.job_deadline_ms", "ga.mutation.std", "novelty.k", "rl.k", "ddpg.target_action_clip"] {
            assert!(keys.contains(&key), "{key} not in {keys:?}");
        }
        let bad = |f: fn(&mut RunConfig)| {
            let mut c = cfg.clone();
            f(&mut c);
            c.validate().unwrap_err().to_string()
        };
        assert_eq!(bad(|c| c.rl.k = 60), "rl.k = 60 cannot exceed ga.population = 50");
        assert!(bad(|c| c.ga.elites = 50).contains("ga.elites = 50 must be less than ga.population = 50"));
        assert!(bad(|c| c.run.preset = "authors".into()).contains("unknown preset"));
        assert!(bad(|c| c.run.run_id = "xyz".into()).contains("run.run_id"));
        assert!(bad(|c| c.run.seed = u64::MAX).contains("run.seed"));
        assert!(bad(|c| c.ddpg.target_action_clip = Some(f32::INFINITY)).contains("ddpg.target_action_clip = inf"));
    }
}
