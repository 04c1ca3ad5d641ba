//! `results RUN_DIR|FOLDER ... [--out DIR]`: the paper's Table 1, Fig. 5 and Figs. 6-8
//! from finished (or stopped) runs. Prints the table and the figures' sections
//! (Markdown), and writes into DIR results.md (the same), results.json (every run,
//! every group with its median run, every figure and what each archive row shows)
//! and, per env, episodes_to_goal_<env>.png (Fig. 5: a box over the runs of each
//! method and preset that reached the goal, each run as a dot, the paper's mean as a
//! cross) and archive_<env>.png (Figs. 6-8: a row per method and preset, its median
//! run's archive over the maze after 20/40/60/80/100% of that run's generations).
//!
//! With `--corridor-at 2500,5000` it prints instead how far along the corridor each
//! run had got by those episodes (Ant-Maze; recorder::corridor) and writes nothing.
//!
//! The median run of a group (docs/reference.md#median-run): its runs ranked, those
//! that reached the goal by episodes to it, then those that did not by best goal
//! distance (worse than any that reached), ties by seed; the middle one, the lower of
//! the two middle ones for an even count. Its generations are counted up to the goal
//! or to where it stopped (its limit, or as far as a run still going has gone).
//!
//! Exit codes: 2 for bad input (flags, a path that is not a run directory nor holds
//! any, a run's config.toml or metrics.jsonl missing or malformed, a median run's
//! archive.csv missing or malformed), 1 for a failure while writing the outputs. A
//! metrics.jsonl whose last line is torn (a run killed while writing it) is read
//! without that line, with a warning; a last archive.csv row without its newline (a
//! generation in progress) is left out.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Parser;
use recorder::figures::{draw_archive_grid, draw_episodes_to_goal};
use recorder::results::{archive_rows, episode_boxes, figure_sections, find_runs, group, markdown, EnvFigures, Group, RunOutcome};
use shared::run_dir::METRICS_FILE;
use serde::Serialize;
use shared::env::EnvName;
use shared::run_dir::{archive_figure, episodes_to_goal_figure, RESULTS_JSON_FILE, RESULTS_MARKDOWN_FILE};

#[derive(Parser, Debug)]
#[command(name = "results", version, about = "Table 1, Fig. 5 and Figs. 6-8 of the paper from run directories")]
struct Cli {
    /// Run directories, or folders whose subfolders are run directories (e.g. runs/).
    #[arg(required = true)]
    runs: Vec<PathBuf>,
    /// Where results.md, results.json and the figures go.
    #[arg(long, value_name = "DIR", default_value = "results")]
    out: PathBuf,
    /// Instead: print how far along the corridor (Ant-Maze; the goal is 48) each run
    /// had got by these episode budgets, e.g. 2500,5000, and write nothing.
    #[arg(long, value_name = "EPISODES,...", value_delimiter = ',', value_parser = shared::cli::count)]
    corridor_at: Vec<usize>,
}

#[derive(Serialize)]
struct ResultsJson<'a> {
    groups: Vec<&'a Group>,
    runs: &'a [RunOutcome],
    figures: Vec<String>,
    envs: Vec<EnvFigures>,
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
        tracing::warn!("results: {}: line {line}, the last, is torn (the run stopped while writing it): left out", run.dir.join(METRICS_FILE).display());
    }
    if !cli.corridor_at.is_empty() {
        let budgets: Vec<u64> = cli.corridor_at.iter().map(|&b| b as u64).collect();
        print!("{}", recorder::corridor::table(&runs, &budgets)?);
        return Ok(());
    }
    let groups = group(&runs);
    // Every input is read before anything is written: bad input leaves no output.
    let mut per_env = Vec::new();
    for env in EnvName::ALL {
        let boxes = episode_boxes(&groups, env);
        if !boxes.is_empty() {
            per_env.push((env, boxes, archive_rows(&groups, env)?));
        }
    }
    std::fs::create_dir_all(&cli.out).with_context(|| format!("cannot create {}", cli.out.display()))?;
    let mut figures = Vec::new();
    let mut envs = Vec::new();
    for (env, boxes, rows) in per_env {
        let episodes_file = cli.out.join(episodes_to_goal_figure(env));
        let n = boxes.iter().map(|b| b.reached.len() + b.not_reached.len()).sum::<usize>();
        draw_episodes_to_goal(&episodes_file, &boxes, &format!("{env}: {n} run(s), episodes until an episode first reached the goal"))?;
        let archive_file = cli.out.join(archive_figure(env));
        let (drawn, archive_rows): (Vec<_>, Vec<_>) = rows.into_iter().unzip();
        draw_archive_grid(&archive_file, &drawn, &format!("{env}: the median run of each method and preset; BCs are final torso x, y"))?;
        figures.extend([&episodes_file, &archive_file].map(|f| f.display().to_string()));
        envs.push(EnvFigures { env, episodes_to_goal: episodes_file, archive: archive_file, archive_rows });
    }
    let text = markdown(&groups) + &figure_sections(&envs);
    print!("{text}");
    let md = cli.out.join(RESULTS_MARKDOWN_FILE);
    std::fs::write(&md, &text).with_context(|| format!("cannot write {}", md.display()))?;
    let json = ResultsJson { groups: groups.iter().map(|(g, _)| g).collect(), runs: &runs, figures: figures.clone(), envs };
    let file = cli.out.join(RESULTS_JSON_FILE);
    std::fs::write(&file, serde_json::to_string_pretty(&json)? + "\n").with_context(|| format!("cannot write {}", file.display()))?;
    for f in figures.iter().chain([&md.display().to_string(), &file.display().to_string()]) {
        tracing::info!("wrote {f}");
    }
    Ok(())
}
