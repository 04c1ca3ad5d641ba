//! The run's recordings on a joined host, for its learners: a learner warms its
//! replay from the run directory's recordings when it starts and reads the newest
//! one again for episodes live slabs did not bring (`learner::serve`). A joined
//! host's directory holds none, so its bridge keeps a copy: the run's bridge answers
//! the Zenoh query `nsrl/<run id>/recordings` (which files, and a piece of one), and
//! a joined bridge with learners copies what is new about once a second.
//!
//! Only settled bytes are served ([`Recording::settled_len`]): the writer patches a
//! chunk's header after the chunk, so a copy taken past the last complete record
//! could keep a stale header. A copy is thus always a readable recording, cut at a
//! record's end, as the file a killed recorder leaves.

use std::collections::BTreeMap;
use std::io::Write;
use std::os::unix::fs::FileExt;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use serde::{Deserialize, Serialize};
use shared::recording::{self, Recording};
use shared::transport::RunId;
use zenoh::handlers::FifoChannelHandler;
use zenoh::query::{Query, Queryable};
use zenoh::{Session, Wait};

use crate::session;

/// The most bytes one answer carries.
const PIECE_BYTES: u64 = 4 << 20;
/// How long a joined bridge waits for one answer.
const ASK_TIMEOUT: Duration = Duration::from_secs(10);
/// How often a joined bridge with learners looks for new bytes: well within the
/// learner's catch-up window (`learner::serve::CATCH_UP_WAIT`).
pub const COPY_EVERY: Duration = Duration::from_secs(1);

fn key(run: RunId) -> String {
    format!("nsrl/{}/recordings", run.hex())
}

#[derive(Debug, Serialize, Deserialize)]
enum Ask {
    /// The run's recordings, oldest first, with their settled lengths.
    List,
    /// Settled bytes of `file` from `from` on (at most [`PIECE_BYTES`]).
    Piece { file: String, from: u64 },
}

/// A recording's file name as the run names them (recording.mcap, recording-N.mcap):
/// nothing else is served or written.
fn is_recording_name(name: &str) -> bool {
    let numbered = name.strip_prefix("recording-").and_then(|n| n.strip_suffix(".mcap")).is_some_and(|n| !n.is_empty() && n.bytes().all(|b| b.is_ascii_digit()));
    name == recording::RECORDING_FILE || numbered
}

/// The run's side: answers joined bridges from RUN_DIR's recordings.
pub struct Server {
    run_dir: PathBuf,
    queryable: Queryable<FifoChannelHandler<Query>>,
    /// Each file's settled length at the last list: bytes below it never change, so
    /// pieces are served up to it without scanning the file again for each.
    settled: BTreeMap<String, u64>,
}

impl Server {
    pub fn open(session: &Session, run: RunId, run_dir: &Path) -> anyhow::Result<Server> {
        let queryable = session.declare_queryable(key(run)).wait().map_err(|e| anyhow::anyhow!("cannot serve the recordings: {e}"))?;
        Ok(Server { run_dir: run_dir.to_path_buf(), queryable, settled: BTreeMap::new() })
    }

    /// Answers what has been asked since the last call.
    pub fn answer(&mut self) -> anyhow::Result<()> {
        while let Ok(Some(query)) = self.queryable.try_recv() {
            let asked = query.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
            let reply = serde_json::from_slice::<Ask>(&asked).map_err(anyhow::Error::from).and_then(|ask| self.reply_to(&ask));
            let sent = match reply {
                Ok(bytes) => query.reply(query.key_expr().clone(), bytes).wait(),
                Err(e) => {
                    tracing::warn!("bridge: refused a recording query: {e:#}");
                    query.reply_err(format!("{e:#}")).wait()
                }
            };
            sent.map_err(|e| anyhow::anyhow!("cannot answer a recording query: {e}"))?;
        }
        Ok(())
    }

    fn reply_to(&mut self, ask: &Ask) -> anyhow::Result<Vec<u8>> {
        match ask {
            Ask::List => {
                let mut listed = Vec::new();
                for path in recording::run_recordings(&self.run_dir)? {
                    let name = path.file_name().and_then(|n| n.to_str()).unwrap_or_default().to_string();
                    // One the recorder has just created may not hold its header yet.
                    let settled = Recording::open(&path).map_or(0, |r| r.settled_len() as u64);
                    self.settled.insert(name.clone(), settled);
                    listed.push((name, settled));
                }
                Ok(serde_json::to_vec(&listed)?)
            }
            Ask::Piece { file, from } => {
                anyhow::ensure!(is_recording_name(file), "{file:?} is not a recording's name");
                let path = self.run_dir.join(file);
                let settled = match self.settled.get(file) {
                    Some(&settled) => settled,
                    None => Recording::open(&path).with_context(|| format!("cannot read {}", path.display()))?.settled_len() as u64,
                };
                let len = settled.saturating_sub(*from).min(PIECE_BYTES);
                let mut piece = vec![0; len as usize];
                std::fs::File::open(&path)?.read_exact_at(&mut piece, *from).with_context(|| format!("cannot read {}", path.display()))?;
                Ok(piece)
            }
        }
    }
}

/// A joined host's side: the copies in its run directory, and how far each goes.
pub struct Copies {
    session: Session,
    key: String,
    dir: PathBuf,
    have: BTreeMap<String, u64>,
    last: Option<Instant>,
}

impl Copies {
    pub fn new(session: &Session, run: RunId, dir: &Path) -> Copies {
        Copies { session: session.clone(), key: key(run), dir: dir.to_path_buf(), have: BTreeMap::new(), last: None }
    }

    fn ask(&self, ask: &Ask) -> anyhow::Result<Vec<u8>> {
        session::ask(&self.session, &self.key, serde_json::to_vec(ask)?, ASK_TIMEOUT)?
            .ok_or_else(|| anyhow::anyhow!("the run did not answer for its recordings within {ASK_TIMEOUT:?}"))
    }

    /// Brings every copy up to the run's settled bytes; the bytes fetched.
    pub fn sync(&mut self) -> anyhow::Result<u64> {
        self.last = Some(Instant::now());
        let listed: Vec<(String, u64)> = serde_json::from_slice(&self.ask(&Ask::List)?).context("the run's list of recordings")?;
        let mut fetched = 0;
        for (file, settled) in listed {
            anyhow::ensure!(is_recording_name(&file), "the run listed {file:?}, which is not a recording's name");
            let mut have = self.have.get(&file).copied().unwrap_or(0);
            if have >= settled {
                continue;
            }
            let path = self.dir.join(&file);
            let mut out = std::fs::OpenOptions::new().create(true).append(true).open(&path).with_context(|| format!("cannot write {}", path.display()))?;
            while have < settled {
                let piece = self.ask(&Ask::Piece { file: file.clone(), from: have })?;
                if piece.is_empty() {
                    break;
                }
                out.write_all(&piece).with_context(|| format!("cannot write {}", path.display()))?;
                have += piece.len() as u64;
                fetched += piece.len() as u64;
                self.have.insert(file.clone(), have);
            }
        }
        Ok(fetched)
    }

    /// [`Copies::sync`] when [`COPY_EVERY`] has passed since the last one.
    pub fn sync_if_due(&mut self) -> anyhow::Result<u64> {
        if self.last.is_some_and(|t| t.elapsed() < COPY_EVERY) {
            return Ok(0);
        }
        self.sync()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn only_recording_names_pass() {
        for good in ["recording.mcap", "recording-1.mcap", "recording-12.mcap"] {
            assert!(is_recording_name(good), "{good}");
        }
        for bad in ["../recording.mcap", "recording-.mcap", "recording-1a.mcap", "config.toml", "/etc/passwd", "recording-1.mcap/x"] {
            assert!(!is_recording_name(bad), "{bad}");
        }
    }
}
