//! Runs a grid's cells, `--parallel` at a time, each as a `launch/run.sh` child (a
//! new run, or `--resume` of a stopped one) with its output in the cell's
//! `logs/run.sh.log`. A progress line goes to stderr as each cell starts and ends,
//! with the cells finished so far and an ETA from the episodes per second measured
//! in this command. A stop signal is passed on to every running run.sh (each
//! checkpoints and ends, exit 130) and no cell starts after it.

use std::collections::{BTreeMap, VecDeque};
use std::fs::OpenOptions;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::time::{Duration, Instant};

use anyhow::Context;
use shared::config::{Algo, Preset, RunConfig};
use shared::run_dir::{LAUNCH_LOG_FILE, LOGS_DIR};

use super::cell::{self, CellState, Claim};
use super::{stop, Cell};

/// How often the runner looks at its children and at stop requests.
const POLL: Duration = Duration::from_millis(100);
/// Exit code of a run (and of the grid) stopped by a signal, as run.sh's.
pub const EXIT_STOPPED: u8 = 130;

/// How the cells are run.
#[derive(Clone, Debug)]
pub struct Settings {
    pub parallel: usize,
    /// Sims per cell.
    pub sims: usize,
    pub record: bool,
    /// launch/run.sh.
    pub run_sh: PathBuf,
}

/// A cell of this command, with its run directory, the config it must have and its state.
#[derive(Clone, Debug)]
pub struct Planned {
    pub cell: Cell,
    pub dir: PathBuf,
    /// The `--set` assignments that make it, given to run.sh for a new run.
    pub overrides: Vec<String>,
    pub config: RunConfig,
    pub state: CellState,
}

/// How the grid's run ended.
#[derive(Clone, Debug, PartialEq)]
pub enum Ending {
    /// Every cell of this command that no one else runs has finished.
    Done,
    /// A stop signal came; the cells it stopped are resumable.
    Stopped(i32),
    /// These cells failed (their run.sh ended with an error); the others went on.
    Failed(Vec<String>),
}

/// A log line of the grid (a terminal that has gone, SIGHUP, drops it: it must not
/// end the grid before its cells have stopped).
pub fn say(line: &str) {
    tracing::info!("experiment: {line}");
}

fn signal_name(signal: i32) -> &'static str {
    match signal {
        libc::SIGINT => "SIGINT",
        libc::SIGTERM => "SIGTERM",
        libc::SIGHUP => "SIGHUP",
        _ => "a signal",
    }
}

/// A few seconds, minutes or hours, for a person.
pub fn human(seconds: f64) -> String {
    let s = seconds.max(0.0).round() as u64;
    match s {
        0..60 => format!("{s}s"),
        60..3600 => format!("{}m{:02}s", s / 60, s % 60),
        _ => format!("{}h{:02}m", s / 3600, s % 3600 / 60),
    }
}

/// A cell this command runs now.
struct Active {
    index: usize,
    child: Child,
    /// Held until the cell's state after the run is read.
    claim: Claim,
    started: Instant,
    /// Episodes the run had when it started (a resumed run goes on counting).
    episodes_before: u64,
}

/// Generations run and episodes of a cell as far as is known.
fn measured(p: &Planned, active: bool) -> (u32, u64) {
    let latest = if active { cell::latest_metrics(&p.dir) } else { None };
    latest.or_else(|| p.state.progress().map(|p| (p.generation, p.episodes))).unwrap_or((0, 0))
}

struct Runner<'a> {
    cells: Vec<Planned>,
    settings: &'a Settings,
    active: Vec<Active>,
    started: Instant,
    /// Episodes run by this command in cells that have ended.
    episodes_run: u64,
    /// Cells that failed.
    failed: Vec<String>,
}

impl Runner<'_> {
    fn finished(&self) -> usize {
        self.cells.iter().filter(|p| p.state.finished()).count()
    }

    fn count(&self) -> String {
        format!("[{}/{} finished]", self.finished(), self.cells.len())
    }

    /// Episodes per second of this command so far, and the ETA of the cells left to
    /// it if each runs its last generation (one that reaches the goal ends sooner).
    fn eta(&self) -> String {
        let is_active = |i: usize| self.active.iter().any(|a| a.index == i);
        let now: Vec<(u32, u64)> = self.cells.iter().enumerate().map(|(i, p)| measured(p, is_active(i))).collect();
        let running_episodes: u64 = self.active.iter().map(|a| now[a.index].1.saturating_sub(a.episodes_before)).sum();
        let rate = (self.episodes_run + running_episodes) as f64 / self.started.elapsed().as_secs_f64();
        // Episodes per generation by method and preset, measured on every cell that ran some.
        let mut per: BTreeMap<(Algo, &str), (u64, u64)> = BTreeMap::new();
        for (p, &(generations, episodes)) in self.cells.iter().zip(&now) {
            let e = per.entry((p.cell.algo, p.cell.preset.name())).or_default();
            e.0 += episodes;
            e.1 += u64::from(generations);
        }
        let overall = per.values().fold((0, 0), |a, b| (a.0 + b.0, a.1 + b.1));
        let per_generation = |algo: Algo, preset: Preset| {
            let (e, g) = per.get(&(algo, preset.name())).copied().filter(|&(_, g)| g > 0).unwrap_or(overall);
            (g > 0).then(|| e as f64 / g as f64)
        };
        let mut left = 0.0;
        for (i, (p, &(generations, _))) in self.cells.iter().zip(&now).enumerate() {
            let mine = is_active(i) || matches!(p.state, CellState::ToDo | CellState::Initialised | CellState::Stopped(_));
            if !mine || p.state.finished() {
                continue;
            }
            let Some(per_gen) = per_generation(p.cell.algo, p.cell.preset) else { return "ETA once a generation has run".into() };
            left += f64::from(p.config.run.generations.saturating_sub(generations)) * per_gen;
        }
        if left == 0.0 {
            return "no cell left to run".into();
        }
        if rate <= 0.0 || !rate.is_finite() {
            return "ETA once a generation has run".into();
        }
        format!("ETA {} at {rate:.1} episodes/s so far (every cell to its last generation)", human(left / rate))
    }

    /// Starts the next cell of `queue` that no one else has, if any; one that cannot
    /// be started is failed, and the next is tried.
    fn start_next(&mut self, queue: &mut VecDeque<usize>) {
        while let Some(index) = queue.pop_front() {
            match self.start(index) {
                Ok(true) => return,
                Ok(false) => {}
                Err(e) => {
                    let name = self.cells[index].cell.name();
                    say(&format!("{} FAILED {name}: cannot start it: {e:#}", self.count()));
                    self.failed.push(name);
                }
            }
        }
    }

    /// Starts cell `index`, or says why it is skipped (false).
    fn start(&mut self, index: usize) -> anyhow::Result<bool> {
        let (c, dir) = (self.cells[index].cell, self.cells[index].dir.clone());
        let name = c.name();
        let claim = match cell::claim(&dir)? {
            Ok(claim) => claim,
            Err(by) => {
                self.cells[index].state = CellState::Running(by);
                say(&format!("{} skip {name}: {}", self.count(), self.cells[index].state.describe()));
                return Ok(false);
            }
        };
        // Read again, now that it is ours: another experiment may have run it meanwhile.
        let state = cell::read(&dir, &self.cells[index].config);
        if state.finished() {
            self.cells[index].state = state;
            say(&format!("{} skip {name}: {} (by another experiment)", self.count(), self.cells[index].state.describe()));
            return Ok(false);
        }
        let mut command = Command::new(&self.settings.run_sh);
        let how = match &state {
            CellState::ToDo | CellState::Initialised => {
                if state == CellState::Initialised {
                    claim.forget_unstarted(&dir)?;
                }
                command.arg(c.env.as_str()).args(["--algo", c.algo.as_str(), "--preset", c.preset.name()]);
                command.args(["--seed", &c.seed.to_string(), "--generations", &self.cells[index].config.run.generations.to_string()]);
                command.arg("--run-dir").arg(&dir);
                for o in &self.cells[index].overrides {
                    command.args(["--set", o]);
                }
                "new".to_string()
            }
            CellState::Stopped(progress) => {
                // The grid's budget, which may be larger than the one the cell ran with.
                command.arg("--resume").arg(&dir).args(["--generations", &self.cells[index].config.run.generations.to_string()]);
                format!("resumed at generation {}", progress.generation)
            }
            other => anyhow::bail!("it is {}", other.describe()),
        };
        command.args(["--sims", &self.settings.sims.to_string()]);
        if !self.settings.record {
            command.arg("--no-record");
        }
        let logs = dir.join(LOGS_DIR);
        std::fs::create_dir_all(&logs).with_context(|| format!("cannot create {}", logs.display()))?;
        let log_path = logs.join(LAUNCH_LOG_FILE);
        let log = OpenOptions::new().create(true).append(true).open(&log_path).with_context(|| format!("cannot open {}", log_path.display()))?;
        // Setup ran once for the grid (launch/experiment.sh).
        command.env("NSRL_SKIP_SETUP", "1").stdin(Stdio::null()).stdout(log.try_clone()?).stderr(log);
        let child = command.spawn().with_context(|| format!("cannot start {}", self.settings.run_sh.display()))?;
        let episodes_before = state.progress().map_or(0, |p| p.episodes);
        self.cells[index].state = state;
        let sims = self.settings.sims;
        say(&format!("{} start {name} ({how}, {sims} sim{}; log {})", self.count(), if sims == 1 { "" } else { "s" }, log_path.display()));
        self.active.push(Active { index, child, claim, started: Instant::now(), episodes_before });
        Ok(true)
    }

    /// The cell of `self.active[slot]` has ended with `status`.
    fn ended(&mut self, slot: usize, status: ExitStatus, stopping: bool) {
        let a = self.active.swap_remove(slot);
        let p = &mut self.cells[a.index];
        p.state = cell::read(&p.dir, &p.config);
        drop(a.claim);
        let (name, state, finished) = (p.cell.name(), p.state.describe(), p.state.finished());
        let log = p.dir.join(LOGS_DIR).join(LAUNCH_LOG_FILE);
        let ran = p.state.progress().map_or(0, |p| p.episodes).saturating_sub(a.episodes_before);
        self.episodes_run += ran;
        let took = human(a.started.elapsed().as_secs_f64());
        if finished {
            say(&format!("{} end {name}: {state}, {ran} episodes in {took}; {}", self.count(), self.eta()));
        } else if stopping {
            say(&format!("{} stopped {name}: {state}", self.count()));
        } else {
            say(&format!("{} FAILED {name}: run.sh ended with {status} and the cell is {state}; see {}", self.count(), log.display()));
            self.failed.push(name);
        }
    }
}

/// Runs every cell of `cells` that is not finished and not run by someone else.
pub fn run(cells: Vec<Planned>, settings: &Settings) -> anyhow::Result<Ending> {
    let mut grid = Runner { cells, settings, active: Vec::new(), started: Instant::now(), episodes_run: 0, failed: Vec::new() };
    let mut queue: VecDeque<usize> = grid.cells.iter().enumerate().filter(|(_, p)| !p.state.finished() && !matches!(p.state, CellState::Running(_))).map(|(i, _)| i).collect();
    let elsewhere = grid.cells.iter().filter(|p| matches!(p.state, CellState::Running(_))).count();
    if queue.is_empty() {
        let also = if elsewhere > 0 { format!("; {elsewhere} running elsewhere") } else { String::new() };
        say(&format!("nothing to run: {} of {} cells finished{also}", grid.finished(), grid.cells.len()));
        return Ok(Ending::Done);
    }
    say(&format!("{} cells, {} finished, {} to run, {elsewhere} running elsewhere; {} at once", grid.cells.len(), grid.finished(), queue.len(), settings.parallel));
    stop::install();
    let mut stop_sent = None;
    loop {
        if let Some(signal) = stop::requested().filter(|_| stop_sent.is_none()) {
            stop_sent = Some(signal);
            say(&format!("{}: stopping {} running cell(s); each checkpoints and ends, and no other cell starts", signal_name(signal), grid.active.len()));
            for a in &grid.active {
                if let Err(e) = stop::send(a.child.id(), signal) {
                    say(&format!("cannot pass {} on to run.sh pid {}: {e}", signal_name(signal), a.child.id()));
                }
            }
        }
        while stop_sent.is_none() && grid.active.len() < settings.parallel && !queue.is_empty() {
            grid.start_next(&mut queue);
        }
        if grid.active.is_empty() {
            break;
        }
        std::thread::sleep(POLL);
        let mut slot = 0;
        while slot < grid.active.len() {
            match grid.active[slot].child.try_wait().context("cannot wait for run.sh")? {
                Some(status) => grid.ended(slot, status, stop_sent.is_some()),
                None => slot += 1,
            }
        }
    }
    if let Some(signal) = stop_sent {
        say(&format!("stopped by {}: {} of {} cells finished; run the same command again to go on", signal_name(signal), grid.finished(), grid.cells.len()));
        return Ok(Ending::Stopped(signal));
    }
    let left = grid.cells.len() - grid.finished();
    say(&format!("{} of {} cells finished{}", grid.finished(), grid.cells.len(), if left > 0 { format!(", {left} not") } else { String::new() }));
    Ok(if grid.failed.is_empty() { Ending::Done } else { Ending::Failed(grid.failed) })
}

/// Writes OUT/results.md, OUT/results.json and the figures over `dirs` that have
/// run a generation (`results DIR... --out OUT`).
pub fn write_results(results_bin: &Path, dirs: &[PathBuf], out: &Path) -> anyhow::Result<()> {
    let ran: Vec<&PathBuf> = dirs.iter().filter(|d| cell::latest_metrics(d).is_some()).collect();
    if ran.is_empty() {
        say("no cell has run a generation yet: no results to write");
        return Ok(());
    }
    let status = Command::new(results_bin).args(&ran).arg("--out").arg(out).stdin(Stdio::null()).status().with_context(|| format!("cannot start {}", results_bin.display()))?;
    anyhow::ensure!(status.success(), "{} ended with {status}", results_bin.display());
    say(&format!("results of {} cell(s) in {}", ran.len(), out.display()));
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn durations_read_as_a_person_would_say_them() {
        assert_eq!([human(0.4), human(59.0), human(61.0), human(3599.0), human(3600.0), human(90_061.0)], ["0s", "59s", "1m01s", "59m59s", "1h00m", "25h01m"]);
    }
}
