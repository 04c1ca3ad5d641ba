//! What a run leaves in its directory as it goes: `metrics.jsonl` (a line per
//! generation) and `archive.csv` (a row per BC, in the order they joined). Both are
//! appended and flushed every generation, so a crash loses at most the generation
//! in progress.
//!
//! Also who may use a run directory: `evolver init` takes only a directory of this
//! user that others cannot write (no planted files), and one evolver at a time owns a
//! run through an advisory lock on `evolver.lock` (holding its pid), which dies with
//! the process however it ends.

use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Read, Seek, Write};
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use crate::novelty::ArchiveEntry;

pub use shared::run_dir::{read_archive, ARCHIVE_FILE, ARCHIVE_HEADER, LOCK_FILE, METRICS_FILE};
/// Mode of a run directory `evolver init` creates: others may read the results, not write.
const RUN_DIR_MODE: u32 = 0o755;
/// Write permission for users outside the owner's group.
const OTHERS_WRITE_BIT: u32 = 0o002;

pub struct RunLog {
    dir: PathBuf,
    metrics: BufWriter<File>,
    archive: BufWriter<File>,
}

/// Keeps the first `lines` lines of a file. The cut file is written aside (a unique
/// name, created exclusively), synced and renamed over the old one: a crash leaves one
/// or the other whole, and a reader following the file (the recorder) sees it replaced.
fn truncate_lines(path: &Path, lines: usize) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let have = text.lines().count();
    anyhow::ensure!(have >= lines, "{} has {have} lines, the checkpoint expects at least {lines}", path.display());
    let kept: String = text.split_inclusive('\n').take(lines).collect();
    shared::atomic_file::write(path, kept.as_bytes())
}

/// Creates the run directory `evolver init` was given, or takes an existing one only
/// if it is this user's and others cannot write it: a directory another user owns or
/// can write could hold files planted for this run to read or write through.
pub fn create_run_dir(dir: &Path) -> anyhow::Result<()> {
    std::fs::DirBuilder::new().recursive(true).mode(RUN_DIR_MODE).create(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let me = shared::transport::effective_uid();
    // A symlink given as the run directory must be this user's too, as must its target.
    let link = std::fs::symlink_metadata(dir).with_context(|| format!("cannot inspect {}", dir.display()))?;
    let target = std::fs::metadata(dir).with_context(|| format!("cannot inspect {}", dir.display()))?;
    for meta in [&link, &target] {
        if meta.uid() != me {
            return Err(shared::cli::bad_input(format!(
                "run directory {} belongs to uid {}, not to this user (uid {me}); pick a directory of your own",
                dir.display(),
                meta.uid()
            )));
        }
    }
    if !target.is_dir() {
        return Err(shared::cli::bad_input(format!("run directory {} is not a directory", dir.display())));
    }
    if target.mode() & OTHERS_WRITE_BIT != 0 {
        return Err(shared::cli::bad_input(format!(
            "run directory {} is writable by other users (mode {:o}); chmod o-w it or pick another",
            dir.display(),
            target.mode() & 0o7777
        )));
    }
    Ok(())
}

/// The lock an evolver holds on its run directory while it runs: a second evolver is
/// refused. Advisory (flock), so it goes with its process, even one killed with -9,
/// and a stale lock file never blocks a resume.
#[derive(Debug)]
pub struct RunLock {
    _file: File,
}

impl RunLock {
    /// Takes the run directory's lock and writes this process's pid into it, or
    /// refuses (bad input, exit 2) naming the pid of the evolver that holds it.
    pub fn acquire(dir: &Path) -> anyhow::Result<RunLock> {
        let path = dir.join(LOCK_FILE);
        if std::fs::symlink_metadata(&path).is_ok_and(|m| m.file_type().is_symlink()) {
            anyhow::bail!("{} is a symlink: nsrl makes it a plain file; remove it", path.display());
        }
        let mut file = OpenOptions::new()
            .read(true)
            .write(true)
            .create(true)
            .truncate(false)
            .open(&path)
            .with_context(|| format!("cannot open {}", path.display()))?;
        match file.try_lock() {
            Ok(()) => {}
            Err(std::fs::TryLockError::WouldBlock) => {
                let mut holder = String::new();
                let _ = file.read_to_string(&mut holder);
                let holder = holder.trim();
                let holder = if holder.is_empty() { "an evolver (pid not written yet)".to_string() } else { format!("evolver pid {holder}") };
                return Err(shared::cli::bad_input(format!(
                    "{} is in use by {holder} (it holds {}); wait for it to end or stop it before running another evolver on this run",
                    dir.display(),
                    path.display()
                )));
            }
            Err(std::fs::TryLockError::Error(e)) => return Err(e).with_context(|| format!("cannot lock {}", path.display())),
        }
        // Ours now: the pid of an earlier, dead owner goes.
        file.set_len(0).and_then(|()| file.rewind()).and_then(|()| writeln!(file, "{}", std::process::id())).and_then(|()| file.sync_all())
            .with_context(|| format!("cannot write {}", path.display()))?;
        Ok(RunLock { _file: file })
    }
}

/// Sets a stopped or finished run's budget to `generations` (`launch/run.sh --resume
/// RUN_DIR --generations G`, `evolver extend`) and returns the budget it had. The
/// budget only bounds the generation loop, and a run's last checkpoint is written as
/// every other, so the run resumed with it goes on as a run started with that budget
/// would have. The budget it already has changes nothing, not even config.toml's
/// mtime. Refused (bad input) while an evolver holds the run, before it has run, when
/// it stopped at its goal, or below the generations it has already run.
pub fn set_budget(dir: &Path, generations: u32) -> anyhow::Result<u32> {
    let _owner = RunLock::acquire(dir)?;
    let mut cfg = shared::config::RunConfig::load(dir)?;
    if !crate::checkpoint::LoadedCheckpoint::exists(dir) {
        return Err(shared::cli::bad_input(format!("{} has not run yet (no checkpoint.json): start it with launch/run.sh", dir.display())));
    }
    if generations == cfg.run.generations {
        // Nothing to record: a grid resumes every stopped cell with its --generations.
        return Ok(generations);
    }
    let progress = crate::checkpoint::LoadedCheckpoint::load(dir)?.progress;
    if progress.stopped_at_goal(&cfg.run) {
        return Err(shared::cli::bad_input(format!(
            "{} reached its goal in generation {} and stopped there: more generations would run nothing",
            dir.display(),
            progress.generation.saturating_sub(1)
        )));
    }
    if generations < progress.generation {
        return Err(shared::cli::bad_input(format!(
            "--generations {generations} is fewer than the {} generations {} has already run",
            progress.generation,
            dir.display()
        )));
    }
    let before = cfg.run.generations;
    cfg.run.generations = generations;
    cfg.validate()?;
    cfg.save(dir)?;
    Ok(before)
}

fn open_append(path: &Path) -> anyhow::Result<File> {
    OpenOptions::new().create(true).append(true).open(path).with_context(|| format!("cannot open {}", path.display()))
}

impl RunLog {
    /// Opens the logs of a run directory for appending (a resumed run continues them).
    pub fn open(dir: &Path) -> anyhow::Result<RunLog> {
        let archive_path = dir.join(ARCHIVE_FILE);
        let fresh = !archive_path.exists() || std::fs::metadata(&archive_path)?.len() == 0;
        let mut archive = BufWriter::new(open_append(&archive_path)?);
        if fresh {
            // On disk at once: a run killed before its first generation still has the
            // header line its checkpoint counts on.
            writeln!(archive, "{ARCHIVE_HEADER}")?;
            archive.flush().context("write archive.csv")?;
        }
        Ok(RunLog { dir: dir.to_path_buf(), metrics: BufWriter::new(open_append(&dir.join(METRICS_FILE))?), archive })
    }

    /// Opens the logs of a run resumed from a checkpoint: lines written after the
    /// checkpoint (a generation that was cut short or came later) are dropped, so the
    /// files read as if the run had never stopped.
    pub fn open_resumed(dir: &Path, metrics_lines: usize, archive_rows: usize) -> anyhow::Result<RunLog> {
        truncate_lines(&dir.join(METRICS_FILE), metrics_lines)?;
        truncate_lines(&dir.join(ARCHIVE_FILE), archive_rows + 1)?;
        RunLog::open(dir)
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Appends a generation: its archive rows (with the novelty each scored) and its metrics line.
    pub fn generation(&mut self, joined: &[(ArchiveEntry, f64)], metrics: &impl Serialize) -> anyhow::Result<()> {
        for (e, novelty) in joined {
            writeln!(self.archive, "{}", e.csv_row(*novelty))?;
        }
        self.archive.flush().context("write archive.csv")?;
        serde_json::to_writer(&mut self.metrics, metrics)?;
        writeln!(self.metrics)?;
        self.metrics.flush().context("write metrics.jsonl")?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::os::unix::fs::PermissionsExt;

    #[test]
    fn a_run_dir_of_another_user_or_open_to_others_is_refused() {
        let parent = tempfile::tempdir().unwrap();
        let fresh = parent.path().join("a/b");
        create_run_dir(&fresh).unwrap();
        assert_eq!(std::fs::metadata(&fresh).unwrap().mode() & OTHERS_WRITE_BIT, 0);
        create_run_dir(&fresh).unwrap();

        let open = parent.path().join("open");
        std::fs::create_dir(&open).unwrap();
        std::fs::set_permissions(&open, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = create_run_dir(&open).unwrap_err();
        assert!(shared::cli::is_bad_input(&err) && err.to_string().contains("writable by other users"), "{err:#}");

        let theirs = parent.path().join("theirs");
        std::fs::create_dir(&theirs).unwrap();
        let uid = if shared::transport::effective_uid() == 65534 { 65533 } else { 65534 };
        std::os::unix::fs::chown(&theirs, Some(uid), None).unwrap();
        let err = create_run_dir(&theirs).unwrap_err();
        assert!(err.to_string().contains(&format!("belongs to uid {uid}")), "{err:#}");
        // A link of this user to their directory is theirs all the same.
        let link = parent.path().join("link");
        std::os::unix::fs::symlink(&theirs, &link).unwrap();
        assert!(create_run_dir(&link).is_err());
    }

    #[test]
    fn one_evolver_at_a_time_holds_a_run() {
        let dir = tempfile::tempdir().unwrap();
        let lock = RunLock::acquire(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(LOCK_FILE)).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
        let err = RunLock::acquire(dir.path()).unwrap_err();
        assert!(shared::cli::is_bad_input(&err), "{err:#}");
        assert!(err.to_string().contains(&format!("evolver pid {}", std::process::id())), "{err:#}");
        drop(lock);
        // The file stays; the lock went with its holder.
        let _again = RunLock::acquire(dir.path()).unwrap();
    }

    #[test]
    fn a_resumed_log_is_cut_back_in_place() {
        let dir = tempfile::tempdir().unwrap();
        std::fs::write(dir.path().join(METRICS_FILE), "{}\n{}\n{}\n").unwrap();
        std::fs::write(dir.path().join(ARCHIVE_FILE), format!("{ARCHIVE_HEADER}\n1,2,0,initial,0\n3,4,1,elite,1\n")).unwrap();
        drop(RunLog::open_resumed(dir.path(), 1, 1).unwrap());
        assert_eq!(std::fs::read_to_string(dir.path().join(METRICS_FILE)).unwrap(), "{}\n");
        assert_eq!(std::fs::read_to_string(dir.path().join(ARCHIVE_FILE)).unwrap(), format!("{ARCHIVE_HEADER}\n1,2,0,initial,0\n"));
        let names: Vec<_> = std::fs::read_dir(dir.path()).unwrap().map(|e| e.unwrap().file_name()).collect();
        assert_eq!(names.len(), 2, "no temp file is left: {names:?}");
        // Fewer lines than the checkpoint says: an error, nothing cut.
        assert!(RunLog::open_resumed(dir.path(), 2, 1).is_err());
    }
}
