//! A grid cell's state, read from its run directory by the contract of
//! [`shared::run_dir`] (config.toml, checkpoint.json, metrics.jsonl, the two locks),
//! and the lock an experiment holds on a cell while it runs it.
//!
//! Two locks tell that a cell runs: [`EXPERIMENT_LOCK_FILE`], which the experiment
//! running the cell holds exclusively for as long as it does, and [`LOCK_FILE`], which
//! the run's evolver holds (a cell started by hand, or by an experiment that died and
//! left its run.sh going). Whoever only looks takes the experiment lock shared for an
//! instant, and looks at the evolver's lock only while it holds that: so it never
//! holds the evolver's lock when an experiment's evolver takes it (which would
//! refuse to start), and an experiment claiming a cell tells such a glance from a
//! claim by another experiment (see [`claim`]).

use std::fs::{File, OpenOptions, TryLockError};
use std::io::{Read, Seek, Write};
use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use serde_json::Value;
use shared::config::RunConfig;
use shared::run_dir::{AnyGenerationMetrics, Progress, CONFIG_FILE, EXPERIMENT_LOCK_FILE, ICEORYX_CONFIG_FILE, LOCK_FILE, METRICS_FILE};

use crate::checkpoint::LoadedCheckpoint;

/// Where a cell stands.
#[derive(Clone, Debug, PartialEq)]
pub enum CellState {
    /// No run yet (no config.toml).
    ToDo,
    /// `evolver init` made it, but its evolver never checkpointed (it was stopped
    /// while starting): nothing ran, it starts afresh.
    Initialised,
    /// An experiment or an evolver holds it; who (and their pid).
    Running(String),
    /// Stopped before its end: resumed from its checkpoint.
    Stopped(Progress),
    /// Ended at the goal.
    Reached(Progress),
    /// Ended after all its generations.
    BudgetSpent(Progress),
    /// Its run directory is not the grid's (another config) or cannot be read: the
    /// grid refuses to start until it is moved or repaired.
    Refused(String),
}

impl CellState {
    pub fn finished(&self) -> bool {
        matches!(self, CellState::Reached(_) | CellState::BudgetSpent(_))
    }

    /// Where the checkpoint says the run stands.
    pub fn progress(&self) -> Option<&Progress> {
        match self {
            CellState::Stopped(p) | CellState::Reached(p) | CellState::BudgetSpent(p) => Some(p),
            _ => None,
        }
    }

    /// One short phrase.
    pub fn describe(&self) -> String {
        match self {
            CellState::ToDo => "to do".into(),
            CellState::Initialised => "to do (initialised, never started)".into(),
            CellState::Running(by) => format!("running ({by})"),
            CellState::Stopped(p) => format!("stopped at generation {}", p.generation),
            // The checkpoint counts the generations run; the one that reached the goal is the last.
            CellState::Reached(p) => format!("reached the goal at generation {}", p.generation.saturating_sub(1)),
            CellState::BudgetSpent(p) => format!("budget spent ({} generations)", p.generation),
            CellState::Refused(why) => format!("refused: {why}"),
        }
    }
}

/// The cell's state, as anyone may look at it (`--dry-run`, an experiment's first look).
pub fn look(dir: &Path, expected: &RunConfig) -> CellState {
    match running(dir) {
        Ok(Some(by)) => CellState::Running(by),
        Ok(None) => read(dir, expected),
        Err(e) => CellState::Refused(format!("{e:#}")),
    }
}

/// Who runs the cell, if anyone.
fn running(dir: &Path) -> anyhow::Result<Option<String>> {
    // Held shared while we look at the evolver's lock: no experiment starts an evolver
    // on the cell meanwhile. (A cell no experiment ever took has no such file.)
    let _looking = match Glance::take(&dir.join(EXPERIMENT_LOCK_FILE))? {
        Some(Glance::Held(pid)) => return Ok(Some(format!("experiment {pid}"))),
        free => free,
    };
    Ok(Glance::take(&dir.join(LOCK_FILE))?.and_then(Glance::holder).map(|pid| format!("evolver {pid}")))
}

/// A lock file seen by someone who only looks.
enum Glance {
    /// Held exclusively by the process it names ("pid N").
    Held(String),
    /// No one held it; now this glance holds it shared, until dropped.
    Free { _shared: File },
}

impl Glance {
    /// Takes `path` shared for as long as the glance lives; None when there is no such file.
    fn take(path: &Path) -> anyhow::Result<Option<Glance>> {
        let mut file = match File::open(path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(None),
            Err(e) => return Err(e).with_context(|| format!("cannot open {}", path.display())),
        };
        match file.try_lock_shared() {
            Ok(()) => Ok(Some(Glance::Free { _shared: file })),
            Err(TryLockError::WouldBlock) => Ok(Some(Glance::Held(holder_pid(&mut file)))),
            Err(TryLockError::Error(e)) => Err(e).with_context(|| format!("cannot lock {}", path.display())),
        }
    }

    fn holder(self) -> Option<String> {
        match self {
            Glance::Held(pid) => Some(pid),
            Glance::Free { .. } => None,
        }
    }
}

/// The pid a lock's holder wrote into it.
fn holder_pid(file: &mut File) -> String {
    let mut text = String::new();
    let _ = file.read_to_string(&mut text);
    match text.trim() {
        "" => "(pid not written yet)".into(),
        pid => format!("pid {pid}"),
    }
}

/// The cell's state from its files alone (the caller knows no one runs it).
pub fn read(dir: &Path, expected: &RunConfig) -> CellState {
    read_files(dir, expected).unwrap_or_else(|e| CellState::Refused(format!("{e:#}")))
}

fn read_files(dir: &Path, expected: &RunConfig) -> anyhow::Result<CellState> {
    if !dir.join(CONFIG_FILE).exists() {
        return Ok(CellState::ToDo);
    }
    let mut found = RunConfig::load(dir)?;
    // The grid run again with a larger --generations takes its cells on to it
    // (`launch/run.sh --resume --generations`); a smaller one is another grid.
    found.run.generations = found.run.generations.max(expected.run.generations);
    let differences = differences(expected, &found);
    if !differences.is_empty() {
        anyhow::bail!(
            "{} was made with other settings than the grid's: {}; give the grid another --out, or move the cell away",
            dir.join(CONFIG_FILE).display(),
            differences.join(", ")
        );
    }
    if !LoadedCheckpoint::exists(dir) {
        let metrics = dir.join(METRICS_FILE);
        if std::fs::metadata(&metrics).is_ok_and(|m| m.len() > 0) {
            anyhow::bail!("{} has generations but the run has no checkpoint to resume them from", metrics.display());
        }
        return Ok(CellState::Initialised);
    }
    let progress = LoadedCheckpoint::load(dir)?.progress;
    Ok(if !progress.finished(&found.run) {
        CellState::Stopped(progress)
    } else if progress.stopped_at_goal(&found.run) {
        CellState::Reached(progress)
    } else {
        CellState::BudgetSpent(progress)
    })
}

/// `key = found (the grid's: expected)` for each field in which `found` is not the
/// config `expected` (the run id aside: each run draws its own).
pub fn differences(expected: &RunConfig, found: &RunConfig) -> Vec<String> {
    let mut expected = expected.clone();
    expected.run.run_id.clone_from(&found.run.run_id);
    if &expected == found {
        return Vec::new();
    }
    let (want, have) = (flatten(&expected), flatten(found));
    let mut keys: Vec<&String> = want.keys().chain(have.keys()).collect();
    keys.sort();
    keys.dedup();
    let show = |v: Option<&Value>| v.map_or("absent".to_string(), Value::to_string);
    keys.into_iter()
        .filter(|k| want.get(*k) != have.get(*k))
        .map(|k| format!("{k} = {} (the grid's: {})", show(have.get(k)), show(want.get(k))))
        .collect()
}

/// A config's leaves by their dotted key, as `--set` names them.
fn flatten(config: &RunConfig) -> std::collections::BTreeMap<String, Value> {
    fn walk(prefix: &str, v: Value, out: &mut std::collections::BTreeMap<String, Value>) {
        match v {
            Value::Object(map) => {
                for (k, v) in map {
                    walk(&if prefix.is_empty() { k } else { format!("{prefix}.{k}") }, v, out);
                }
            }
            leaf => {
                out.insert(prefix.to_string(), leaf);
            }
        }
    }
    let mut out = std::collections::BTreeMap::new();
    walk("", serde_json::to_value(config).expect("a config is JSON"), &mut out);
    out
}

/// How often a claim tries again when someone is only looking at the lock, and how
/// long it waits between tries: a look holds it for microseconds.
const CLAIM_TRIES: u32 = 1000;
const CLAIM_PAUSE: Duration = Duration::from_millis(1);

/// An experiment's hold on a cell: while it lives, no other experiment runs the cell.
#[derive(Debug)]
pub struct Claim {
    _file: File,
}

/// Takes the cell for this process (creating its run directory), or says who has it.
pub fn claim(dir: &Path) -> anyhow::Result<Result<Claim, String>> {
    crate::run_dir::create_run_dir(dir)?;
    let path = dir.join(EXPERIMENT_LOCK_FILE);
    if std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_symlink()) {
        anyhow::bail!("{} is a symlink: nsrl makes it a plain file; remove it", path.display());
    }
    let mut file = OpenOptions::new().read(true).write(true).create(true).truncate(false).open(&path).with_context(|| format!("cannot open {}", path.display()))?;
    for _ in 0..CLAIM_TRIES {
        match file.try_lock() {
            Ok(()) => {
                file.set_len(0).and_then(|()| file.rewind()).and_then(|()| writeln!(file, "{}", std::process::id())).with_context(|| format!("cannot write {}", path.display()))?;
                // An evolver of the cell that no experiment holds: started by hand, or
                // left by an experiment that died.
                if let Some(pid) = Glance::take(&dir.join(LOCK_FILE))?.and_then(Glance::holder) {
                    return Ok(Err(format!("evolver {pid}")));
                }
                return Ok(Ok(Claim { _file: file }));
            }
            Err(TryLockError::WouldBlock) => match file.try_lock_shared() {
                // Held exclusively: another experiment runs it.
                Err(TryLockError::WouldBlock) => return Ok(Err(format!("experiment {}", holder_pid(&mut file)))),
                // Only someone looking: try again once they have.
                Ok(()) => {
                    file.unlock().with_context(|| format!("cannot unlock {}", path.display()))?;
                    std::thread::sleep(CLAIM_PAUSE);
                }
                Err(TryLockError::Error(e)) => return Err(e).with_context(|| format!("cannot lock {}", path.display())),
            },
            Err(TryLockError::Error(e)) => return Err(e).with_context(|| format!("cannot lock {}", path.display())),
        }
    }
    Ok(Err(format!("{} is being looked at without pause", path.display())))
}

impl Claim {
    /// Makes an [`CellState::Initialised`] cell new again: the files `evolver init`
    /// wrote go (nothing ran: there is no checkpoint and no generation), so that
    /// launch/run.sh can make the run afresh.
    pub fn forget_unstarted(&self, dir: &Path) -> anyhow::Result<()> {
        for name in [CONFIG_FILE, ICEORYX_CONFIG_FILE] {
            let path = dir.join(name);
            match std::fs::remove_file(&path) {
                Ok(()) => {}
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => return Err(e).with_context(|| format!("cannot remove {}", path.display())),
            }
        }
        Ok(())
    }
}

/// The generations and episodes a cell has run by its metrics.jsonl (a running cell
/// is ahead of its checkpoint); None before its first generation.
pub fn latest_metrics(dir: &Path) -> Option<(u32, u64)> {
    let text = std::fs::read_to_string(dir.join(METRICS_FILE)).ok()?;
    // A line still being written has no newline yet.
    let whole = &text[..text.rfind('\n')?];
    let last = whole.rsplit('\n').next()?;
    let m = AnyGenerationMetrics::parse(last.as_bytes()).ok()?;
    Some((m.generation + 1, m.episodes))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::new_run::NewRun;
    use shared::config::{Algo, Preset};
    use shared::env::EnvName;
    use shared::transport::RunId;

    fn config(generations: u32) -> RunConfig {
        NewRun::launched(EnvName::AntMaze, Algo::NsGa, Preset::Paper, 1, generations, &[]).config(RunId(0x1234)).unwrap()
    }

    fn progress(generation: u32, reached: bool) -> Progress {
        Progress {
            generation,
            next_policy_id: 0,
            next_sim_job: 0,
            next_learn_job: 0,
            episodes: 50 * u64::from(generation),
            env_steps: 0,
            best_goal_distance: f64::INFINITY,
            reached,
            wall_s: 1.5,
            metrics_lines: generation as usize,
            archive_rows: 0,
            utilisation: Default::default(),
        }
    }

    /// A hand-made run directory: config.toml and, if given, a checkpoint with only
    /// its common part (all a reader of the state takes from it).
    fn cell_dir(cfg: &RunConfig, checkpoint: Option<Progress>) -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        cfg.save(dir.path()).unwrap();
        if let Some(p) = checkpoint {
            std::fs::write(dir.path().join(shared::run_dir::CHECKPOINT_FILE), serde_json::to_vec(&p).unwrap()).unwrap();
        }
        dir
    }

    #[test]
    fn states_come_from_the_config_and_checkpoint() {
        let want = config(3);
        let empty = tempfile::tempdir().unwrap();
        assert_eq!(look(empty.path(), &want), CellState::ToDo);
        assert_eq!(look(&empty.path().join("never-made"), &want), CellState::ToDo);
        assert_eq!(look(cell_dir(&want, None).path(), &want), CellState::Initialised);
        assert_eq!(look(cell_dir(&want, Some(progress(0, false))).path(), &want), CellState::Stopped(progress(0, false)));
        assert_eq!(look(cell_dir(&want, Some(progress(2, false))).path(), &want).describe(), "stopped at generation 2");
        let spent = look(cell_dir(&want, Some(progress(3, false))).path(), &want);
        assert!(spent.finished() && spent.describe() == "budget spent (3 generations)", "{spent:?}");
        let reached = look(cell_dir(&want, Some(progress(2, true))).path(), &want);
        assert!(reached.finished() && reached.describe() == "reached the goal at generation 1", "{reached:?}");
        assert_eq!(reached.progress().map(|p| p.episodes), Some(100));

        // Generations written but no checkpoint: nothing to resume from.
        let torn = cell_dir(&want, None);
        std::fs::write(torn.path().join(METRICS_FILE), "{}\n").unwrap();
        assert!(matches!(look(torn.path(), &want), CellState::Refused(why) if why.contains("no checkpoint")));
        // Unreadable checkpoint, unreadable config.
        let bad = cell_dir(&want, None);
        std::fs::write(bad.path().join(shared::run_dir::CHECKPOINT_FILE), "{").unwrap();
        assert!(matches!(look(bad.path(), &want), CellState::Refused(why) if why.contains("corrupt")));
        std::fs::write(bad.path().join(CONFIG_FILE), "[run").unwrap();
        assert!(matches!(look(bad.path(), &want), CellState::Refused(why) if why.contains("bad config")));
    }

    #[test]
    fn a_cell_of_other_settings_is_refused_naming_them() {
        let want = config(3);
        let mut other = config(5);
        other.ga.population = 10;
        other.run.run_id = "0000beef".into();
        let state = look(cell_dir(&other, Some(progress(5, false))).path(), &want);
        let CellState::Refused(why) = state else { panic!("{state:?}") };
        assert!(why.contains("ga.population = 10 (the grid's: 50), run.generations = 5 (the grid's: 3)"), "{why}");
        assert!(!why.contains("run_id"), "each run has its own id: {why}");
        let mut same = want.clone();
        same.run.run_id = "0000beef".into();
        assert!(differences(&want, &same).is_empty());
    }

    #[test]
    fn a_larger_budget_takes_a_spent_cell_on_and_a_smaller_one_is_refused() {
        let spent = cell_dir(&config(3), Some(progress(3, false)));
        assert_eq!(look(spent.path(), &config(5)), CellState::Stopped(progress(3, false)));
        let reached = cell_dir(&config(3), Some(progress(2, true)));
        assert!(look(reached.path(), &config(5)).finished(), "a cell at its goal stays there");
        let state = look(spent.path(), &config(2));
        assert!(matches!(&state, CellState::Refused(why) if why.contains("run.generations = 3 (the grid's: 2)")), "{state:?}");
    }

    #[test]
    fn a_claimed_or_evolved_cell_is_running_and_cannot_be_claimed_twice() {
        let want = config(3);
        let dir = cell_dir(&want, Some(progress(1, false)));
        let claimed = claim(dir.path()).unwrap().unwrap();
        let me = format!("experiment pid {}", std::process::id());
        assert_eq!(look(dir.path(), &want), CellState::Running(me.clone()));
        // flock is per open file: this process's second claim is refused as another's would be.
        assert_eq!(claim(dir.path()).unwrap().unwrap_err(), me);
        // A look does not keep anyone from claiming.
        drop(claimed);
        let glance = Glance::take(&dir.path().join(EXPERIMENT_LOCK_FILE)).unwrap();
        assert!(matches!(glance, Some(Glance::Free { .. })));
        drop(glance);
        let claimed = claim(dir.path()).unwrap().unwrap();
        drop(claimed);
        assert_eq!(look(dir.path(), &want), CellState::Stopped(progress(1, false)));

        // An evolver on the cell with no experiment: running, and not claimable.
        let evolver = crate::run_dir::RunLock::acquire(dir.path()).unwrap();
        assert_eq!(look(dir.path(), &want), CellState::Running(format!("evolver pid {}", std::process::id())));
        assert!(claim(dir.path()).unwrap().unwrap_err().starts_with("evolver pid"));
        drop(evolver);
        // A look at a free cell leaves its evolver's lock to take.
        assert!(matches!(look(dir.path(), &want), CellState::Stopped(_)));
        drop(crate::run_dir::RunLock::acquire(dir.path()).unwrap());
    }

    #[test]
    fn an_unstarted_cell_is_made_new_again() {
        let want = config(3);
        let dir = cell_dir(&want, None);
        shared::transport::write_iceoryx_config(dir.path(), RunId(0x1234)).unwrap();
        let claimed = claim(dir.path()).unwrap().unwrap();
        claimed.forget_unstarted(dir.path()).unwrap();
        assert_eq!(read(dir.path(), &want), CellState::ToDo);
        assert!(!dir.path().join(ICEORYX_CONFIG_FILE).exists());
    }

    #[test]
    fn the_latest_metrics_line_counts_whole_lines_only() {
        let dir = tempfile::tempdir().unwrap();
        assert_eq!(latest_metrics(dir.path()), None);
        let line = |g: u32, e: u64| serde_json::to_string(&shared::run_dir::GenerationMetrics { generation: g, episodes: e, method: shared::run_dir::GaMetrics {}, ..Default::default() }).unwrap();
        std::fs::write(dir.path().join(METRICS_FILE), format!("{}\n{}\n{{\"gener", line(0, 10), line(1, 20))).unwrap();
        assert_eq!(latest_metrics(dir.path()), Some((2, 20)));
    }
}
