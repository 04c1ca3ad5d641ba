//! What every nsrl command line shares: bad input gets one line and exit code 2, a
//! runtime failure one line and exit code 1, so a script can tell them apart.

use std::fmt::Display;
use std::process::ExitCode;

/// Exit code for bad input: command line, config, input files.
pub const EXIT_BAD_INPUT: u8 = 2;
/// Exit code for a failure while running (a dead peer, a full disk, an I/O error).
pub const EXIT_RUNTIME: u8 = 1;

/// An error caused by what the user gave: a flag, a config value, an input file.
/// Anywhere in an error's chain it makes the process exit with [`EXIT_BAD_INPUT`].
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct BadInput(pub String);

/// A bad-input error with this message.
pub fn bad_input(message: impl Display) -> anyhow::Error {
    anyhow::Error::new(BadInput(message.to_string()))
}

/// Marks any error as bad input, keeping its whole message.
pub trait OrBadInput<T> {
    fn or_bad_input(self) -> anyhow::Result<T>;
}

impl<T, E: Into<anyhow::Error>> OrBadInput<T> for Result<T, E> {
    fn or_bad_input(self) -> anyhow::Result<T> {
        self.map_err(|e| {
            let e: anyhow::Error = e.into();
            if is_bad_input(&e) {
                e
            } else {
                bad_input(format!("{e:#}"))
            }
        })
    }
}

/// Whether the error (or any cause in its chain) is bad input.
pub fn is_bad_input(e: &anyhow::Error) -> bool {
    e.chain().any(|c| c.is::<BadInput>())
}

/// Parses the command line and starts the process's logging ([`crate::logging`]);
/// on bad input prints one line (clap's message with its
/// details folded in) and returns the exit code to leave with.
pub fn parse_args<C: clap::Parser>(program: &str) -> Result<C, ExitCode> {
    match C::try_parse() {
        Ok(cli) => match crate::logging::init() {
            Ok(()) => Ok(cli),
            Err(e) => Err(fail(&e)),
        },
        Err(e) if !e.use_stderr() => {
            // --help and --version.
            let _ = e.print();
            Err(ExitCode::SUCCESS)
        }
        Err(e) => {
            eprintln!("{} (see '{program} --help')", one_line(&e));
            Err(ExitCode::from(EXIT_BAD_INPUT))
        }
    }
}

/// clap's error up to its usage section, on one line.
pub fn one_line(e: &clap::Error) -> String {
    if e.kind() == clap::error::ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand {
        return "error: a subcommand is required".to_string();
    }
    let text = e.render().to_string();
    let parts: Vec<&str> = text
        .lines()
        .take_while(|l| !l.starts_with("Usage:") && !l.starts_with("For more information"))
        .map(str::trim)
        .filter(|l| !l.is_empty() && !l.starts_with("tip:"))
        .collect();
    if parts.is_empty() {
        "error: bad arguments".to_string()
    } else {
        parts.join(" ")
    }
}

/// Prints an error on one line and gives its exit code: 2 for bad input, 1 otherwise.
pub fn fail(e: &anyhow::Error) -> ExitCode {
    eprintln!("error: {e:#}");
    ExitCode::from(exit_code(e))
}

/// The exit code an error ends a process with.
pub fn exit_code(e: &anyhow::Error) -> u8 {
    if is_bad_input(e) {
        EXIT_BAD_INPUT
    } else {
        EXIT_RUNTIME
    }
}

/// clap value parser: a finite number above zero.
pub fn positive(s: &str) -> Result<f64, String> {
    match s.parse::<f64>() {
        Ok(v) if v > 0.0 && v.is_finite() => Ok(v),
        _ => Err(format!("expected a positive number, got {s:?}")),
    }
}

/// clap value parser: a whole number of at least 1.
pub fn count(s: &str) -> Result<usize, String> {
    at_least_one(s, usize::MAX)
}

/// clap value parser: a whole number of at least 1 that fits a u32 (generations,
/// counts that go on the wire as u32): 4294967296 is refused, not wrapped.
pub fn count_u32(s: &str) -> Result<u32, String> {
    at_least_one(s, u32::MAX)
}

fn at_least_one<T: std::str::FromStr + PartialOrd + From<u8> + Display>(s: &str, max: T) -> Result<T, String> {
    match s.parse::<T>() {
        Ok(v) if v >= T::from(1) => Ok(v),
        _ => Err(format!("expected a whole number from 1 to {max}, got {s:?}")),
    }
}

/// clap value parser for env names, whose error lists the valid choices.
pub fn env_name(s: &str) -> Result<crate::env::EnvName, String> {
    s.parse().map_err(|e: crate::env::UnknownEnv| e.to_string())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser, Debug)]
    struct Demo {
        #[arg(long)]
        a: u32,
        #[arg(long)]
        b: u32,
        #[arg(long, value_parser = env_name)]
        env: Option<crate::env::EnvName>,
    }

    #[test]
    fn errors_fold_to_one_line_with_their_details() {
        let e = Demo::try_parse_from(["demo"]).unwrap_err();
        let line = one_line(&e);
        assert!(!line.contains('\n') && line.contains("--a") && line.contains("--b"), "{line}");
        let e = Demo::try_parse_from(["demo", "--a", "x", "--b", "1"]).unwrap_err();
        let line = one_line(&e);
        assert!(line.contains("'x'") && line.contains("--a"), "{line}");
        let e = Demo::try_parse_from(["demo", "--a", "1", "--b", "1", "--env", "ant-swim"]).unwrap_err();
        assert!(one_line(&e).contains("valid choices: ant-maze, ant-push, ant-fall"));
    }

    #[test]
    fn bad_input_anywhere_in_the_chain_exits_2_and_the_rest_1() {
        use anyhow::Context;
        let runtime = anyhow::anyhow!("the evolver died");
        assert_eq!(exit_code(&runtime), EXIT_RUNTIME);
        let bad = Err::<(), _>(bad_input("ga.population = 0 is out of range")).context("config.toml").unwrap_err();
        assert_eq!(exit_code(&bad), EXIT_BAD_INPUT);
        assert_eq!(format!("{bad:#}"), "config.toml: ga.population = 0 is out of range");
        let io = std::fs::read("/nonexistent/policy.bin").or_bad_input().unwrap_err();
        assert_eq!(exit_code(&io), EXIT_BAD_INPUT);
        assert!(format!("{io:#}").contains("No such file"));
    }

    #[test]
    fn value_parsers() {
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("nan").is_err());
        assert_eq!(positive("2.5"), Ok(2.5));
        assert!(count("0").is_err() && count("x").is_err());
        assert_eq!(count("3"), Ok(3));
        assert_eq!(count_u32("4294967295"), Ok(u32::MAX));
        let err = count_u32("4294967296").unwrap_err();
        assert!(err.contains("1 to 4294967295") && err.contains("4294967296"), "{err}");
    }
}
