//! What a run leaves in its directory as it goes: `metrics.jsonl` (a line per
//! generation) and `archive.csv` (a row per BC, in the order they joined). Both are
//! appended and flushed every generation, so a crash loses at most the generation
//! in progress.

use std::collections::BTreeMap;
use std::fs::{File, OpenOptions};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use serde::Serialize;

use crate::novelty::{ArchiveEntry, Origin};

pub const METRICS_FILE: &str = "metrics.jsonl";
pub const ARCHIVE_FILE: &str = "archive.csv";
const ARCHIVE_HEADER: &str = "x,y,generation,origin,novelty";

/// One generation's line in metrics.jsonl.
#[derive(Clone, Debug, Default, Serialize, PartialEq)]
pub struct GenerationMetrics {
    pub generation: u32,
    /// Episodes evaluated so far in the run, every evaluation counted once.
    pub episodes: u64,
    pub env_steps: u64,
    pub wall_s: f64,
    pub best_novelty: f64,
    pub mean_novelty: f64,
    /// Mean novelty of the k policies chosen for improvement, before and after (NS-RL).
    pub k_novelty_before: Option<f64>,
    pub k_novelty_after: Option<f64>,
    /// How many improved policies replaced their originals.
    pub replaced: usize,
    /// Smallest final distance to the goal seen so far.
    pub best_goal_distance: f64,
    /// An episode of this generation reached the goal.
    pub reached: bool,
    /// Time this generation spent waiting for sims, for learners, and in the evolver itself.
    pub sim_s: f64,
    pub learner_s: f64,
    pub evolver_s: f64,
    pub sims: usize,
    pub learners: usize,
    /// This generation's episodes by the sim that ran them.
    pub sim_episodes: BTreeMap<u32, u64>,
    /// This generation's improvement jobs by the learner that did them.
    pub learner_jobs: BTreeMap<u32, u64>,
    /// Why the RL step did not run this generation, if it did not.
    pub rl_step: &'static str,
    pub lost_slabs: u64,
    /// Slabs refused by their check (out-of-range fields, non-finite numbers), so far.
    pub bad_slabs: u64,
    /// Learners' results refused (non-finite weights), so far.
    pub bad_results: u64,
    /// Policies with non-finite weights, never evaluated, so far.
    pub bad_policies: u64,
    /// Recorded slabs a replay tool published into the run: counted, never results.
    pub replayed_slabs: u64,
    pub reissued_jobs: u64,
    pub duplicate_results: u64,
}

fn origin_name(origin: Origin) -> &'static str {
    match origin {
        Origin::Initial => "initial",
        Origin::GaChild => "ga-child",
        Origin::Elite => "elite",
        Origin::RlImproved => "rl-improved",
    }
}

pub struct RunLog {
    dir: PathBuf,
    metrics: BufWriter<File>,
    archive: BufWriter<File>,
}

/// Keeps the first `lines` lines of a file. The cut file is written aside and renamed
/// over the old one: a crash leaves one or the other whole, and a reader following
/// the file (the recorder) sees it replaced.
fn truncate_lines(path: &Path, lines: usize) -> anyhow::Result<()> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read {}", path.display()))?;
    let have = text.lines().count();
    anyhow::ensure!(have >= lines, "{} has {have} lines, the checkpoint expects at least {lines}", path.display());
    let kept: String = text.split_inclusive('\n').take(lines).collect();
    let mut aside = path.as_os_str().to_owned();
    aside.push(".tmp");
    let aside = PathBuf::from(aside);
    std::fs::write(&aside, kept).with_context(|| format!("cannot write {}", aside.display()))?;
    std::fs::rename(&aside, path).with_context(|| format!("cannot move {} into place", aside.display()))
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
            writeln!(archive, "{ARCHIVE_HEADER}")?;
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
    pub fn generation(&mut self, joined: &[(ArchiveEntry, f64)], metrics: &GenerationMetrics) -> anyhow::Result<()> {
        for (e, novelty) in joined {
            writeln!(self.archive, "{},{},{},{},{}", e.bc[0], e.bc[1], e.generation, origin_name(e.origin), novelty)?;
        }
        self.archive.flush().context("write archive.csv")?;
        serde_json::to_writer(&mut self.metrics, metrics)?;
        writeln!(self.metrics)?;
        self.metrics.flush().context("write metrics.jsonl")?;
        Ok(())
    }
}
