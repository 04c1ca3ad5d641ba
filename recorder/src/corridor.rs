//! How far along its env's corridor each run had got by a few episode budgets
//! (`results --corridor-at 2500,5000 RUN...`): on Ant-Maze the distance to the goal
//! says little until the last leg of the U (a BC at the start and one at the second
//! corner are equally far from it), so the screens and ablations in README compare
//! the furthest any BC of archive.csv got along the corridor
//! ([`shared::env::EnvSpec::corridor_progress`], the goal 48) by each budget.

use std::fmt::Write;

use shared::cli::bad_input;
use shared::run_dir::read_archive;

use crate::results::RunOutcome;

/// Where a run stood at one episode budget.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum AtBudget {
    /// The furthest along the corridor of every BC of the generations done within it.
    Furthest(f64),
    /// The goal was reached within the budget.
    Goal,
    /// The run has not run that many episodes (yet).
    NotRun,
}

/// `run` at each of `budgets` (episodes), from its archive.csv: a generation counts
/// towards a budget when the run's episodes at its end are within it. Bad input when
/// the run's env has no corridor.
pub fn at_budgets(run: &RunOutcome, budgets: &[u64]) -> anyhow::Result<Vec<AtBudget>> {
    if run.spec.corridor.is_none() {
        return Err(bad_input(format!("{}: {} has no corridor to measure along (Ant-Maze has)", run.dir.display(), run.env)));
    }
    let archive = read_archive(&run.dir)?;
    let progress = |upto: u32| {
        archive
            .iter()
            .filter(|e| e.generation <= upto)
            .filter_map(|e| run.spec.corridor_progress(e.bc[0], e.bc[1]))
            .fold(f64::NEG_INFINITY, f64::max)
    };
    Ok(budgets
        .iter()
        .map(|&budget| {
            if run.reached && run.episodes <= budget {
                AtBudget::Goal
            } else if run.episodes < budget {
                AtBudget::NotRun
            } else {
                match run.episodes_by_generation.iter().rposition(|&episodes| episodes <= budget) {
                    Some(last) => AtBudget::Furthest(progress(last as u32)),
                    None => AtBudget::NotRun,
                }
            }
        })
        .collect())
}

/// A Markdown table: a row per run (its directory, seed, outcome, episodes) and a
/// column per budget, each cell the furthest point rounded to a whole unit, `goal`,
/// or `-`.
pub fn table(runs: &[RunOutcome], budgets: &[u64]) -> anyhow::Result<String> {
    let mut text = String::from("| run | seed | outcome | generations | episodes |");
    for b in budgets {
        let _ = write!(text, " at {b} episodes |");
    }
    text += "\n|---|---|---|---|---|";
    text += &"---|".repeat(budgets.len());
    text.push('\n');
    for run in runs {
        let _ = write!(text, "| {} | {} | {} | {} | {} |", run.dir.display(), run.seed, run.outcome(), run.generations, run.episodes);
        for at in at_budgets(run, budgets)? {
            match at {
                AtBudget::Furthest(v) => {
                    let _ = write!(text, " {v:.0} |");
                }
                AtBudget::Goal => text += " goal |",
                AtBudget::NotRun => text += " - |",
            }
        }
        text.push('\n');
    }
    Ok(text)
}
