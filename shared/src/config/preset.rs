//! The named presets: where the paper and its authors' code disagree (docs/reference.md#presets),
//! each source is one preset; `paper` is the default.

use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

/// Which source's reading of the algorithm a run follows.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// The paper's text (Algorithm 1 and §IV).
    #[default]
    Paper,
    /// The authors' published code (github shilx001/NoveltySearch_Improvement).
    AuthorsCode,
    /// Beyond the paper (docs/reference.md#nsrl-plus): the authors' code with switches
    /// meant to make NS-RL more sample-efficient. NS-RL (and NS-GA, its ablation) only.
    #[serde(rename = "nsrl+")]
    NsrlPlus,
}

impl Preset {
    pub const ALL: [Preset; 3] = [Preset::Paper, Preset::AuthorsCode, Preset::NsrlPlus];
    /// The presets that follow a source (the paper or its code) rather than improve on it.
    pub const FAITHFUL: [Preset; 2] = [Preset::Paper, Preset::AuthorsCode];

    pub fn name(self) -> &'static str {
        match self {
            Preset::Paper => "paper",
            Preset::AuthorsCode => "authors-code",
            Preset::NsrlPlus => "nsrl+",
        }
    }
}

impl fmt::Display for Preset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A preset name that is not one of [`Preset::ALL`].
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownPreset(pub String);

impl fmt::Display for UnknownPreset {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let valid: Vec<&str> = Preset::ALL.iter().map(|p| p.name()).collect();
        write!(f, "unknown preset {:?}; valid presets: {}", self.0, valid.join(", "))
    }
}

impl std::error::Error for UnknownPreset {}

impl FromStr for Preset {
    type Err = UnknownPreset;

    fn from_str(s: &str) -> Result<Preset, UnknownPreset> {
        Preset::ALL.into_iter().find(|p| p.name() == s).ok_or_else(|| UnknownPreset(s.to_string()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_print_and_list_choices() {
        for p in Preset::ALL {
            assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
        }
        assert_eq!(Preset::default(), Preset::Paper);
        let err = "authors".parse::<Preset>().unwrap_err().to_string();
        assert!(err.contains("\"authors\"") && err.contains("paper") && err.contains("authors-code"), "{err}");
        assert_eq!(serde_json::to_string(&Preset::AuthorsCode).unwrap(), "\"authors-code\"");
        assert_eq!(serde_json::to_string(&Preset::NsrlPlus).unwrap(), "\"nsrl+\"");
    }
}
