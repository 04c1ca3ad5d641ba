//! What every nsrl command line shares: bad input gets one line and exit code 2.

use std::process::ExitCode;

/// Exit code for bad input: command line, config, input files.
pub const EXIT_BAD_INPUT: u8 = 2;

/// Parses the command line; on bad input prints one line (clap's message with its
/// details folded in) and returns the exit code to leave with.
pub fn parse_args<C: clap::Parser>(program: &str) -> Result<C, ExitCode> {
    match C::try_parse() {
        Ok(cli) => Ok(cli),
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

/// Prints a run-time error on one line and gives exit code 2.
pub fn fail(e: &anyhow::Error) -> ExitCode {
    eprintln!("error: {e:#}");
    ExitCode::from(EXIT_BAD_INPUT)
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
    match s.parse::<usize>() {
        Ok(v) if v >= 1 => Ok(v),
        _ => Err(format!("expected a whole number of at least 1, got {s:?}")),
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
    fn value_parsers() {
        assert!(positive("0").is_err() && positive("-1").is_err() && positive("nan").is_err());
        assert_eq!(positive("2.5"), Ok(2.5));
        assert!(count("0").is_err() && count("x").is_err());
        assert_eq!(count("3"), Ok(3));
    }
}
