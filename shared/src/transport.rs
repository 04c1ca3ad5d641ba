//! How processes of one run find each other: a run-scoped iceoryx2 configuration
//! (prefix and root path), nodes, and cleanup of what dead processes left behind.
//!
//! Each run has an id; its iceoryx2 files are named `nsrl_<id>_...` under a short
//! root path `/tmp/nsrl/<id>/`, so runs side by side never see each other. The
//! configuration is a file in the run directory that every process of the run loads
//! as iceoryx2's global config (dead-node cleanup reads the global config).

use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// iceoryx2 configuration file inside a run directory.
pub const ICEORYX_CONFIG_FILE: &str = "iceoryx2.toml";
/// Parent of every run's iceoryx2 root path; short, for the unix socket path limit.
pub const ROOT_PARENT: &str = "/tmp/nsrl";
/// Prefix of every nsrl file in /dev/shm.
pub const SHM_PREFIX: &str = "nsrl_";

/// A run's identity: 32 random bits, written as 8 hex digits.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub struct RunId(pub u64);

impl RunId {
    pub fn random() -> RunId {
        RunId(rand::random::<u32>() as u64)
    }

    pub fn parse(s: &str) -> anyhow::Result<RunId> {
        if s.len() != 8 {
            bail!("run id {s:?} is not 8 hex digits");
        }
        u64::from_str_radix(s, 16).map(RunId).with_context(|| format!("run id {s:?} is not 8 hex digits"))
    }

    pub fn hex(self) -> String {
        format!("{:08x}", self.0)
    }

    /// The file-name prefix of this run's iceoryx2 resources.
    pub fn prefix(self) -> String {
        format!("{SHM_PREFIX}{}_", self.hex())
    }

    /// This run's iceoryx2 root path.
    pub fn root_path(self) -> PathBuf {
        PathBuf::from(format!("{ROOT_PARENT}/{}/", self.hex()))
    }
}

/// Limits and timings of the transport between processes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TransportConfig {
    /// Sim processes a run has room for.
    pub max_sims: usize,
    /// Learner processes a run has room for.
    pub max_learners: usize,
    /// Other processes at once: recorder, replay publishers, benchmark drivers, monitors.
    pub max_tools: usize,
    /// Jobs the dispatcher keeps in flight per sim, so a sim never waits between episodes.
    pub job_credits: usize,
    /// Slabs a consumer may fall behind before it loses the oldest.
    pub slab_buffer: usize,
    /// How often every process says it is alive.
    pub heartbeat_ms: u64,
    /// A peer silent for this long is dead: its jobs are re-issued.
    pub peer_timeout_ms: u64,
    /// A job with no result after this long is issued again (to any sim).
    pub job_deadline_ms: u64,
}

impl Default for TransportConfig {
    fn default() -> Self {
        TransportConfig {
            max_sims: 32,
            max_learners: 8,
            max_tools: 4,
            job_credits: 2,
            slab_buffer: 32,
            heartbeat_ms: 200,
            peer_timeout_ms: 3000,
            job_deadline_ms: 20_000,
        }
    }
}

impl TransportConfig {
    pub fn max_processes(&self) -> usize {
        1 + self.max_sims + self.max_learners + self.max_tools
    }

    pub fn heartbeat(&self) -> Duration {
        Duration::from_millis(self.heartbeat_ms)
    }

    pub fn peer_timeout(&self) -> Duration {
        Duration::from_millis(self.peer_timeout_ms)
    }

    pub fn job_deadline(&self) -> Duration {
        Duration::from_millis(self.job_deadline_ms)
    }

    /// The ranges and rules of `[transport]` (in `config::transport`, with the other sections').
    pub fn validate(&self) -> anyhow::Result<()> {
        crate::config::Section::check(self)
    }
}

/// Writes the run's iceoryx2 configuration into `run_dir`.
pub fn write_iceoryx_config(run_dir: &Path, run: RunId) -> anyhow::Result<PathBuf> {
    let path = run_dir.join(ICEORYX_CONFIG_FILE);
    let text = format!(
        "# iceoryx2 settings of nsrl run {hex}: every process of the run loads this file.\n[global]\nroot-path = \"{root}\"\nprefix = \"{prefix}\"\n",
        hex = run.hex(),
        root = run.root_path().display(),
        prefix = run.prefix(),
    );
    std::fs::write(&path, text).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path)
}

/// Loads the run's iceoryx2 configuration as this process's global config. Call once,
/// before any node exists.
pub fn load_iceoryx_config(run_dir: &Path) -> anyhow::Result<&'static Config> {
    let path = run_dir.join(ICEORYX_CONFIG_FILE);
    if !path.exists() {
        bail!("{} does not exist: is {} a run directory of a started run?", path.display(), run_dir.display());
    }
    let file = FilePath::new(path.to_string_lossy().as_bytes()).map_err(|e| anyhow::anyhow!("bad config path {}: {e:?}", path.display()))?;
    let config = Config::setup_global_config_from_file(&file).map_err(|e| anyhow::anyhow!("cannot load {}: {e:?}", path.display()))?;
    Ok(config)
}

/// The run's iceoryx2 configuration built in memory, with the settings
/// [`write_iceoryx_config`] writes. For processes that speak to more than one run
/// (tests playing a run's roles): iceoryx2's global config can be set only once per
/// process, and loading a second file silently returns the first one.
pub fn iceoryx_config(run: RunId) -> anyhow::Result<Config> {
    let mut config = Config::default();
    let root = run.root_path();
    let root = iceoryx2::prelude::Path::new(root.to_string_lossy().as_bytes())
        .map_err(|e| anyhow::anyhow!("bad iceoryx2 root path {}: {e:?}", root.display()))?;
    config.global.set_root_path(&root);
    config.global.prefix = FileName::new(run.prefix().as_bytes()).map_err(|e| anyhow::anyhow!("bad iceoryx2 prefix {}: {e:?}", run.prefix()))?;
    Ok(config)
}

/// A node of this process, named for its role, that leaves signal handling to iceoryx2
/// (SIGINT/SIGTERM make `node.wait` fail, so loops end cleanly).
pub fn create_node(config: &Config, name: &str) -> anyhow::Result<Node<ipc::Service>> {
    let node_name = NodeName::new(name).map_err(|e| anyhow::anyhow!("bad node name {name:?}: {e:?}"))?;
    NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create iceoryx2 node {name:?}: {e:?}"))
}

/// Removes what dead processes of this run left behind; returns how many dead nodes were cleaned.
pub fn cleanup_dead_nodes(config: &Config) -> anyhow::Result<u64> {
    let mut cleaned = 0;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            match view.blocking_remove_stale_resources(Duration::from_millis(500)) {
                Ok(()) => cleaned += 1,
                Err(e) => eprintln!("warning: could not clean dead iceoryx2 node {id:?}: {e:?}"),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    Ok(cleaned)
}

/// Files of this run still in /dev/shm (empty once every process has ended cleanly).
pub fn leftover_shm_files(run: RunId) -> Vec<PathBuf> {
    let prefix = run.prefix();
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .filter(|e| e.file_name().to_string_lossy().starts_with(&prefix))
                .map(|e| e.path())
                .collect()
        })
        .unwrap_or_default()
}

/// Whether any process of the run is still alive.
pub fn live_nodes(config: &Config) -> anyhow::Result<usize> {
    let mut alive = 0;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(_) = state {
            alive += 1;
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    Ok(alive)
}

/// After every process of a run has ended: cleans dead nodes, then removes the run's
/// remaining files (iceoryx2 keeps a small management file per prefix) and its root
/// path. Refuses while a process of the run is alive. Returns the files removed.
pub fn remove_run_leftovers(config: &Config, run: RunId) -> anyhow::Result<usize> {
    cleanup_dead_nodes(config)?;
    let alive = live_nodes(config)?;
    if alive > 0 {
        bail!("run {} still has {alive} live process(es); stop them first", run.hex());
    }
    let files = leftover_shm_files(run);
    for f in &files {
        std::fs::remove_file(f).with_context(|| format!("cannot remove {}", f.display()))?;
    }
    let root = run.root_path();
    if root.exists() {
        std::fs::remove_dir_all(&root).with_context(|| format!("cannot remove {}", root.display()))?;
    }
    Ok(files.len())
}

/// Runs of this machine that left something behind (a root path under ROOT_PARENT
/// or files in /dev/shm) and have no live process: a crashed run's debris.
/// Removes it and returns the ids cleaned.
pub fn sweep_stale_runs() -> anyhow::Result<Vec<RunId>> {
    let mut ids = std::collections::BTreeSet::new();
    if let Ok(dir) = std::fs::read_dir(ROOT_PARENT) {
        ids.extend(dir.filter_map(Result::ok).filter_map(|e| RunId::parse(&e.file_name().to_string_lossy()).ok()));
    }
    if let Ok(dir) = std::fs::read_dir("/dev/shm") {
        ids.extend(dir.filter_map(Result::ok).filter_map(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.strip_prefix(SHM_PREFIX).and_then(|rest| rest.get(..8)).and_then(|hex| RunId::parse(hex).ok())
        }));
    }
    let mut cleaned = Vec::new();
    for run in ids {
        let config = iceoryx_config(run)?;
        if live_nodes(&config)? == 0 {
            remove_run_leftovers(&config, run)?;
            cleaned.push(run);
        }
    }
    Ok(cleaned)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn run_ids_name_short_paths() {
        let run = RunId(0xdead_beef);
        assert_eq!(run.hex(), "deadbeef");
        assert_eq!(RunId::parse("deadbeef").unwrap(), run);
        assert!(RunId::parse("xyz").is_err());
        assert_eq!(run.prefix(), "nsrl_deadbeef_");
        assert!(run.root_path().as_os_str().len() < 32);
    }

    #[test]
    fn config_in_memory_equals_the_run_dir_file() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunId(0x0bad_cafe);
        let path = write_iceoryx_config(dir.path(), run).unwrap();
        let file = FilePath::new(path.to_string_lossy().as_bytes()).unwrap();
        let from_file = Config::from_file(&file).unwrap();
        assert_eq!(iceoryx_config(run).unwrap(), from_file);
        assert_eq!(from_file.global.prefix.as_bytes(), run.prefix().as_bytes());
        assert_ne!(iceoryx_config(RunId(1)).unwrap(), from_file);
    }

    #[test]
    fn transport_config_validates() {
        TransportConfig::default().validate().unwrap();
        let bad = TransportConfig { peer_timeout_ms: 100, ..TransportConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("peer_timeout_ms"));
    }
}
