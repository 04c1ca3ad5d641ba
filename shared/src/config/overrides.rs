//! `--set section.key=value` on the command line: any field of the run's config,
//! `None` ones included, typed by the same serde structs that read config.toml and
//! checked against the same ranges ([`super::Section`]) before it is taken.

use serde_json::Value as Json;
use crate::cli::bad_input;
use super::{Algo, Field, Num, RunConfig, Section, FLAG_KEYS};

/// Applies `key.path=value` assignments in order; values are TOML (numbers,
/// booleans, "strings", inline tables for a whole enum such as
/// `ga.mutation={kind="multiplicative",gene_prob=0.9,std=0.1}`, or bare words taken
/// as strings). Every refusal is one line of bad input. The rules between fields
/// are the caller's [`RunConfig::validate`], once all assignments are in.
pub fn apply(config: &RunConfig, assignments: &[String]) -> anyhow::Result<RunConfig> {
    let mut config = config.clone();
    for assignment in assignments {
        config = apply_one(&config, assignment)?;
    }
    Ok(config)
}

/// The method whose own section an assignment (`es.sigma=0.1`) or key names, if any.
pub fn owner_of(assignment: &str) -> Option<Algo> {
    let section = assignment.split(['.', '=']).next().unwrap_or_default().trim();
    Algo::ALL.into_iter().find(|a| a.own_sections().contains(&section))
}

fn apply_one(config: &RunConfig, assignment: &str) -> anyhow::Result<RunConfig> {
    let (path, raw) = assignment
        .split_once('=')
        .ok_or_else(|| bad_input(format!("--set {assignment:?}: expected key.path=value")))?;
    let (path, raw) = (path.trim(), raw.trim());
    if let Some((_, flag, why)) = FLAG_KEYS.iter().find(|(key, _, _)| *key == path) {
        return Err(bad_input(format!("--set {path}: not settable, choose it with {flag} ({why})")));
    }
    let section = path.split('.').next().unwrap_or_default();
    let algo = config.run.algo;
    if let Some(owner) = owner_of(path).filter(|&owner| !algo.may_set_sections_of(owner)) {
        return Err(bad_input(format!("--set {path}: [{section}] holds settings of {} only, and this run is {algo}", Algo::setters_of(owner))));
    }
    let mut value = parse_value(raw);
    check_numbers(path, &mut value, raw, &config.fields())?;

    // JSON, not TOML: serde_json writes a None field as null, so it is a key here.
    let mut tree = serde_json::to_value(config).map_err(|e| anyhow::anyhow!("config to JSON: {e}"))?;
    let keys: Vec<&str> = path.split('.').collect();
    let mut node = &mut tree;
    for (depth, key) in keys.iter().enumerate() {
        let Json::Object(table) = node else {
            return Err(bad_input(format!("--set {path}: {} is not a section", keys[..depth].join("."))));
        };
        if !table.contains_key(*key) {
            let known: Vec<&String> = table.keys().collect();
            return Err(bad_input(format!("--set {path}: unknown key {key:?}; known here: {known:?}")));
        }
        node = table.get_mut(*key).expect("checked above");
    }
    if node.is_object() && !value.is_table() {
        return Err(bad_input(format!("--set {path}: is a section, not a value")));
    }
    *node = serde_json::to_value(&value).map_err(|e| bad_input(format!("--set {path}={raw}: {e}")))?;
    serde_json::from_value(tree).map_err(|e| bad_input(format!("--set {path}={raw}: {e}")))
}

/// Checks every number in `value` (a leaf, or each leaf of an inline table) against
/// its field's range. A whole number written as a float (`1e8`) becomes that
/// integer for an integer field, so the check and the message see 100000000.
fn check_numbers(key: &str, value: &mut toml::Value, shown: &str, fields: &[Field]) -> anyhow::Result<()> {
    if let toml::Value::Table(table) = value {
        for (name, leaf) in table.iter_mut() {
            // Debug keeps a float short (1e39); TOML's Display writes every digit.
            let text = match &*leaf {
                toml::Value::Float(v) => format!("{v:?}"),
                other => other.to_string(),
            };
            check_numbers(&format!("{key}.{name}"), leaf, &text, fields)?;
        }
        return Ok(());
    }
    let Some(field) = fields.iter().find(|f| f.key == key) else { return Ok(()) };
    let num = match *value {
        toml::Value::Integer(v) => Num::Whole(v.into()),
        toml::Value::Float(v) if field.valid.is_whole() && v.fract() == 0.0 && v.abs() < i64::MAX as f64 => {
            *value = toml::Value::Integer(v as i64);
            Num::Whole(v as i128)
        }
        toml::Value::Float(v) => Num::Real(v),
        _ => return Err(bad_input(format!("{key} = {shown} is not a number; valid: {}", field.valid))),
    };
    if field.valid.admits(num) {
        return Ok(());
    }
    Err(bad_input(match num {
        Num::Whole(_) => field.refusal(num),
        Num::Real(_) => field.refusal(shown),
    }))
}

fn parse_value(raw: &str) -> toml::Value {
    toml::from_str::<toml::Table>(&format!("v = {raw}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::{Mutation, Preset, RunSection};
    use crate::env::EnvName;

    fn config(preset: Preset) -> RunConfig {
        let run = RunSection {
            run_id: "0000abcd".into(),
            env: EnvName::AntMaze,
            algo: Algo::NsRl,
            preset: String::new(),
            seed: 1,
            generations: 10,
            success_threshold: 5.0,
            stop_at_goal: true,
            checkpoint_every: 10,
        };
        RunConfig::from_preset(run, preset)
    }

    fn set(assignments: &[&str]) -> anyhow::Result<RunConfig> {
        let assignments: Vec<String> = assignments.iter().map(|a| a.to_string()).collect();
        apply(&config(Preset::Paper), &assignments)
    }

    fn refusal(assignment: &str) -> String {
        let err = set(&[assignment]).unwrap_err();
        assert!(crate::cli::is_bad_input(&err), "{assignment}: not bad input: {err:#}");
        let line = format!("{err:#}");
        assert!(!line.contains('\n'), "{line}");
        line
    }

    #[test]
    fn sets_typed_values() {
        let out = set(&["ga.population=20", "ddpg.tau=0.1", "run.stop_at_goal=false", "run.env=ant-fall", "ddpg.gamma=1"]).unwrap();
        assert_eq!((out.ga.population, out.ddpg.tau, out.run.stop_at_goal, out.run.env), (20, 0.1, false, EnvName::AntFall));
        assert_eq!(out.ddpg.gamma, 1.0);
        // A whole number written as a float, for an integer field.
        assert_eq!(set(&["ga.population=1e2"]).unwrap().ga.population, 100);
        // A whole enum at once.
        let out = set(&["ga.mutation={kind=\"multiplicative\",gene_prob=0.5,std=0.2}"]).unwrap();
        assert_eq!(out.ga.mutation, Mutation::Multiplicative { gene_prob: 0.5, std: 0.2 });
        let out = set(&["ddpg.reward_bonus={constant=2.5}"]).unwrap();
        assert_eq!(out.ddpg.reward_bonus, crate::config::RewardBonus::Constant(2.5));
        assert!(refusal("ddpg.reward_bonus={constant=1e39}").starts_with("ddpg.reward_bonus.constant = 1e39 is out of range"));
    }

    #[test]
    fn none_fields_are_settable_with_their_type() {
        assert_eq!(config(Preset::Paper).ddpg.target_action_clip, None);
        assert_eq!(set(&["ddpg.target_action_clip=30"]).unwrap().ddpg.target_action_clip, Some(30.0));
        assert_eq!(refusal("ddpg.target_action_clip=1e39"), "ddpg.target_action_clip = 1e39 is out of range: (0, 1000000]");
    }

    #[test]
    fn values_out_of_their_fields_range_or_type_are_refused() {
        assert_eq!(refusal("ga.population=1e8"), "ga.population = 100000000 is out of range: 2..=10000");
        assert_eq!(refusal("run.success_threshold=inf"), "run.success_threshold = inf is out of range: (0, 1000]");
        assert_eq!(refusal("run.generations=0"), "run.generations = 0 is out of range: 1..=1000000");
        assert!(refusal("ddpg.steps_per_improvement=4294967296").starts_with("ddpg.steps_per_improvement = 4294967296 is out of range"));
        assert!(refusal("ddpg.steps_per_improvement=0").contains("1..=1000000"));
        assert_eq!(refusal("ga.mutation.sigma=1e39"), "ga.mutation.sigma = 1e39 is out of range: [0, 10]");
        assert!(refusal("ga.mutation={kind=\"multiplicative\",gene_prob=2.0,std=0.1}").starts_with("ga.mutation.gene_prob = 2.0 is out of range"));
        assert!(refusal("novelty.k=1e12").starts_with("novelty.k = 1000000000000 is out of range"));
        assert!(refusal("ddpg.batch_size=1e11").contains("1..=65536"));
        assert!(refusal("transport.heartbeat_ms=-5").contains("-5"));
        assert_eq!(refusal("ga.population=lots"), "ga.population = lots is not a number; valid: 2..=10000");
        assert!(refusal("run.env=ant-swim").contains("ant-swim"));
        assert!(refusal("run.stop_at_goal=3").contains("run.stop_at_goal=3"));
    }

    #[test]
    fn keys_of_init_flags_point_at_the_flag() {
        assert!(refusal("run.preset=authors-code").contains("--preset"));
        assert!(refusal("run.run_id=0000beef").contains("--run-id"));
    }

    #[test]
    fn rejects_unknown_keys_and_sections() {
        assert!(refusal("ga.populatoin=3").contains("unknown key \"populatoin\""));
        assert!(refusal("ga=3").contains("section"));
        assert!(refusal("ddpg.reward_bonus.constant=1").contains("ddpg.reward_bonus is not a section"));
        assert!(refusal("nothing").contains("key.path=value"));
    }

    #[test]
    fn a_setting_of_another_method_is_refused() {
        let mut ga = config(Preset::Paper);
        ga.run.algo = Algo::NsGa;
        for key in ["es.sigma=0.1", "lc.population=20"] {
            let err = apply(&ga, &[key.to_string()]).unwrap_err();
            assert!(crate::cli::is_bad_input(&err) && err.to_string().contains("and this run is ns-ga"), "{key}: {err:#}");
        }
        assert!(apply(&ga, &["rl.k=3".to_string()]).is_ok(), "NS-GA, NS-RL's ablation, shares its settings");
        assert!(set(&["rl.k=3"]).is_ok(), "an NS-RL run takes its own");
        let es = RunConfig::from_preset(RunSection { algo: Algo::NsEs, ..ga.run.clone() }, Preset::Paper);
        let set_es = apply(&es, &["es.sigma=0.1".to_string()]).unwrap();
        assert_eq!(set_es.es.unwrap().sigma, 0.1);
        assert!(apply(&es, &["rl.k=3".to_string()]).unwrap_err().to_string().contains("[rl] holds settings of ns-ga and ns-rl only, and this run is ns-es"));
        // NS-ES and NS-LC never read [ga]: a GA setting would be silently ignored.
        assert!(apply(&es, &["ga.init_std=0.2".to_string()]).unwrap_err().to_string().contains("[ga] holds settings of ns-ga and ns-rl only, and this run is ns-es"));
        assert!(set(&["ga.population=8"]).is_ok(), "NS-RL's GA is NS-GA's");
    }
}
