//! Data every nsrl process agrees on. Links neither MuJoCo nor libtorch.
//!
//! - [`env`]: the three Ant environments as typed specs (layout, goal, blocks,
//!   thresholds) and the episode shape (observation, action, length).
//! - [`policy`]: the policy MLP's flat parameter layout and its plain-Rust forward.
//! - [`mutation`]: the GA's mutation operators on a policy's genes.
//! - [`slab`], [`messages`]: everything processes send each other.
//! - [`services`], [`transport`]: the iceoryx2 services of a run and how processes join it.
//! - [`sequence`]: loss counting from per-publisher sequence numbers.
//! - [`recording`]: the MCAP format of recordings, its writer and reader.
//! - [`run_episodes`]: which of a run's recorded episodes the run counted.
//! - [`validate`]: checks of every message where it enters a process.
//! - [`run_dir`]: the run directory's contract: its files (archive.csv, checkpoint.json's
//!   common part) and the metrics line.
//! - [`logging`]: timestamped, levelled log lines (tracing) for every process.
//! - [`metrics_doc`]: docs/metrics.md, every metrics key's reference, from `run_dir`'s docs.
//! - [`json_float`]: floats that survive JSON (checkpoints).
//! - [`atomic_file`]: durable, atomic replacement of run-directory files.
//! - [`bench`]: what the benchmarks share: alternating rounds, spreads, the pipeline's episodes.

pub mod atomic_file;
pub mod bench;
pub mod cli;
pub mod config;
pub mod env;
pub mod json_float;
pub mod logging;
pub mod messages;
pub mod metrics_doc;
pub mod mutation;
pub mod policy;
pub mod recording;
pub mod run_episodes;
pub mod run_dir;
pub mod sequence;
pub mod services;
pub mod slab;
pub mod transport;
pub mod validate;
pub mod worker_link;
