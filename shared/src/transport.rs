//! How processes of one run find each other: a run-scoped iceoryx2 configuration
//! (prefix and root path), nodes, and cleanup of what dead processes left behind.
//!
//! Each run has an id; its iceoryx2 files are named `nsrl_<id>_...` under a short
//! root path `<user root>/<id>/`, so runs side by side never see each other. The user
//! root is this user's own (`$XDG_RUNTIME_DIR/nsrl`, else `/tmp/nsrl-<uid>`), mode
//! 0700: on a shared machine no other user can take its name first, plant links in it
//! or see into it. The configuration is a file in the run directory that every process
//! of the run loads as iceoryx2's global config (dead-node cleanup reads the global config).

use std::fs::DirBuilder;
use std::os::unix::fs::{DirBuilderExt, MetadataExt};
use std::path::{Path, PathBuf};
use std::time::Duration;

use anyhow::{bail, Context};
use iceoryx2::config::Config;
use iceoryx2::node::NodeView;
use iceoryx2::prelude::*;
use serde::{Deserialize, Serialize};

/// iceoryx2 configuration file inside a run directory.
pub const ICEORYX_CONFIG_FILE: &str = "iceoryx2.toml";
/// Name of the per-user directory holding every run's iceoryx2 root path.
const USER_ROOT_NAME: &str = "nsrl";
/// Where the user root goes when `$XDG_RUNTIME_DIR` is unset or unfit.
const FALLBACK_USER_ROOT_PARENT: &str = "/tmp";
/// The longest user root taken under `$XDG_RUNTIME_DIR`: iceoryx2 puts unix sockets
/// under a run's root and their paths must fit in 108 bytes with its own file names.
const MAX_USER_ROOT_LEN: usize = 32;
/// Permission bits of group and others: a private directory has none of them.
const GROUP_AND_OTHER_BITS: u32 = 0o077;
/// Prefix of every nsrl file in /dev/shm.
pub const SHM_PREFIX: &str = "nsrl_";

/// This process's effective user id: who owns what it creates.
pub fn effective_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// The directory of this user's runs' iceoryx2 root paths (pure: creates nothing):
/// `$XDG_RUNTIME_DIR/nsrl` when that is set, absolute, a private directory of this
/// user and short enough, else `/tmp/nsrl-<uid>`.
pub fn user_root() -> PathBuf {
    user_root_under(std::env::var_os("XDG_RUNTIME_DIR").map(PathBuf::from))
}

/// [`user_root`] for a given runtime directory.
fn user_root_under(runtime: Option<PathBuf>) -> PathBuf {
    if let Some(runtime) = runtime {
        let candidate = runtime.join(USER_ROOT_NAME);
        let fits = runtime.is_absolute() && candidate.as_os_str().len() <= MAX_USER_ROOT_LEN;
        // The runtime directory is the user's own by definition: follow a link to it.
        let private = std::fs::metadata(&runtime).is_ok_and(|m| m.is_dir() && m.uid() == effective_uid() && m.mode() & GROUP_AND_OTHER_BITS == 0);
        if fits && private {
            return candidate;
        }
    }
    PathBuf::from(format!("{FALLBACK_USER_ROOT_PARENT}/{USER_ROOT_NAME}-{}", effective_uid()))
}

/// Checks that `dir` is a directory of this user that nobody else can enter, and is
/// not a symlink (which could point anywhere, another user's directory included).
pub fn check_private_dir(dir: &Path) -> anyhow::Result<()> {
    let meta = std::fs::symlink_metadata(dir).with_context(|| format!("cannot inspect {}", dir.display()))?;
    let hint = "remove it or set XDG_RUNTIME_DIR to a private directory";
    if meta.file_type().is_symlink() {
        bail!("{} is a symlink, not this user's own directory; {hint}", dir.display());
    }
    if !meta.is_dir() {
        bail!("{} is not a directory; {hint}", dir.display());
    }
    let me = effective_uid();
    if meta.uid() != me {
        bail!("{} belongs to uid {}, not to this user (uid {me}); {hint}", dir.display(), meta.uid());
    }
    let mode = meta.mode() & 0o7777;
    if mode & GROUP_AND_OTHER_BITS != 0 {
        bail!("{} has mode {mode:o}: other users can enter it; chmod 700 it or {hint}", dir.display());
    }
    Ok(())
}

/// Creates `dir` with mode 0700 when missing (its parent must exist), then checks it
/// with [`check_private_dir`]: an existing one is taken only if it is private.
pub fn ensure_private_dir(dir: &Path) -> anyhow::Result<()> {
    match DirBuilder::new().mode(0o700).create(dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {}
        Err(e) => return Err(e).with_context(|| format!("cannot create iceoryx2 user root {}", dir.display())),
    }
    check_private_dir(dir).context("unsafe iceoryx2 user root")
}

/// A root path without its trailing slash: a trailing slash makes the kernel follow
/// a symlink at that name, and removal must see the link itself.
fn without_trailing_slash(path: &Path) -> PathBuf {
    let text = path.to_string_lossy();
    let trimmed = text.trim_end_matches('/');
    PathBuf::from(if trimmed.is_empty() { "/" } else { trimmed })
}

/// The root path a loaded config names.
fn config_root(config: &Config) -> PathBuf {
    PathBuf::from(String::from_utf8_lossy(config.global.root_path().as_bytes()).into_owned())
}

/// Ensures the user root that holds `config`'s root path is private (created if missing).
fn ensure_user_root_of(config: &Config) -> anyhow::Result<()> {
    let root = without_trailing_slash(&config_root(config));
    let parent = root.parent().with_context(|| format!("iceoryx2 root path {} has no parent", root.display()))?;
    ensure_private_dir(parent)
}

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

    /// This run's iceoryx2 root path, in this user's root.
    pub fn root_path(self) -> PathBuf {
        PathBuf::from(format!("{}/{}/", user_root().display(), self.hex()))
    }

    /// The file-name prefix of the iceoryx2 domain a joined host keeps for this run
    /// (launch/join.sh: its sims and learners and its bridge). Not a prefix of the
    /// run's own [`RunId::prefix`], so neither side's cleanup touches the other's files
    /// when both are on one machine.
    pub fn joined_prefix(self, tag: &str) -> String {
        format!("{SHM_PREFIX}{}j{tag}_", self.hex())
    }

    /// Whether an iceoryx2 prefix names this run's domain: its own, or a joined host's.
    pub fn names_domain(self, prefix: &str) -> bool {
        let joined_tag = prefix.strip_prefix(&format!("{SHM_PREFIX}{}j", self.hex())).and_then(|rest| rest.strip_suffix('_'));
        prefix == self.prefix() || joined_tag.is_some_and(|tag| !tag.is_empty() && tag.bytes().all(|b| b.is_ascii_alphanumeric()))
    }

    /// The root path of a joined host's domain (see [`RunId::joined_prefix`]).
    pub fn joined_root_path(self, tag: &str) -> PathBuf {
        PathBuf::from(format!("{}/{}j{tag}/", user_root().display(), self.hex()))
    }
}

/// An iceoryx2 domain of a run on this machine: the run's own, or a joined host's
/// (launch/join.sh), named in the user root by its root path's folder.
#[derive(Clone, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub struct Domain {
    pub run: RunId,
    pub joined_tag: Option<String>,
}

impl Domain {
    /// The domain a folder of the user root holds: `<run id>` or `<run id>j<tag>`.
    fn from_folder(name: &str) -> Option<Domain> {
        let run = RunId::parse(name.get(..8)?).ok()?;
        let joined_tag = match &name[8..] {
            "" => None,
            rest => Some(rest.strip_prefix('j')?.to_string()),
        };
        let domain = Domain { run, joined_tag };
        run.names_domain(&domain.prefix()).then_some(domain)
    }

    pub fn prefix(&self) -> String {
        match &self.joined_tag {
            None => self.run.prefix(),
            Some(tag) => self.run.joined_prefix(tag),
        }
    }

    pub fn root_path(&self) -> PathBuf {
        match &self.joined_tag {
            None => self.run.root_path(),
            Some(tag) => self.run.joined_root_path(tag),
        }
    }

    /// The domain's iceoryx2 configuration built in memory, as its run directory's file says.
    pub fn config(&self) -> anyhow::Result<Config> {
        let mut config = Config::default();
        let root = self.root_path();
        let root = iceoryx2::prelude::Path::new(root.to_string_lossy().as_bytes())
            .map_err(|e| anyhow::anyhow!("bad iceoryx2 root path {}: {e:?}", root.display()))?;
        config.global.set_root_path(&root);
        let prefix = self.prefix();
        config.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| anyhow::anyhow!("bad iceoryx2 prefix {prefix}: {e:?}"))?;
        // Before iceoryx2 makes the root path's parents with modes of its own choosing.
        ensure_user_root_of(&config)?;
        Ok(config)
    }
}

impl std::fmt::Display for Domain {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match &self.joined_tag {
            None => write!(f, "run {}", self.run.hex()),
            Some(tag) => write!(f, "joined domain {tag} of run {}", self.run.hex()),
        }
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
    /// How long workers wait for an evolver that is alive but silent (stopped,
    /// suspended, paused) before they leave; they keep heartbeating meanwhile. An
    /// evolver process that has died is left at once, after `peer_timeout_ms`.
    /// Defaulted so that run directories written before this key still load.
    #[serde(default = "default_evolver_grace_ms")]
    pub evolver_grace_ms: u64,
}

/// Two minutes: a short suspend, a debugger stop, a machine swapping hard. A dead
/// evolver is noticed at once whatever the grace.
pub const DEFAULT_EVOLVER_GRACE_MS: u64 = 120_000;

fn default_evolver_grace_ms() -> u64 {
    DEFAULT_EVOLVER_GRACE_MS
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
            evolver_grace_ms: DEFAULT_EVOLVER_GRACE_MS,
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

    pub fn evolver_grace(&self) -> Duration {
        Duration::from_millis(self.evolver_grace_ms)
    }

    /// The ranges and rules of `[transport]` (in `config::transport`, with the other sections').
    pub fn validate(&self) -> anyhow::Result<()> {
        crate::config::Section::check(self)
    }
}

/// Writes the run's iceoryx2 configuration into `run_dir`, its root path in this
/// user's root (made private first, refused if it cannot be).
pub fn write_iceoryx_config(run_dir: &Path, run: RunId) -> anyhow::Result<PathBuf> {
    write_domain_config(run_dir, &Domain { run, joined_tag: None })
}

/// [`write_iceoryx_config`] for a joined host's domain of the run, named by `tag`
/// (see [`RunId::joined_prefix`]).
pub fn write_joined_iceoryx_config(run_dir: &Path, run: RunId, tag: &str) -> anyhow::Result<PathBuf> {
    write_domain_config(run_dir, &Domain { run, joined_tag: Some(tag.to_string()) })
}

fn write_domain_config(run_dir: &Path, domain: &Domain) -> anyhow::Result<PathBuf> {
    ensure_private_dir(&user_root())?;
    let path = run_dir.join(ICEORYX_CONFIG_FILE);
    let text = format!(
        "# iceoryx2 settings of nsrl run {hex}: every process of the run loads this file.\n[global]\nroot-path = \"{root}\"\nprefix = \"{prefix}\"\n",
        hex = domain.run.hex(),
        root = domain.root_path().display(),
        prefix = domain.prefix(),
    );
    crate::atomic_file::write(&path, text.as_bytes())?;
    Ok(path)
}

/// Loads the run's iceoryx2 configuration as this process's global config. Call once,
/// before any node exists. The user root holding the run's root path must be private
/// (it is made so when missing, e.g. after a reboot emptied the runtime directory).
pub fn load_iceoryx_config(run_dir: &Path) -> anyhow::Result<&'static Config> {
    let path = run_dir.join(ICEORYX_CONFIG_FILE);
    if !path.exists() {
        return Err(crate::cli::bad_input(format!("{} does not exist: is {} a run directory of a started run?", path.display(), run_dir.display())));
    }
    let file = FilePath::new(path.to_string_lossy().as_bytes()).map_err(|e| anyhow::anyhow!("bad config path {}: {e:?}", path.display()))?;
    let config = Config::setup_global_config_from_file(&file).map_err(|e| anyhow::anyhow!("cannot load {}: {e:?}", path.display()))?;
    ensure_user_root_of(config)?;
    Ok(config)
}

/// The run's iceoryx2 configuration built in memory, with the settings
/// [`write_iceoryx_config`] writes. For processes that speak to more than one run
/// (tests playing a run's roles): iceoryx2's global config can be set only once per
/// process, and loading a second file silently returns the first one.
pub fn iceoryx_config(run: RunId) -> anyhow::Result<Config> {
    Domain { run, joined_tag: None }.config()
}

/// A node of this process, named for its role, that leaves signal handling to iceoryx2
/// (SIGINT/SIGTERM make `node.wait` fail, so loops end cleanly), with SIGHUP made a
/// termination request too (see [`install_termination_signals`]). Loops ask
/// [`termination_requested`].
pub fn create_node(config: &Config, name: &str) -> anyhow::Result<Node<ipc::Service>> {
    let node_name = NodeName::new(name).map_err(|e| anyhow::anyhow!("bad node name {name:?}: {e:?}"))?;
    let node = NodeBuilder::new()
        .name(&node_name)
        .config(config)
        .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
        .create::<ipc::Service>()
        .map_err(|e| anyhow::anyhow!("cannot create iceoryx2 node {name:?}: {e:?}"))?;
    install_termination_signals(&node);
    Ok(node)
}

/// Whether SIGINT, SIGTERM or SIGHUP has asked this process to stop. Unlike
/// `node.wait` alone, it is not lost when another signal (a SIGCONT after a
/// hang-up or a stop) follows: iceoryx2 remembers only the last signal.
pub fn termination_requested(node: &Node<ipc::Service>) -> bool {
    node.wait(Duration::ZERO).is_err() || signals::TERMINATION.load(std::sync::atomic::Ordering::Relaxed)
}

/// Puts our handler in front of iceoryx2's for SIGINT and SIGTERM (it records the
/// request, then calls iceoryx2's), and makes SIGHUP a termination request that
/// also points stdout/stderr away from a terminal that hung up. Once per process.
fn install_termination_signals(node: &Node<ipc::Service>) {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        // iceoryx2 installs its handlers on its first look at signals; make that
        // happen now, so ours go in front, and keep a request it already saw.
        if node.wait(Duration::ZERO).is_err() {
            signals::TERMINATION.store(true, std::sync::atomic::Ordering::Relaxed);
        }
        signals::install();
    });
}

/// Signal handlers: only async-signal-safe work (atomics, open, dup2, close, calling
/// iceoryx2's handler, itself an atomic store).
mod signals {
    use std::sync::atomic::{AtomicBool, AtomicUsize, Ordering};

    pub static TERMINATION: AtomicBool = AtomicBool::new(false);
    /// iceoryx2's handlers of SIGINT and SIGTERM, which ours call.
    static PREVIOUS_INT: AtomicUsize = AtomicUsize::new(libc::SIG_DFL);
    static PREVIOUS_TERM: AtomicUsize = AtomicUsize::new(libc::SIG_DFL);
    /// Whether stdout and stderr were a terminal when the handlers went in.
    static STDOUT_TTY: AtomicBool = AtomicBool::new(false);
    static STDERR_TTY: AtomicBool = AtomicBool::new(false);

    pub fn install() {
        // SAFETY: isatty and sigaction on valid arguments; the handler below only
        // does async-signal-safe work.
        unsafe {
            STDOUT_TTY.store(libc::isatty(libc::STDOUT_FILENO) == 1, Ordering::Relaxed);
            STDERR_TTY.store(libc::isatty(libc::STDERR_FILENO) == 1, Ordering::Relaxed);
            for (signal, previous) in [(libc::SIGINT, &PREVIOUS_INT), (libc::SIGTERM, &PREVIOUS_TERM)] {
                if let Some(old) = set_handler(signal) {
                    previous.store(old, Ordering::Relaxed);
                }
            }
            // A process started under nohup (SIGHUP ignored) was asked to outlive
            // its terminal: leave it so.
            let mut current: libc::sigaction = std::mem::zeroed();
            if libc::sigaction(libc::SIGHUP, std::ptr::null(), &mut current) == 0 && current.sa_sigaction != libc::SIG_IGN {
                set_handler(libc::SIGHUP);
            }
        }
    }

    /// Installs [`on_signal`] for `signal`; returns the handler it replaced.
    unsafe fn set_handler(signal: libc::c_int) -> Option<libc::sighandler_t> {
        let mut action: libc::sigaction = std::mem::zeroed();
        action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
        libc::sigemptyset(&mut action.sa_mask);
        let mut old: libc::sigaction = std::mem::zeroed();
        (libc::sigaction(signal, &action, &mut old) == 0).then_some(old.sa_sigaction)
    }

    extern "C" fn on_signal(signal: libc::c_int) {
        TERMINATION.store(true, Ordering::Relaxed);
        if signal == libc::SIGHUP {
            // The terminal is gone: writes to it fail with EIO, and eprintln!/println!
            // panic on a failed write, which would lose the final checkpoint.
            for (fd, was_tty) in [(libc::STDOUT_FILENO, &STDOUT_TTY), (libc::STDERR_FILENO, &STDERR_TTY)] {
                if was_tty.load(Ordering::Relaxed) {
                    // SAFETY: open, dup2 and close are async-signal-safe.
                    unsafe {
                        let null = libc::open(c"/dev/null".as_ptr(), libc::O_WRONLY);
                        if null >= 0 {
                            libc::dup2(null, fd);
                            libc::close(null);
                        }
                    }
                }
            }
        }
        // iceoryx2 sees a hang-up as SIGTERM, so that `node.wait` fails for it too.
        let (previous, as_signal) = match signal {
            libc::SIGINT => (PREVIOUS_INT.load(Ordering::Relaxed), libc::SIGINT),
            _ => (PREVIOUS_TERM.load(Ordering::Relaxed), libc::SIGTERM),
        };
        if previous != libc::SIG_DFL && previous != libc::SIG_IGN {
            // SAFETY: a handler installed without SA_SIGINFO takes the signal number only.
            let handler: extern "C" fn(libc::c_int) = unsafe { std::mem::transmute(previous) };
            handler(as_signal);
        }
    }
}

/// Removes what dead processes of this run left behind; returns how many dead nodes were cleaned.
pub fn cleanup_dead_nodes(config: &Config) -> anyhow::Result<u64> {
    let mut cleaned = 0;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            match view.blocking_remove_stale_resources(Duration::from_millis(500)) {
                Ok(()) => cleaned += 1,
                Err(e) => tracing::warn!("could not clean dead iceoryx2 node {id:?}: {e:?}"),
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list iceoryx2 nodes: {e:?}"))?;
    Ok(cleaned)
}

/// Files of this run, and of this user, still in /dev/shm (empty once every process
/// has ended cleanly). /dev/shm is everyone's: another user's files are never ours to remove.
pub fn leftover_shm_files(run: RunId) -> Vec<PathBuf> {
    files_with_prefix(&run.prefix())
}

/// This user's files in /dev/shm whose names start with `prefix`.
fn files_with_prefix(prefix: &str) -> Vec<PathBuf> {
    let me = effective_uid();
    std::fs::read_dir("/dev/shm")
        .map(|dir| {
            dir.filter_map(Result::ok)
                .filter(|e| e.file_name().to_string_lossy().starts_with(prefix))
                .filter(|e| std::fs::symlink_metadata(e.path()).is_ok_and(|m| m.uid() == me))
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
    // The domain's own prefix: the run's, or a joined host's (launch/join.sh).
    let files = files_with_prefix(config.global.prefix.as_str());
    for f in &files {
        std::fs::remove_file(f).with_context(|| format!("cannot remove {}", f.display()))?;
    }
    remove_root_path(&config_root(config))?;
    Ok(files.len())
}

/// Removes a run's root path without ever following a symlink: a link at its name is
/// removed itself, never its target, and std's `remove_dir_all` never descends
/// through a link inside the tree.
fn remove_root_path(root: &Path) -> anyhow::Result<()> {
    let root = without_trailing_slash(root);
    match std::fs::symlink_metadata(&root) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("cannot inspect {}", root.display())),
        Ok(meta) if meta.is_dir() => std::fs::remove_dir_all(&root).with_context(|| format!("cannot remove {}", root.display())),
        Ok(_) => std::fs::remove_file(&root).with_context(|| format!("cannot remove {}", root.display())),
    }
}

/// The run ids that have a root path in the user root `root`. Anything there that is
/// a symlink was planted (nsrl makes directories only): it is removed itself, its
/// target untouched.
fn domains_in_user_root(root: &Path) -> anyhow::Result<std::collections::BTreeSet<Domain>> {
    let mut ids = std::collections::BTreeSet::new();
    let dir = match std::fs::read_dir(root) {
        Ok(dir) => dir,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(ids),
        Err(e) => return Err(e).with_context(|| format!("cannot list {}", root.display())),
    };
    for entry in dir {
        let entry = entry.with_context(|| format!("cannot list {}", root.display()))?;
        let path = entry.path();
        let meta = std::fs::symlink_metadata(&path).with_context(|| format!("cannot inspect {}", path.display()))?;
        if meta.file_type().is_symlink() {
            tracing::warn!("removing the symlink {} planted in the iceoryx2 user root (its target is left alone)", path.display());
            std::fs::remove_file(&path).with_context(|| format!("cannot remove {}", path.display()))?;
        } else if meta.is_dir() {
            ids.extend(Domain::from_folder(&entry.file_name().to_string_lossy()));
        }
    }
    Ok(ids)
}

/// This user's domains (runs' own and joined hosts') that left their root path in the
/// user root (with their files in /dev/shm) and have no live process: a crashed run's
/// or joiner's debris. Removes it and returns the domains cleaned. Only domains rooted
/// here: whether one is alive is known only from its root, and one rooted elsewhere
/// (another `$XDG_RUNTIME_DIR`, another user) would look dead from here while it runs.
pub fn sweep_stale_runs() -> anyhow::Result<Vec<Domain>> {
    let root = user_root();
    ensure_private_dir(&root)?;
    let mut cleaned = Vec::new();
    for domain in domains_in_user_root(&root)? {
        let config = domain.config()?;
        if live_nodes(&config)? == 0 {
            remove_run_leftovers(&config, domain.run)?;
            cleaned.push(domain);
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
        // A joined host's domain of the run: named by it, not a prefix of the run's own.
        assert_eq!(run.joined_prefix("3a"), "nsrl_deadbeefj3a_");
        assert!(run.names_domain(&run.prefix()) && run.names_domain(&run.joined_prefix("3a")));
        assert!(!run.joined_prefix("3a").starts_with(&run.prefix()));
        assert!(!run.names_domain("nsrl_deadbeefj_") && !run.names_domain("nsrl_deadbeefjx/_") && !run.names_domain("nsrl_deadbee0_"));
        // The user root, the id and the slashes.
        assert!(run.root_path().as_os_str().len() <= MAX_USER_ROOT_LEN.max("/tmp/nsrl-4294967295".len()) + 10);
        assert!(run.root_path().starts_with(user_root()));
    }

    use std::os::unix::fs::PermissionsExt;

    /// A uid that is not this process's (tests run as root here; nobody is 65534).
    fn another_uid() -> u32 {
        if effective_uid() == 65534 { 65533 } else { 65534 }
    }

    #[test]
    fn the_user_root_is_under_a_fit_runtime_dir_else_in_tmp() {
        let fallback = PathBuf::from(format!("/tmp/nsrl-{}", effective_uid()));
        assert_eq!(user_root_under(None), fallback);
        let runtime = tempfile::tempdir().unwrap();
        std::fs::set_permissions(runtime.path(), std::fs::Permissions::from_mode(0o700)).unwrap();
        assert_eq!(user_root_under(Some(runtime.path().to_path_buf())), runtime.path().join("nsrl"));
        // Open to others, relative, or too long for iceoryx2's socket paths: not used.
        std::fs::set_permissions(runtime.path(), std::fs::Permissions::from_mode(0o755)).unwrap();
        assert_eq!(user_root_under(Some(runtime.path().to_path_buf())), fallback);
        assert_eq!(user_root_under(Some(PathBuf::from("run/user"))), fallback);
        std::fs::set_permissions(runtime.path(), std::fs::Permissions::from_mode(0o700)).unwrap();
        let long = runtime.path().join("a".repeat(MAX_USER_ROOT_LEN));
        DirBuilder::new().mode(0o700).create(&long).unwrap();
        assert_eq!(user_root_under(Some(long)), fallback);
    }

    #[test]
    fn a_missing_user_root_is_made_private() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("nsrl");
        ensure_private_dir(&root).unwrap();
        let meta = std::fs::symlink_metadata(&root).unwrap();
        assert!(meta.is_dir());
        assert_eq!(meta.mode() & 0o777, 0o700);
        assert_eq!(meta.uid(), effective_uid());
        // Taken again as it is.
        ensure_private_dir(&root).unwrap();
        // Its parent must exist: nothing is made above the user root.
        assert!(ensure_private_dir(&dir.path().join("missing/nsrl")).is_err());
    }

    #[test]
    fn a_user_root_open_to_others_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("nsrl");
        std::fs::create_dir(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o777)).unwrap();
        let err = format!("{:#}", ensure_private_dir(&root).unwrap_err());
        assert!(err.contains("mode 777") && !err.contains('\n'), "{err}");
        // Group access alone is too much as well.
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o750)).unwrap();
        assert!(ensure_private_dir(&root).is_err());
    }

    #[test]
    fn a_user_root_of_another_user_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("nsrl");
        std::fs::create_dir(&root).unwrap();
        std::fs::set_permissions(&root, std::fs::Permissions::from_mode(0o700)).unwrap();
        std::os::unix::fs::chown(&root, Some(another_uid()), None).unwrap();
        let err = format!("{:#}", ensure_private_dir(&root).unwrap_err());
        assert!(err.contains(&format!("belongs to uid {}", another_uid())), "{err}");
    }

    #[test]
    fn a_user_root_that_is_a_symlink_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("mine");
        DirBuilder::new().mode(0o700).create(&target).unwrap();
        let root = dir.path().join("nsrl");
        std::os::unix::fs::symlink(&target, &root).unwrap();
        // Even a link to a private directory of this user: the link's owner could be anyone.
        let err = format!("{:#}", ensure_private_dir(&root).unwrap_err());
        assert!(err.contains("symlink"), "{err}");
    }

    #[test]
    fn a_symlink_planted_in_the_user_root_is_removed_never_followed() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path().join("nsrl");
        ensure_private_dir(&root).unwrap();
        let victim = dir.path().join("victim");
        std::fs::create_dir(&victim).unwrap();
        std::fs::write(victim.join("precious"), b"keep me").unwrap();
        let planted = root.join("deadbeef");
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        std::fs::create_dir(root.join("0badcafe")).unwrap();
        let ids = domains_in_user_root(&root).unwrap();
        assert_eq!(ids.into_iter().collect::<Vec<_>>(), vec![Domain { run: RunId(0x0bad_cafe), joined_tag: None }], "a link is no run");
        assert!(std::fs::symlink_metadata(&planted).is_err(), "the link itself is gone");
        assert_eq!(std::fs::read(victim.join("precious")).unwrap(), b"keep me");
        // Removing a run's root path (named with its trailing slash) takes a link, not its target.
        std::os::unix::fs::symlink(&victim, &planted).unwrap();
        remove_root_path(Path::new(&format!("{}/", planted.display()))).unwrap();
        assert!(std::fs::symlink_metadata(&planted).is_err());
        assert_eq!(std::fs::read(victim.join("precious")).unwrap(), b"keep me");
        remove_root_path(&root.join("0badcafe/")).unwrap();
        assert!(!root.join("0badcafe").exists());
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
        assert_eq!(config_root(&from_file), run.root_path());
        check_private_dir(&user_root()).unwrap();
        assert_ne!(iceoryx_config(RunId(1)).unwrap(), from_file);
        // A joined host's domain too.
        let path = write_joined_iceoryx_config(dir.path(), run, "3a").unwrap();
        let joined = Config::from_file(&FilePath::new(path.to_string_lossy().as_bytes()).unwrap()).unwrap();
        assert_eq!(Domain { run, joined_tag: Some("3a".into()) }.config().unwrap(), joined);
    }

    #[test]
    fn user_root_folders_name_runs_and_joined_domains() {
        let run = RunId(0xdead_beef);
        assert_eq!(Domain::from_folder("deadbeef"), Some(Domain { run, joined_tag: None }));
        let joined = Domain::from_folder("deadbeefj3a").unwrap();
        assert_eq!((joined.prefix(), joined.root_path()), (run.joined_prefix("3a"), run.joined_root_path("3a")));
        assert_eq!(joined.to_string(), "joined domain 3a of run deadbeef");
        for other in ["deadbee", "deadbeefj", "deadbeefx3a", "deadbeefj3-a", "xyzxyzxy", "deadbeef_", "deadbeéf"] {
            assert_eq!(Domain::from_folder(other), None, "{other}");
        }
    }

    #[test]
    fn transport_config_validates() {
        TransportConfig::default().validate().unwrap();
        let bad = TransportConfig { peer_timeout_ms: 100, ..TransportConfig::default() };
        assert!(bad.validate().unwrap_err().to_string().contains("peer_timeout_ms"));
        let short_grace = TransportConfig { evolver_grace_ms: 2999, ..TransportConfig::default() };
        assert!(short_grace.validate().unwrap_err().to_string().contains("transport.evolver_grace_ms = 2999"));
        TransportConfig { evolver_grace_ms: 3000, ..TransportConfig::default() }.validate().unwrap();
    }

    #[test]
    fn transport_config_without_the_grace_key_loads_with_the_default() {
        let mut table = toml::Value::try_from(TransportConfig::default()).unwrap();
        table.as_table_mut().unwrap().remove("evolver_grace_ms");
        let loaded: TransportConfig = table.try_into().unwrap();
        assert_eq!(loaded.evolver_grace_ms, DEFAULT_EVOLVER_GRACE_MS);
        assert!(loaded.evolver_grace() >= Duration::from_secs(60));
    }
}
