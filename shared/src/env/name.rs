//! The environments' names: what the command line, config.toml and the recordings
//! say. Apart from their specs (the catalog), so the spec can name its env without
//! the two modules needing each other.

use std::fmt;
use std::str::FromStr;

/// The environments nsrl knows, by their command-line names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum EnvName {
    AntMaze,
    AntPush,
    AntFall,
}

impl EnvName {
    pub const ALL: [EnvName; 3] = [EnvName::AntMaze, EnvName::AntPush, EnvName::AntFall];

    pub fn as_str(self) -> &'static str {
        match self {
            EnvName::AntMaze => "ant-maze",
            EnvName::AntPush => "ant-push",
            EnvName::AntFall => "ant-fall",
        }
    }
}

impl fmt::Display for EnvName {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

#[derive(Debug, thiserror::Error)]
#[error("unknown env {0:?}; valid choices: ant-maze, ant-push, ant-fall")]
pub struct UnknownEnv(String);

impl FromStr for EnvName {
    type Err = UnknownEnv;
    fn from_str(s: &str) -> Result<EnvName, UnknownEnv> {
        EnvName::ALL.into_iter().find(|e| e.as_str() == s).ok_or_else(|| UnknownEnv(s.to_string()))
    }
}

impl serde::Serialize for EnvName {
    fn serialize<S: serde::Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(self.as_str())
    }
}

impl<'de> serde::Deserialize<'de> for EnvName {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> Result<EnvName, D::Error> {
        let s = String::deserialize(d)?;
        s.parse().map_err(serde::de::Error::custom)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_errors_list_choices() {
        for e in EnvName::ALL {
            assert_eq!(e.as_str().parse::<EnvName>().unwrap(), e);
        }
        let err = "ant-swim".parse::<EnvName>().unwrap_err().to_string();
        assert!(err.contains("ant-swim") && err.contains("ant-maze, ant-push, ant-fall"), "{err}");
    }
}
