//! The MCAP format of nsrl recordings, defined once: what the recorder writes, what
//! `replay` and `learn-offline` read, and what other MCAP tools (the `mcap` Python
//! package, Foxglove) can make sense of.
//!
//! A recording has three channels:
//!
//! | topic | schema name | schema encoding | message encoding | one message is |
//! |---|---|---|---|---|
//! | `/nsrl/slabs` | [`SLAB_TYPE_NAME`] | `nsrl-pod` | `nsrl-pod` | a [`TrajectorySlab`], byte for byte as it was in shared memory |
//! | `/nsrl/generations` | `nsrl.GenerationSummary.v1` | `jsonschema` | `json` | one line of the run's metrics.jsonl |
//! | `/nsrl/population` | `nsrl.Population.v1` | `nsrl-pod` | `nsrl-pod` | a generation's population: [`PopulationRecordHeader`], then `count` [`PopulationRow`]s |
//!
//! An `nsrl-pod` schema's data is a JSON description of the message's bytes (field
//! names, types, byte offsets, sizes and shapes, little-endian): see [`slab_schema`]
//! and [`population_schema`]. A reader checks a file's description against the one
//! this build derives from its own structs, so a recording written by a build with
//! another layout fails with a clear error instead of decoding garbage.
//!
//! Beside the channels, the file starts with a metadata record `nsrl.run` (run id,
//! env, algorithm, preset, seed) and the run's config.toml as an attachment.
//!
//! Messages are written in chunks (lz4, or zstd level 1 on one thread), each chunk
//! ending at [`WriterOptions::chunk_bytes`] or [`WriterOptions::max_chunk_age`],
//! whichever comes first, and pushed to the file when it ends. A recorder killed
//! mid-run therefore leaves a file whose every finished chunk is readable:
//! [`Recording::open`] accepts it and reads up to the last complete chunk, and
//! [`Recording::check`] says how much was recovered and how much was lost.
//!
//! A reader trusts no length in a file: every record, string, chunk (compressed and
//! decompressed) and footer offset is checked against what the file still holds and
//! [`MAX_RECORD_BYTES`] before anything is allocated or sliced by it, so a damaged or
//! crafted file gives a [`RecordingError`] naming the file and the byte where the
//! damage is, never an abort or a panic.

use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use bytemuck::{Pod, Zeroable};
use mcap::records::{op, Record};
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::config::{Algo, RunConfig};
use crate::env::{EnvName, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use crate::policy::PARAM_COUNT;
use crate::slab::{env_code, slab_layout, JobKind, TrajectorySlab, SLAB_TYPE_NAME};

// Messages are the in-memory bytes of Pod structs; the schemas say little-endian.
#[cfg(not(target_endian = "little"))]
compile_error!("nsrl recordings hold little-endian Pod bytes; this target is big-endian");

/// File name of a run's recording inside its run directory.
pub const RECORDING_FILE: &str = "recording.mcap";
/// The MCAP header's profile.
pub const PROFILE: &str = "nsrl";
/// Version of this format, in the `nsrl.run` metadata record.
pub const FORMAT: &str = "nsrl-recording/1";

pub const SLAB_TOPIC: &str = "/nsrl/slabs";
pub const SUMMARY_TOPIC: &str = "/nsrl/generations";
pub const POPULATION_TOPIC: &str = "/nsrl/population";

/// Schema and message encoding of the Pod channels: raw little-endian struct bytes,
/// described by the JSON layout in the schema's data.
pub const POD_ENCODING: &str = "nsrl-pod";
/// v2: each method's own fields (crate::run_dir), where v1 had NS-RL's in every line.
pub const SUMMARY_SCHEMA_NAME: &str = "nsrl.GenerationSummary.v2";
pub const POPULATION_SCHEMA_NAME: &str = "nsrl.Population.v1";
/// The metadata record with the run's identity.
pub const RUN_METADATA: &str = "nsrl.run";
/// The attachment holding the run's config.toml.
pub const CONFIG_ATTACHMENT: &str = "config.toml";

/// The largest message a writer takes: a population of 1,258 members (26,664 bytes
/// each, 25 times the paper's 50); a slab is 76,208 bytes.
pub const MAX_MESSAGE_BYTES: usize = 32 << 20;
/// The most members a recorded population has: what fits in [`MAX_MESSAGE_BYTES`].
pub const MAX_POPULATION_MEMBERS: usize =
    (MAX_MESSAGE_BYTES - std::mem::size_of::<PopulationRecordHeader>()) / std::mem::size_of::<PopulationRow>();
/// The largest [`WriterOptions::chunk_bytes`]: a writer's chunk holds at most this
/// many message bytes plus one message.
pub const MAX_CHUNK_TARGET_BYTES: u64 = 32 << 20;
/// The most a reader takes for one record, one chunk's compressed data, or one chunk
/// decompressed: four times the largest chunk a writer makes. A file claiming more is
/// damaged, and its claim is refused before anything of that size is allocated.
pub const MAX_RECORD_BYTES: u64 = 4 * (MAX_CHUNK_TARGET_BYTES + MAX_MESSAGE_BYTES as u64);



mod format;
mod reader;
mod writer;

pub use format::*;
pub use reader::*;
pub use writer::*;

// ---------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------

/// What can be wrong with a recording. Every message names the file.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    #[error("{path}: not an MCAP file ({detail})")]
    NotMcap { path: String, detail: String },
    #[error(
        "{path}: channel {:?} has schema {:?} (schema encoding {:?}, message encoding {:?}), which nsrl recordings do not have; \
         nsrl writes {}",
        channel.topic, channel.schema, channel.schema_encoding, channel.message_encoding, Channel::known_list()
    )]
    UnknownChannel { path: String, channel: Box<ForeignChannel> },
    #[error("{path}: the recording's {schema} layout differs from this build's ({detail}); read it with the build that wrote it")]
    LayoutMismatch { path: String, schema: String, detail: String },
    #[error("{path}: bad {topic} message (log time {log_time}): {detail}")]
    BadMessage { path: String, topic: String, log_time: u64, detail: String },
    /// `offset`: where the record (or the chunk holding it) starts in the file.
    #[error("{path}: damaged at byte {offset}: {detail}")]
    Damaged { path: String, offset: usize, detail: String },
    #[error("{path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error("recording: {0}")]
    Write(#[from] mcap::McapError),
    #[error("recording: {0}")]
    Invalid(String),
}

/// A channel of a file that is not one of nsrl's.
#[derive(Debug)]
pub struct ForeignChannel {
    pub topic: String,
    pub schema: String,
    pub schema_encoding: String,
    pub message_encoding: String,
}

pub type Result<T> = std::result::Result<T, RecordingError>;


/// A summary line's generation; Err says what is wrong with the line.
fn parse_summary(data: &[u8]) -> std::result::Result<(u32, serde_json::Map<String, Value>), String> {
    let value: Value = serde_json::from_slice(data).map_err(|e| format!("a generation summary is not JSON: {e}"))?;
    let Value::Object(map) = value else { return Err("a generation summary is not a JSON object".into()) };
    let generation = map
        .get("generation")
        .and_then(Value::as_u64)
        .and_then(|g| u32::try_from(g).ok())
        .ok_or_else(|| "a generation summary has no whole-number \"generation\"".to_string())?;
    Ok((generation, map))
}

/// A run's recordings, oldest first: recording.mcap, recording-1.mcap, ...
pub fn run_recordings(run_dir: &Path) -> std::io::Result<Vec<PathBuf>> {
    let mut numbered: Vec<(u32, PathBuf)> = Vec::new();
    for entry in std::fs::read_dir(run_dir)? {
        let path = entry?.path();
        let Some(name) = path.file_name().and_then(|n| n.to_str()) else { continue };
        let number = if name == RECORDING_FILE {
            Some(0)
        } else {
            name.strip_prefix("recording-").and_then(|n| n.strip_suffix(".mcap")).and_then(|n| n.parse().ok()).filter(|&n| n > 0)
        };
        if let Some(n) = number {
            numbered.push((n, path));
        }
    }
    numbered.sort();
    Ok(numbered.into_iter().map(|(_, p)| p).collect())
}

/// The path a new recording of `run_dir` goes to: recording.mcap, or
/// recording-N.mcap where earlier ones exist (a resumed run keeps its first file).
pub fn next_recording_path(run_dir: &Path) -> PathBuf {
    let first = run_dir.join(RECORDING_FILE);
    if !first.exists() {
        return first;
    }
    (1..).map(|n| run_dir.join(format!("recording-{n}.mcap"))).find(|p| !p.exists()).expect("some free name")
}
