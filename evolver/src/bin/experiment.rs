//! `experiment --envs E,.. --algos A,.. --presets P,.. --seeds S,.. --out DIR ...`
//! (`launch/experiment.sh`): a grid of runs, each cell a run directory
//! DIR/runs/ENV-ALGO-PRESET-sSEED made, run and resumed by `launch/run.sh`; then the
//! grid's Table 1 and figures in DIR (the `results` binary). See
//! [`evolver::experiment`].
//!
//! Exit codes: 0 when every cell of the command has finished (or runs elsewhere), 2
//! for bad input, found before any cell starts (a name, a seed, a shard, a `--set`, a
//! cell made with other settings, one that cannot be read), 130 when a signal
//! stopped the grid (run the same command again to go on), 1 when a cell failed.

use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use evolver::experiment::cell::{self, CellState};
use evolver::experiment::runner::{self, say, Ending, Planned, Settings, EXIT_STOPPED};
use evolver::experiment::{ExperimentArgs, Grid, Shard, RUNS_DIR};
use shared::cli::bad_input;

fn main() -> ExitCode {
    let args = match shared::cli::parse_args::<ExperimentArgs>("launch/experiment.sh") {
        Ok(args) => args,
        Err(code) => return code,
    };
    match experiment(&args) {
        Ok(code) => code,
        Err(e) => shared::cli::fail(&e),
    }
}

/// A file beside this binary, or in the checkout it was built in.
fn beside_exe(relative: &[&str]) -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("cannot find this binary")?;
    let mut path = exe.parent().context("this binary has no folder")?.to_path_buf();
    for part in relative {
        path.push(part);
    }
    Ok(path)
}

fn experiment(args: &ExperimentArgs) -> anyhow::Result<ExitCode> {
    let grid = Grid::new(args)?;
    let shard = args.shard.unwrap_or(Shard::WHOLE);
    let runs = args.out.join(RUNS_DIR);
    let all = grid.cells();
    let mut planned = Vec::new();
    for c in all.iter().filter(|c| shard.takes(c.index)) {
        let config = grid.config(c)?;
        if let Some(n) = args.sims.filter(|&n| n > config.transport.max_sims) {
            return Err(bad_input(format!("--sims {n} is more than a run has room for: transport.max_sims = {}", config.transport.max_sims)));
        }
        let dir = runs.join(c.name());
        let state = cell::look(&dir, &config);
        planned.push(Planned { cell: *c, dir, overrides: grid.overrides_for(c.algo), config, state });
    }
    let refused: Vec<&Planned> = planned.iter().filter(|p| matches!(p.state, CellState::Refused(_))).collect();
    let of_shard = if shard == Shard::WHOLE { String::new() } else { format!(" (shard {shard} of a grid of {})", all.len()) };

    if args.dry_run {
        let mut out = std::io::stdout().lock();
        let _ = writeln!(out, "grid {}: {} cell(s){of_shard}, {} generations each", runs.display(), planned.len(), grid.generations);
        for p in &planned {
            let _ = writeln!(out, "  #{:<4} {:<32} {}", p.cell.index, p.cell.name(), p.state.describe());
        }
        let finished = planned.iter().filter(|p| p.state.finished()).count();
        let running = planned.iter().filter(|p| matches!(p.state, CellState::Running(_))).count();
        let _ = writeln!(out, "{finished} finished, {running} running, {} refused, {} to run", refused.len(), planned.len() - finished - running - refused.len());
    }
    if let Some(first) = refused.first() {
        let more = if refused.len() > 1 { format!(" (and {} more cell(s); see --dry-run)", refused.len() - 1) } else { String::new() };
        return Err(bad_input(format!("cell {}: {}{more}; nothing was started", first.cell.name(), first.state.describe())));
    }
    if args.dry_run {
        return Ok(ExitCode::SUCCESS);
    }

    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    // Like run.sh's own default, one that does not fit the run's room stops there.
    let room = planned.iter().map(|p| p.config.transport.max_sims).min().unwrap_or(1);
    let sims = args.sims.unwrap_or_else(|| (cores / args.parallel).clamp(1, room.max(1)));
    let run_sh = match &args.run_sh {
        Some(path) => path.clone(),
        None => beside_exe(&["..", "..", "launch", "run.sh"])?,
    };
    let settings = Settings { parallel: args.parallel, sims, record: !args.no_record, run_sh };
    say(&format!("grid {}{of_shard}", runs.display()));
    let ending = runner::run(planned, &settings)?;

    // The table covers every cell of the grid that has run, whichever shard ran it.
    let dirs: Vec<PathBuf> = all.iter().map(|c| runs.join(c.name())).collect();
    let results = runner::write_results(&beside_exe(&["results"])?, &dirs, &args.out);
    let code = match ending {
        Ending::Done => return results.map(|()| ExitCode::SUCCESS),
        Ending::Stopped(_) => ExitCode::from(EXIT_STOPPED),
        Ending::Failed(cells) => {
            say(&format!("{} cell(s) failed: {}", cells.len(), cells.join(", ")));
            ExitCode::from(shared::cli::EXIT_RUNTIME)
        }
    };
    if let Err(e) = results {
        say(&format!("could not write the results: {e:#}"));
    }
    Ok(code)
}
