//! archive.csv: a row per BC in the order it joined the archive, with the
//! generation, where the point came from and the novelty it scored. The evolver
//! appends it ([`ArchiveEntry::csv_row`]); resume, `results` and the tests read it
//! back ([`read_archive`]).

use std::path::Path;

use anyhow::Context;
use serde::de::IntoDeserializer;
use serde::{Deserialize, Serialize};

use super::{ARCHIVE_FILE, ARCHIVE_HEADER};
use crate::cli::{bad_input, OrBadInput};

/// A behaviour characteristic: the torso's final (x, y).
pub type Bc = [f64; 2];

/// Where an archive point came from (archive.csv's `origin` column).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Origin {
    /// Generation 0's random policies.
    Initial,
    /// A tournament winner's child (mutated or, under alpha < 1, a plain copy).
    GaChild,
    /// One of the E most novel, carried over unchanged and evaluated again.
    Elite,
    /// A policy after NS-RL's DDPG improvement step.
    RlImproved,
    /// NS-ES: a meta-population member after its ES step.
    EsUpdate,
    /// NS-ES: one of the mirrored perturbations of the parent.
    EsPerturbation,
}

impl Origin {
    /// The name archive.csv holds (serde's kebab-case name).
    pub fn as_str(self) -> &'static str {
        match self {
            Origin::Initial => "initial",
            Origin::GaChild => "ga-child",
            Origin::Elite => "elite",
            Origin::RlImproved => "rl-improved",
            Origin::EsUpdate => "es-update",
            Origin::EsPerturbation => "es-perturbation",
        }
    }
}

/// An archive point.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ArchiveEntry {
    pub bc: Bc,
    pub generation: u32,
    pub origin: Origin,
}

impl ArchiveEntry {
    /// The point's archive.csv row (no newline), with the novelty it scored.
    pub fn csv_row(&self, novelty: f64) -> String {
        format!("{},{},{},{},{}", self.bc[0], self.bc[1], self.generation, self.origin.as_str(), novelty)
    }
}

/// archive.csv as the evolver wrote it: each row's BC, generation and origin (its
/// novelty is checked to be a number and left out). A last row without its newline
/// was being written (a generation in progress) and is left out. What else is wrong
/// with the file is bad input, naming it and the line.
pub fn read_archive(dir: &Path) -> anyhow::Result<Vec<ArchiveEntry>> {
    let path = dir.join(ARCHIVE_FILE);
    let bad = |line: usize, why: String| bad_input(format!("{} line {line}: {why}", path.display()));
    let text = std::fs::read_to_string(&path).with_context(|| format!("cannot read {}", path.display())).or_bad_input()?;
    let mut lines: Vec<&str> = text.split_inclusive('\n').collect();
    if lines.last().is_some_and(|l| !l.ends_with('\n')) {
        lines.pop();
    }
    let mut rows = lines.into_iter().map(|l| l.trim_end_matches(['\n', '\r']));
    match rows.next() {
        Some(ARCHIVE_HEADER) => {}
        Some(other) => return Err(bad(1, format!("not archive.csv's header {ARCHIVE_HEADER:?} but {other:?}"))),
        None => return Err(bad_input(format!("{} is empty: not even its header {ARCHIVE_HEADER:?}", path.display()))),
    }
    let columns = ARCHIVE_HEADER.split(',').count();
    rows.enumerate()
        .map(|(i, row)| {
            let line = i + 2;
            let f: Vec<&str> = row.split(',').collect();
            if f.len() != columns {
                return Err(bad(line, format!("{} columns, not {columns} ({ARCHIVE_HEADER})", f.len())));
            }
            let number = |s: &str| s.parse::<f64>().ok().filter(|v| v.is_finite()).ok_or_else(|| bad(line, format!("{s:?} is not a finite number")));
            let generation = f[2].parse::<u32>().map_err(|e| bad(line, format!("generation {:?}: {e}", f[2])))?;
            let origin = Origin::deserialize(f[3].into_deserializer()).map_err(|e: serde::de::value::Error| bad(line, format!("origin: {e}")))?;
            number(f[4])?;
            Ok(ArchiveEntry { bc: [number(f[0])?, number(f[1])?], generation, origin })
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cli::is_bad_input;

    const ORIGINS: [Origin; 6] = [Origin::Initial, Origin::GaChild, Origin::Elite, Origin::RlImproved, Origin::EsUpdate, Origin::EsPerturbation];

    #[test]
    fn origin_names_are_serdes() {
        for origin in ORIGINS {
            assert_eq!(serde_json::to_value(origin).unwrap(), serde_json::json!(origin.as_str()));
        }
    }

    #[test]
    fn the_archive_reads_back_as_written_less_a_row_in_progress() {
        let dir = tempfile::tempdir().unwrap();
        let written: Vec<ArchiveEntry> =
            ORIGINS.iter().enumerate().map(|(i, &origin)| ArchiveEntry { bc: [i as f64 * 0.1, -1.0 / 3.0], generation: i as u32 / 2, origin }).collect();
        let rows: String = written.iter().map(|e| e.csv_row(0.5) + "\n").collect();
        let path = dir.path().join(ARCHIVE_FILE);
        std::fs::write(&path, format!("{ARCHIVE_HEADER}\n{rows}")).unwrap();
        assert_eq!(read_archive(dir.path()).unwrap(), written);
        // A row being written when it was read: left out.
        std::fs::write(&path, format!("{ARCHIVE_HEADER}\n{rows}1.5,2.5,3,ga-ch")).unwrap();
        assert_eq!(read_archive(dir.path()).unwrap(), written);

        let refused = |text: &str, says: &str| {
            std::fs::write(&path, text).unwrap();
            let err = read_archive(dir.path()).unwrap_err();
            assert!(is_bad_input(&err) && format!("{err:#}").contains(says), "{text:?}: {err:#}");
        };
        refused("", "empty");
        refused("x,y\n", "line 1");
        refused(&format!("{ARCHIVE_HEADER}\n1,2,0,initial,0\n1,2,0,mutant,0\n3,4,1,elite,1\n"), "line 3: origin");
        refused(&format!("{ARCHIVE_HEADER}\n1,2,-1,initial,0\n"), "line 2: generation");
        refused(&format!("{ARCHIVE_HEADER}\n1,NaN,0,initial,0\n"), "line 2");
        refused(&format!("{ARCHIVE_HEADER}\n1,2,0,initial\n"), "4 columns");
        std::fs::remove_file(&path).unwrap();
        assert!(is_bad_input(&read_archive(dir.path()).unwrap_err()));
    }
}
