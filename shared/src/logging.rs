//! Every nsrl process logs through `tracing`: one timestamped, levelled line per
//! event on stderr (UTC, RFC 3339), which launch/run.sh keeps in the run's logs/.
//! `NSRL_LOG` picks the level (error, warn, info, debug, trace; default info).
//!
//! Data a command is asked for (JSON lines, reports) goes to stdout with println!,
//! and the one line a failing command ends with (`error: ...`, see [`crate::cli`])
//! stays plain: scripts match both.

use std::str::FromStr;

use tracing_subscriber::filter::LevelFilter;

use crate::cli::bad_input;

/// The environment variable holding the log level.
pub const LOG_LEVEL_VAR: &str = "NSRL_LOG";
const DEFAULT_LEVEL: LevelFilter = LevelFilter::INFO;

/// The level `NSRL_LOG` asks for: unset or empty is the default; a bad name is bad input.
pub fn level_from(value: Option<&str>) -> anyhow::Result<LevelFilter> {
    match value.map(str::trim) {
        None | Some("") => Ok(DEFAULT_LEVEL),
        Some(name) => LevelFilter::from_str(name)
            .map_err(|_| bad_input(format!("{LOG_LEVEL_VAR}={name:?} is not a log level (error, warn, info, debug, trace, off)"))),
    }
}

/// Starts this process's logging at the level `NSRL_LOG` gives. A second call (a
/// test harness running several commands' code) keeps the first subscriber.
pub fn init() -> anyhow::Result<()> {
    let value = std::env::var(LOG_LEVEL_VAR).ok();
    let level = level_from(value.as_deref())?;
    // Writes to a closed stderr are dropped by the subscriber, never a panic (a run
    // whose terminal went away keeps going; see transport's SIGHUP handling).
    let _ = tracing_subscriber::fmt().with_max_level(level).with_ansi(false).with_target(false).with_writer(std::io::stderr).try_init();
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn levels_by_name_and_bad_names_refused() {
        assert_eq!(level_from(None).unwrap(), LevelFilter::INFO);
        assert_eq!(level_from(Some(" ")).unwrap(), LevelFilter::INFO);
        assert_eq!(level_from(Some("debug")).unwrap(), LevelFilter::DEBUG);
        assert_eq!(level_from(Some("WARN")).unwrap(), LevelFilter::WARN);
        let err = level_from(Some("loud")).unwrap_err();
        assert!(crate::cli::is_bad_input(&err) && err.to_string().contains("NSRL_LOG=\"loud\""), "{err}");
    }
}
