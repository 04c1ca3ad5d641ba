//! `--set section.key=value` on the command line: any field of the run's config,
//! typed and validated by the same serde structs that read config.toml.

use anyhow::{bail, Context};
use serde::de::DeserializeOwned;
use serde::Serialize;

/// Applies `key.path=value` assignments to a config; values are TOML (numbers,
/// booleans, "strings" or bare words taken as strings).
pub fn apply<T: Serialize + DeserializeOwned>(config: &T, assignments: &[String]) -> anyhow::Result<T> {
    let mut tree = toml::Value::try_from(config).context("config to TOML")?;
    for assignment in assignments {
        let (path, raw) = assignment.split_once('=').with_context(|| format!("--set {assignment:?}: expected key.path=value"))?;
        let value = parse_value(raw.trim());
        let mut node = &mut tree;
        let keys: Vec<&str> = path.trim().split('.').collect();
        for (depth, key) in keys.iter().enumerate() {
            let table = node.as_table_mut().with_context(|| format!("--set {path}: {} is not a section", keys[..depth].join(".")))?;
            if !table.contains_key(*key) {
                let known: Vec<&String> = table.keys().collect();
                bail!("--set {path}: unknown key {key:?}; known here: {known:?}");
            }
            node = table.get_mut(*key).expect("checked above");
        }
        if node.is_table() {
            bail!("--set {path}: is a section, not a value");
        }
        *node = value;
    }
    tree.try_into().map_err(|e: toml::de::Error| anyhow::anyhow!("--set: {}", e.message()))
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
    use serde::Deserialize;

    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct Inner {
        n: u32,
        x: f64,
        name: String,
    }
    #[derive(Serialize, Deserialize, Debug, PartialEq)]
    struct Outer {
        inner: Inner,
        flag: bool,
    }

    fn sample() -> Outer {
        Outer { inner: Inner { n: 1, x: 0.5, name: "a".into() }, flag: false }
    }

    #[test]
    fn sets_typed_values() {
        // A whole number where a float is expected is taken as that float.
        let out = apply(&sample(), &["inner.x=2".into()]).unwrap();
        assert_eq!(out.inner.x, 2.0);
        let out = apply(&sample(), &["inner.n=7".into(), "flag=true".into(), "inner.name=paper".into(), "inner.x=2.5".into()]).unwrap();
        assert_eq!(out, Outer { inner: Inner { n: 7, x: 2.5, name: "paper".into() }, flag: true });
    }

    #[test]
    fn rejects_unknown_keys_and_bad_types() {
        let e = apply(&sample(), &["inner.m=1".into()]).unwrap_err().to_string();
        assert!(e.contains("unknown key \"m\""), "{e}");
        let e = apply(&sample(), &["inner.n=lots".into()]).unwrap_err().to_string();
        assert!(e.contains("--set"), "{e}");
        assert!(apply(&sample(), &["inner=3".into()]).unwrap_err().to_string().contains("section"));
        assert!(apply(&sample(), &["nothing".into()]).unwrap_err().to_string().contains("key.path=value"));
    }
}
