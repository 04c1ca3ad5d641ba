//! `results RUN_DIR|FOLDER ... [--out DIR]`: the paper's Table 1 and Fig. 5 from
//! finished (or stopped) runs. Prints the table (Markdown), and writes into DIR
//! results.md, results.json (every run and every group) and, per env,
//! episodes_to_goal_<env>.png (Fig. 5: a box over the runs of each method and
//! preset that reached the goal, each run as a dot, the paper's mean as a cross).
//!
//! Exit codes: 2 for bad input (flags, a path that is not a run directory nor holds
//! any, a run's config.toml or metrics.jsonl missing or malformed), 1 for a failure
//! while writing the outputs. A metrics.jsonl whose last line is torn (a run killed
//! while writing it) is read without that line, with a warning.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use evolver::figures::draw_episodes_to_goal;
use evolver::results::{episode_boxes, find_runs, group, markdown, Group, RunOutcome};
use evolver::run_dir::METRICS_FILE;
use serde::Serialize;
use shared::env::EnvName;

#[derive(Parser, Debug)]
#[command(name = "results", version, about = "Table 1 and Fig. 5 of the paper from run directories")]
struct Cli {
    /// Run directories, or folders whose subfolders are run directories (e.g. runs/).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where results.md, results.json and the figures go.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
}

#[derive(Serialize)]
struct ResultsJson<'a> {
    groups: Vec<&'a Group>,
    runs: &'a [RunOutcome],
    figures: Vec<String>,
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("results") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match results(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}

fn results(cli: &Cli) -> anyhow::Result<()> {
    let dirs = find_runs(&cli.runs)?;
    let runs = dirs.iter().map(|d| RunOutcome::read(d)).collect::<anyhow::Result<Vec<_>>>()?;
    for (run, line) in runs.iter().filter_map(|r| Some((r, r.torn_line?))) {
        eprintln!("results: {}: line {line}, the last, is torn (the run stopped while writing it): left out", run.dir.join(METRICS_FILE).display());
    }
    let groups = group(&runs);
    std::fs::create_dir_all(&cli.out).with_context(|| format!("cannot create {}", cli.out.display()))?;
    let mut figures = Vec::new();
    for env in EnvName::ALL {
        let boxes = episode_boxes(&groups, env);
        if boxes.is_empty() {
            continue;
        }
        let file = cli.out.join(format!("episodes_to_goal_{env}.png"));
        let n = boxes.iter().map(|b| b.reached.len() + b.not_reached.len()).sum::<usize>();
        draw_episodes_to_goal(&file, &boxes, &format!("{env}: {n} run(s), episodes until an episode first reached the goal"))?;
        figures.push(file.display().to_string());
    }
    let table = markdown(&groups);
    print!("{table}");
    let md = cli.out.join("results.md");
    std::fs::write(&md, &table).with_context(|| format!("cannot write {}", md.display()))?;
    let json = ResultsJson { groups: groups.iter().map(|(g, _)| g).collect(), runs: &runs, figures: figures.clone() };
    let file = cli.out.join("results.json");
    std::fs::write(&file, serde_json::to_string_pretty(&json)? + "\n").with_context(|| format!("cannot write {}", file.display()))?;
    for f in figures.iter().chain([&md.display().to_string(), &file.display().to_string()]) {
        eprintln!("wrote {f}");
    }
    Ok(())
}
