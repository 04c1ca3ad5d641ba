//! The reference of every metrics.jsonl key, docs/metrics.md, made from the one
//! place the keys are documented: the doc comments on the fields of
//! [`crate::run_dir::GenerationMetrics`] and the methods' metrics structs, as the
//! summary schema ([`crate::run_dir::summary_schema`]) carries them. Each reads
//! `<scope>, <unit>: <meaning>`, scope one of [`SCOPES`]; a test checks every key
//! against that and docs/metrics.md against what this module makes of them.

use std::collections::BTreeSet;

use crate::config::Algo;
use crate::run_dir::{summary_keys, summary_schema, MEASURED_KEYS, METRICS_FILE, SCOPES};

/// The reference's place in the repository.
pub const DOC_PATH: &str = "docs/metrics.md";
/// Set, the test writes docs/metrics.md afresh instead of checking it.
pub const WRITE_VAR: &str = "NSRL_WRITE_METRICS_DOC";
/// The command that does.
pub const REGENERATE: &str = "NSRL_WRITE_METRICS_DOC=1 cargo test --release -p nsrl-shared --lib metrics_doc";
/// Marks a measured key in the tables.
const MEASURED_MARK: &str = "⏱";

/// One key's reference entry, read from its doc comment.
#[derive(Clone, Debug, PartialEq)]
pub struct KeyDoc {
    pub key: String,
    pub scope: &'static str,
    pub unit: String,
    pub meaning: String,
}

impl KeyDoc {
    /// Reads `<scope>, <unit>: <meaning>` (the doc's lines joined by spaces).
    pub fn parse(key: &str, description: &str) -> Result<KeyDoc, String> {
        let text = description.split_whitespace().collect::<Vec<_>>().join(" ");
        let scopes = || SCOPES.map(|(s, _)| s).join(", ");
        let (scope, rest) = SCOPES
            .iter()
            .find_map(|&(scope, _)| text.strip_prefix(scope).and_then(|r| r.strip_prefix(", ")).map(|rest| (scope, rest)))
            .ok_or_else(|| format!("the doc of {key} does not start with a scope ({}) and a comma: {text:?}", scopes()))?;
        let (unit, meaning) = rest.split_once(": ").ok_or_else(|| format!("the doc of {key} has no `unit: meaning` after its scope: {text:?}"))?;
        if unit.trim().is_empty() || meaning.trim().is_empty() {
            return Err(format!("the doc of {key} lacks a unit or a meaning: {text:?}"));
        }
        Ok(KeyDoc { key: key.to_string(), scope, unit: unit.to_string(), meaning: meaning.to_string() })
    }
}

/// Every key of `algo`'s lines with its reference entry, in the schema's order.
pub fn key_docs(algo: Algo) -> Result<Vec<KeyDoc>, String> {
    let schema = summary_schema(algo);
    let properties = schema["properties"].as_object().ok_or_else(|| format!("the {algo} schema has no properties"))?;
    properties.iter().map(|(key, p)| KeyDoc::parse(key, p["description"].as_str().unwrap_or_default())).collect()
}

/// docs/metrics.md: the keys every method writes, then each method's own.
pub fn markdown() -> Result<String, String> {
    let common: BTreeSet<String> = Algo::ALL.iter().map(|&a| summary_keys(a).into_iter().collect::<BTreeSet<_>>()).reduce(|a, b| &a & &b).unwrap_or_default();
    let mut md = format!(
        "# {METRICS_FILE} keys\n\n\
         <!-- Made by shared::metrics_doc from the doc comments in shared/src/run_dir.rs; do not edit. Regenerate: {REGENERATE} -->\n\n\
         Each line of `RUN_DIR/{METRICS_FILE}` is one generation: one flat JSON object, the keys every method writes, then the \
         method's own. A recording's generation summaries (`/nsrl/generations`) are the same lines, and their JSON Schema \
         carries these descriptions.\n\n\
         Scope of a value:\n\n"
    );
    for (scope, means) in SCOPES {
        md += &format!("- **{scope}**: {means}.\n");
    }
    md += &format!(
        "\n{MEASURED_MARK}: a measured time, or a ratio of times: two runs of one seed differ in these (`shared::run_dir::MEASURED_KEYS`). \
         null: the value does not exist that generation (the meaning says when).\n"
    );
    md += "\n## Every method\n\n";
    md += &table(key_docs(Algo::NsGa)?.iter().filter(|d| common.contains(&d.key)));
    for algo in Algo::ALL {
        md += &format!("\n## {}\n\n", algo.label());
        let docs = key_docs(algo)?;
        let own: Vec<&KeyDoc> = docs.iter().filter(|d| !common.contains(&d.key)).collect();
        if own.is_empty() {
            md += "No keys of its own.\n";
        } else {
            md += &table(own);
        }
    }
    Ok(md)
}

fn table<'a>(docs: impl IntoIterator<Item = &'a KeyDoc>) -> String {
    let mut t = String::from("| key | scope | unit | meaning |\n|---|---|---|---|\n");
    for d in docs {
        let mark = if MEASURED_KEYS.contains(&d.key.as_str()) { format!(" {MEASURED_MARK}") } else { String::new() };
        t += &format!("| `{}`{mark} | {} | {} | {} |\n", d.key, d.scope, cell(&d.unit), cell(&d.meaning));
    }
    t
}

fn cell(text: &str) -> String {
    text.replace('|', "\\|")
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::path::PathBuf;

    #[test]
    fn every_key_of_every_method_states_its_scope_and_unit() {
        for algo in Algo::ALL {
            let docs = key_docs(algo).unwrap_or_else(|e| panic!("{algo}: {e}"));
            assert_eq!(docs.len(), summary_keys(algo).len(), "{algo}");
        }
    }

    #[test]
    fn a_doc_without_scope_or_unit_is_refused() {
        assert_eq!(
            KeyDoc::parse("x", "Per generation, seconds: a\n time."),
            Ok(KeyDoc { key: "x".into(), scope: "Per generation", unit: "seconds".into(), meaning: "a time.".into() })
        );
        assert!(KeyDoc::parse("x", "Seconds: a time.").unwrap_err().contains("scope"));
        assert!(KeyDoc::parse("x", "Cumulative, a count").unwrap_err().contains("unit: meaning"));
        assert!(KeyDoc::parse("x", "At the end,  : nothing").unwrap_err().contains("lacks a unit"));
        assert!(KeyDoc::parse("x", "").is_err());
    }

    /// docs/metrics.md is what the code documents, or this says how to make it so.
    #[test]
    fn metrics_doc_equals_the_code_s() {
        let path = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..").join(DOC_PATH);
        let made = markdown().unwrap();
        if std::env::var_os(WRITE_VAR).is_some() {
            std::fs::write(&path, &made).unwrap();
        }
        let on_disk = std::fs::read_to_string(&path).unwrap_or_default();
        assert!(on_disk == made, "{DOC_PATH} differs from the metrics' doc comments in shared/src/run_dir.rs: regenerate it with `{REGENERATE}`");
        for algo in Algo::ALL {
            for key in summary_keys(algo) {
                assert!(made.contains(&format!("| `{key}`")), "{key} of {algo} is not in {DOC_PATH}");
            }
        }
    }
}
