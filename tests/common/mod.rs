//! Helpers of the process-level tests: real binaries, real iceoryx2 shared memory,
//! tiny budgets.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard, OnceLock};
use std::time::{Duration, Instant};

/// A workspace binary, from [`bin_dir`].
pub fn bin(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(path.exists(), "{} is not one of the workspace's binaries", path.display());
    path
}

/// Where the workspace's binaries are, built the first time a test of this test binary
/// asks, so that no test runs a stale build: `cargo build --workspace --bins` with
/// the cargo, profile and target directory this test binary was built with. (The
/// root package has no binaries, so `cargo test --test NAME` alone would not build
/// them.) Test binaries run at once queue on cargo's own lock.
pub fn bin_dir() -> &'static Path {
    static BUILT: OnceLock<PathBuf> = OnceLock::new();
    BUILT.get_or_init(build_workspace_bins)
}

fn build_workspace_bins() -> PathBuf {
    // This test binary is TARGET_DIR/PROFILE_DIR/deps/NAME-HASH.
    let exe = std::env::current_exe().expect("test binary path");
    let profile_dir = exe.parent().and_then(Path::parent).expect("the profile's directory").to_path_buf();
    let target_dir = profile_dir.parent().expect("the target directory");
    let dir_name = profile_dir.file_name().and_then(|n| n.to_str()).expect("a profile directory name");
    // Cargo puts the dev profile in `debug`; every other profile in a directory of its name.
    let profile = if dir_name == "debug" { "dev" } else { dir_name };
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let out = Command::new(&cargo)
        .args(["build", "--workspace", "--bins", "--quiet", "--profile", profile])
        .env("CARGO_TARGET_DIR", target_dir)
        .current_dir(repo_root())
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", cargo.to_string_lossy()));
    assert!(out.status.success(), "building the binaries these tests run failed (cargo build --workspace --bins --profile {profile}):\n{}", stderr(&out));
    profile_dir
}

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The Python of the project's one venv (launch/load_run.py, tests/foxglove_check.py):
/// launch/setup.sh makes it from launch/python-requirements.txt, and is its only
/// maker, since tests that run at once share it.
pub fn venv_python() -> PathBuf {
    let python = repo_root().join(".deps/py/bin/python");
    assert!(python.exists(), "{} is missing: run launch/setup.sh (launch/test.sh does)", python.display());
    python
}

/// Where the launch/ scripts take their binaries from.
const SCRIPTS_BIN_DIR: &str = "target/release";

/// `launch/SCRIPT`, with setup skipped (its build is [`bin_dir`]'s). The scripts run
/// the binaries in ROOT/target/release: built anywhere else (CARGO_TARGET_DIR,
/// another profile), the tests would run stale ones through them, so that is refused.
pub fn launch(script: &str) -> Command {
    let scripts_run = repo_root().join(SCRIPTS_BIN_DIR);
    let same = |a: &Path, b: &Path| a.canonicalize().ok().is_some_and(|a| b.canonicalize().is_ok_and(|b| a == b));
    assert!(
        same(bin_dir(), &scripts_run),
        "launch/{script} runs the binaries in {}, but these tests were built in {}: run them with --release and the default target directory (launch/test.sh does)",
        scripts_run.display(),
        bin_dir().display()
    );
    let mut cmd = Command::new(repo_root().join("launch").join(script));
    cmd.env("NSRL_SKIP_SETUP", "1");
    // The stop signals' default actions, as a terminal's shell gives them, whatever
    // these tests run under: a background job or nohup starts them ignored, bash
    // cannot trap a signal ignored on entry, and the script would never stop its run.
    // SAFETY: signal(2) is async-signal-safe, all a pre_exec hook may call.
    unsafe {
        std::os::unix::process::CommandExt::pre_exec(&mut cmd, || {
            for sig in [libc::SIGINT, libc::SIGTERM, libc::SIGHUP] {
                libc::signal(sig, libc::SIG_DFL);
            }
            Ok(())
        });
    }
    cmd
}

/// Process-level tests each start several processes; on a 2-core machine they run one at a time.
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

pub fn stderr(out: &Output) -> String {
    String::from_utf8_lossy(&out.stderr).into_owned()
}

/// An initialised run directory.
pub struct Run {
    pub dir: tempfile::TempDir,
    pub id: String,
}

/// Settings that keep a test run small and quick to notice a dead sim.
pub const TINY: &[&str] = &["ga.population=8", "ga.elites=2", "rl.k=3", "transport.peer_timeout_ms=1000", "transport.heartbeat_ms=100"];

/// A peer timeout no stall of a loaded machine reaches.
pub const STEADY_PEER_TIMEOUT: &str = "transport.peer_timeout_ms=60000";

/// TINY with [`STEADY_PEER_TIMEOUT`], for runs that kill no worker and count slabs
/// or jobs exactly: under TINY's 1 s, a sim stalled that long is taken for dead and
/// its job runs twice.
pub fn steady() -> Vec<&'static str> {
    TINY.iter().map(|s| if s.starts_with("transport.peer_timeout_ms=") { STEADY_PEER_TIMEOUT } else { s }).collect()
}

/// Where the run transport puts this user's root (see ARCHITECTURE.md, Processes).
pub const RUNTIME_DIR_VAR: &str = "XDG_RUNTIME_DIR";

/// `run.generations` of a run a test stops itself (SIGTERM) once it has seen what it
/// waits for: how many generations that takes depends on the machine.
pub const UNTIL_STOPPED: u32 = 100_000;

impl Run {
    /// An NS-GA run that goes on for all its generations.
    pub fn init(env: &str, seed: u64, generations: u32, sets: &[&str]) -> Run {
        Run::init_algo(env, "ns-ga", seed, generations, sets)
    }

    pub fn init_algo(env: &str, algo: &str, seed: u64, generations: u32, sets: &[&str]) -> Run {
        Run::init_with(env, algo, seed, generations, sets, None)
    }

    /// An NS-GA run rooted under `runtime_dir` (as `$XDG_RUNTIME_DIR`, a private
    /// directory): in a user root of its own, which no stale-run sweep of another
    /// session of this user (run.sh's start-up) reaches.
    pub fn init_rooted_in(runtime_dir: &Path, env: &str, seed: u64, generations: u32, sets: &[&str]) -> Run {
        Run::init_with(env, "ns-ga", seed, generations, sets, Some(runtime_dir))
    }

    fn init_with(env: &str, algo: &str, seed: u64, generations: u32, sets: &[&str], runtime_dir: Option<&Path>) -> Run {
        let dir = tempfile::tempdir().unwrap();
        let mut cmd = Command::new(bin("evolver"));
        if let Some(runtime_dir) = runtime_dir {
            cmd.env(RUNTIME_DIR_VAR, runtime_dir);
        }
        cmd.args(["init", "--run-dir"]).arg(dir.path()).args(["--env", env, "--algo", algo, "--no-stop-at-goal"]);
        cmd.args(["--seed", &seed.to_string(), "--generations", &generations.to_string()]);
        for s in sets {
            cmd.args(["--set", s]);
        }
        let out = cmd.output().unwrap();
        assert!(out.status.success(), "init: {}", stderr(&out));
        let id = String::from_utf8(out.stdout).unwrap().trim().to_string();
        assert_eq!(id.len(), 8, "{id}");
        Run { dir, id }
    }

    pub fn path(&self) -> &Path {
        self.dir.path()
    }

    pub fn sim(&self, sim_id: u32) -> Started {
        Command::new(bin("sim-pool"))
            .args(["serve", "--sim-id", &sim_id.to_string(), "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .start()
    }

    pub fn evolver(&self) -> Started {
        self.evolver_with(&[])
    }

    /// The evolver continuing the run from its checkpoint.
    pub fn resumed_evolver(&self) -> Started {
        self.evolver_with(&["--resume"])
    }

    fn evolver_with(&self, flags: &[&str]) -> Started {
        Command::new(bin("evolver"))
            .arg("run")
            .args(flags)
            .arg("--run-dir")
            .arg(self.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .start()
    }

    pub fn metrics(&self) -> Vec<serde_json::Value> {
        metrics_of(self.path())
    }

    pub fn archive(&self) -> String {
        std::fs::read_to_string(self.path().join("archive.csv")).unwrap()
    }

    /// Waits until metrics.jsonl has at least `n` lines.
    pub fn wait_generations(&self, n: usize, timeout: Duration) {
        wait_metrics(self.path(), &format!("{n} generations"), timeout, |m| m.len() >= n);
    }

    pub fn cleanup(&self) -> Output {
        Command::new(bin("evolver")).args(["cleanup", "--run-dir"]).arg(self.path()).output().unwrap()
    }

    /// Files of this run in /dev/shm.
    pub fn shm_files(&self) -> Vec<String> {
        shm_with_prefix(&format!("nsrl_{}_", self.id))
    }
}

/// Files in /dev/shm whose names start with `prefix`.
pub fn shm_with_prefix(prefix: &str) -> Vec<String> {
    std::fs::read_dir("/dev/shm").unwrap().filter_map(Result::ok).map(|e| e.file_name().to_string_lossy().into_owned()).filter(|n| n.starts_with(prefix)).collect()
}

/// A run directory's metrics.jsonl lines (none before the first generation).
pub fn metrics_of(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
}

/// How often the wait_* helpers look again.
const POLL: Duration = Duration::from_millis(50);

/// Waits until the run's metrics lines satisfy `done`; returns them.
pub fn wait_metrics(run_dir: &Path, what: &str, timeout: Duration, mut done: impl FnMut(&[serde_json::Value]) -> bool) -> Vec<serde_json::Value> {
    let start = Instant::now();
    loop {
        let metrics = metrics_of(run_dir);
        if done(&metrics) {
            return metrics;
        }
        assert!(start.elapsed() < timeout, "no {what} in {} within {timeout:?}: {metrics:?}", run_dir.join("metrics.jsonl").display());
        std::thread::sleep(POLL);
    }
}

/// Slabs `replay --check` finds in a recording (one being written too: what its
/// finished chunks hold); None while it is not readable yet.
pub fn recorded_slabs(recording: &Path) -> Option<u64> {
    let out = Command::new(bin("replay")).arg(recording).arg("--check").output().unwrap();
    out.status.success().then(|| last_json_line(&out)["slabs"].as_u64().expect("slabs in the report"))
}

/// Waits until a recording's finished chunks hold at least `n` slabs; returns how many.
pub fn wait_recorded_slabs(recording: &Path, n: u64, timeout: Duration) -> u64 {
    let start = Instant::now();
    loop {
        match recorded_slabs(recording) {
            Some(seen) if seen >= n => return seen,
            seen => assert!(start.elapsed() < timeout, "{} holds {seen:?} slabs, not {n}, after {timeout:?}", recording.display()),
        }
        std::thread::sleep(POLL);
    }
}

/// MCAP's framing: a record is an opcode, a little-endian u64 length and its body.
pub const MCAP_RECORD_PREFIX: usize = 9;
pub const MCAP_MAGIC_LEN: usize = 8;
pub const MCAP_OP_DATA_END: u8 = 0x0f;
pub const MCAP_OP_CHUNK: u8 = 0x06;

/// A recording's whole top-level records before its DataEnd, walked from the
/// magic: (offset, opcode, body length). The walk stops at a record that does not
/// fit in the file, where a killed writer stopped.
pub fn mcap_records(bytes: &[u8]) -> Vec<(usize, u8, u64)> {
    let mut records = Vec::new();
    let mut at = MCAP_MAGIC_LEN;
    while at + MCAP_RECORD_PREFIX <= bytes.len() && bytes[at] != MCAP_OP_DATA_END {
        let len = u64::from_le_bytes(bytes[at + 1..at + MCAP_RECORD_PREFIX].try_into().unwrap());
        if len > (bytes.len() - at - MCAP_RECORD_PREFIX) as u64 {
            break;
        }
        records.push((at, bytes[at], len));
        at += MCAP_RECORD_PREFIX + len as usize;
    }
    records
}

/// Where the last of [`mcap_records`] ends: all a cut or unclosed recording holds whole.
pub fn mcap_whole_records_end(bytes: &[u8]) -> usize {
    mcap_records(bytes).last().map_or(MCAP_MAGIC_LEN, |&(at, _, len)| at + MCAP_RECORD_PREFIX + len as usize)
}

/// A process a test started, leading a process group of its own. Dropped before it was
/// waited for to the end (its test panicked, or ended without waiting), the whole group
/// is stopped (SIGTERM, then SIGKILL after [`STOP_GRACE`]): a failing test leaves no
/// launch script, sim or learner running into the tests after it.
/// [`Started::wait_with_output`] hands the group over as it is, so a test can still
/// check that a script cleaned up after itself.
pub struct Started {
    child: Option<Child>,
}

/// [`Command::spawn`] as a [`Started`].
pub trait Start {
    fn start(&mut self) -> Started;
}

impl Start for Command {
    fn start(&mut self) -> Started {
        let child = std::os::unix::process::CommandExt::process_group(self, 0).spawn().unwrap_or_else(|e| panic!("cannot start {:?}: {e}", self.get_program()));
        Started { child: Some(child) }
    }
}

impl Started {
    pub fn wait_with_output(mut self) -> std::io::Result<Output> {
        self.child.take().expect("a started child until dropped").wait_with_output()
    }
}

impl std::ops::Deref for Started {
    type Target = Child;
    fn deref(&self) -> &Child {
        self.child.as_ref().expect("a started child until dropped")
    }
}

impl std::ops::DerefMut for Started {
    fn deref_mut(&mut self) -> &mut Child {
        self.child.as_mut().expect("a started child until dropped")
    }
}

/// How long a dropped [`Started`]'s group has after SIGTERM to stop by itself (a launch
/// script stops its processes, and they remove their shared memory) before SIGKILL.
const STOP_GRACE: Duration = Duration::from_secs(10);

impl Drop for Started {
    fn drop(&mut self) {
        if let Some(mut child) = self.child.take() {
            signal_group(&child, libc::SIGTERM);
            let asked = Instant::now();
            // Until every member has gone (the leader reaped as it ends), or the grace is over.
            while asked.elapsed() < STOP_GRACE {
                let _ = child.try_wait();
                if !signal_group(&child, 0) {
                    break;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            signal_group(&child, libc::SIGKILL);
            let _ = child.wait();
        }
    }
}

/// `signal` (0: none, only the question) to the process group `child` leads
/// ([`Start::start`] gives it one): whether the group still had a member. ESRCH,
/// nothing of it left, is the usual answer after a test that passed.
fn signal_group(child: &Child, signal: i32) -> bool {
    // SAFETY: plain kill(2); no memory is involved.
    unsafe { libc::kill(-(child.id() as i32), signal) == 0 }
}

/// Waits for a child with a timeout; kills it on timeout.
pub fn wait_with_timeout(mut child: Started, timeout: Duration) -> Output {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if start.elapsed() > timeout {
            // SIGTERM first: a launch script stops and cleans up the processes it
            // started (SIGKILL would leave them running past the test). A child not
            // yet waited for is still there to signal, even if it has just ended.
            kill(&child, libc::SIGTERM);
            let grace = Instant::now();
            while child.try_wait().unwrap().is_none() && grace.elapsed() < Duration::from_secs(15) {
                std::thread::sleep(Duration::from_millis(50));
            }
            // Then the whole group, with what the script did not stop in time.
            signal_group(&child, libc::SIGKILL);
            let out = child.wait_with_output().unwrap();
            panic!("process did not finish within {timeout:?}: {}", stderr(&out));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn kill(child: &Started, signal: i32) {
    // SAFETY: plain kill(2) on a child we started.
    let rc = unsafe { libc::kill(child.id() as i32, signal) };
    assert_eq!(rc, 0, "kill failed");
}

/// Rows of archive.csv after the header.
pub fn archive_rows(archive: &str) -> usize {
    archive.lines().count() - 1
}

impl Run {
    /// A learner on CPU. Its stdout (the summary line it prints when it stops) is
    /// piped; its stderr goes to [`Run::learner_log`].
    pub fn learner(&self, learner_id: u32) -> Started {
        let log = std::fs::File::create(self.learner_log(learner_id)).unwrap();
        Command::new(bin("learner"))
            .args(["serve", "--device", "cpu", "--learner-id", &learner_id.to_string(), "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::piped())
            .stderr(log)
            .start()
    }

    pub fn learner_log(&self, learner_id: u32) -> PathBuf {
        self.path().join(format!("learner-{learner_id}.log"))
    }
}

/// Waits until the file at `path` contains `needle`; returns the file's text.
pub fn wait_for_text(path: &Path, needle: &str, timeout: Duration) -> String {
    let start = Instant::now();
    loop {
        let text = std::fs::read_to_string(path).unwrap_or_default();
        if text.contains(needle) {
            return text;
        }
        assert!(start.elapsed() < timeout, "no {needle:?} in {} within {timeout:?}: {text}", path.display());
        std::thread::sleep(Duration::from_millis(20));
    }
}

impl Run {
    /// The run's recorder, finishing a chunk every 0.2 s (the recording on disk is
    /// never far behind); output discarded.
    pub fn recorder(&self) -> Started {
        Command::new(bin("recorder"))
            .args(["--chunk-seconds", "0.2", "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .start()
    }
}

/// The last line of a process's stdout as JSON (a learner's summary).
pub fn last_json_line(out: &Output) -> serde_json::Value {
    let stdout = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(stdout.lines().last().unwrap_or_default()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

/// The iceoryx2 root path a run directory's iceoryx2.toml names.
pub fn iceoryx_root(run_dir: &Path) -> PathBuf {
    let text = std::fs::read_to_string(run_dir.join("iceoryx2.toml")).unwrap();
    let root = text.lines().find_map(|l| l.strip_prefix("root-path = ")).expect("root-path in iceoryx2.toml").trim_matches('"');
    assert!(!root.is_empty());
    PathBuf::from(root)
}

// Runs started the way a user starts them, through `launch/run.sh` (tests/presets.rs,
// resume_kill.rs, attach.rs, results.rs, set.rs).

/// One run directory `run` that `launch/run.sh` makes, in a temporary folder that
/// also holds what the scripts print (`*.log` beside it).
pub struct ShRun {
    tmp: tempfile::TempDir,
    dir: PathBuf,
}

impl Default for ShRun {
    fn default() -> ShRun {
        ShRun::new()
    }
}

impl ShRun {
    pub fn new() -> ShRun {
        let tmp = tempfile::tempdir().unwrap();
        let dir = tmp.path().join("run");
        ShRun { tmp, dir }
    }

    pub fn path(&self) -> &Path {
        &self.dir
    }

    pub fn path_str(&self) -> &str {
        self.dir.to_str().expect("temp paths are UTF-8")
    }

    /// The folder the run directory is made in.
    pub fn parent(&self) -> &Path {
        self.tmp.path()
    }

    /// `launch/run.sh ARGS...` with the release binaries already built; a new run
    /// (not `--resume`) gets `--run-dir` this run's directory. Stdout and stderr are
    /// the caller's to set.
    pub fn command(&self, args: &[&str]) -> Command {
        let mut cmd = launch("run.sh");
        cmd.args(args);
        if args.first() != Some(&"--resume") {
            cmd.arg("--run-dir").arg(&self.dir);
        }
        cmd.env("NSRL_SKIP_SETUP", "1").stdin(Stdio::null());
        cmd
    }

    /// Starts run.sh with its stderr (the progress lines) in `LOG` beside the run
    /// directory: a file, not a pipe, so a long run never blocks on a full pipe.
    pub fn spawn(&self, args: &[&str], log: &str) -> Started {
        let stderr = std::fs::File::create(self.tmp.path().join(log)).unwrap();
        self.command(args).stdout(Stdio::null()).stderr(stderr).start()
    }

    /// What run.sh printed on stderr into `log`.
    pub fn log(&self, log: &str) -> String {
        std::fs::read_to_string(self.tmp.path().join(log)).unwrap_or_default()
    }

    /// Runs run.sh to its end: its exit code and stderr.
    pub fn run(&self, args: &[&str], log: &str, timeout: Duration) -> (Option<i32>, String) {
        let out = wait_with_timeout(self.spawn(args, log), timeout);
        (out.status.code(), self.log(log))
    }

    pub fn metrics(&self) -> Vec<serde_json::Value> {
        metrics_of(&self.dir)
    }

    pub fn archive(&self) -> String {
        std::fs::read_to_string(self.dir.join("archive.csv")).unwrap()
    }

    /// The run's config.toml, read and checked by the project's own loader.
    pub fn config(&self) -> shared::config::RunConfig {
        shared::config::RunConfig::load(&self.dir).unwrap()
    }

    /// A process's log in RUN_DIR/logs/.
    pub fn process_log(&self, name: &str) -> String {
        std::fs::read_to_string(self.dir.join("logs").join(name)).unwrap_or_default()
    }

    /// Waits until metrics.jsonl satisfies `done`; returns its lines.
    pub fn wait_metrics(&self, what: &str, timeout: Duration, mut done: impl FnMut(&[serde_json::Value]) -> bool) -> Vec<serde_json::Value> {
        let start = Instant::now();
        loop {
            let metrics = self.metrics();
            if done(&metrics) {
                return metrics;
            }
            assert!(start.elapsed() < timeout, "no {what} in metrics.jsonl within {timeout:?}: {metrics:?}");
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Nothing of the run is left: no process names its directory, and the run's
    /// shared memory is gone (a cleanup after run.sh's own finds nothing to remove).
    pub fn assert_gone(&self) {
        let alive = Command::new("pgrep").arg("-f").arg(&self.dir).output().unwrap();
        assert!(alive.stdout.is_empty(), "processes of the run outlived run.sh: {}", String::from_utf8_lossy(&alive.stdout));
        let out = Command::new(bin("evolver")).args(["cleanup", "--run-dir"]).arg(&self.dir).output().unwrap();
        assert!(out.status.success(), "{}", stderr(&out));
        assert!(stderr(&out).contains("removed 0 leftover file(s)"), "run.sh left shared memory: {}", stderr(&out));
    }
}

/// The `generation` of each metrics line.
pub fn generations_in(metrics: &[serde_json::Value]) -> Vec<u64> {
    metrics.iter().map(|m| m["generation"].as_u64().unwrap()).collect()
}

/// `["--set", a, "--set", b, ...]`.
pub fn set_flags<'a>(sets: &[&'a str]) -> Vec<&'a str> {
    sets.iter().flat_map(|s| ["--set", *s]).collect()
}

/// The summary a learner prints when it stops: the last line of its log that is a
/// JSON object (run.sh and attach-learner.sh send its stdout and stderr there).
pub fn learner_summary(log: &str) -> Option<serde_json::Value> {
    log.lines().rev().find_map(|l| serde_json::from_str::<serde_json::Value>(l).ok().filter(|v| v.is_object()))
}

/// The slabs a learner's log says it warmed its replay with from the recordings
/// ("warmed the replay from N recording(s): S slabs, T transitions").
pub fn warmed_slabs(log: &str) -> Option<u64> {
    // The last session's: run.sh appends each session to the same log.
    log.rsplit_once("warmed the replay from ")?.1.split(": ").nth(1)?.split(' ').next()?.parse().ok()
}

/// Whether process `pid` runs: it exists and is no zombie (an orphan that ended may
/// wait a while for its reaper).
pub fn process_runs(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| stat.rsplit(") ").next().is_some_and(|rest| !rest.starts_with('Z')))
}

/// The run's evolver, by the pid in RUN_DIR/evolver.lock (checked to be an evolver
/// on this run directory before anything is sent to it).
pub fn evolver_pid(run_dir: &Path) -> i32 {
    let pid: i32 = std::fs::read_to_string(run_dir.join("evolver.lock")).unwrap().trim().parse().unwrap();
    let cmdline = std::fs::read(format!("/proc/{pid}/cmdline")).unwrap_or_default();
    let cmdline = String::from_utf8_lossy(&cmdline).replace('\0', " ");
    assert!(cmdline.contains("evolver run") && cmdline.contains(run_dir.to_str().unwrap()), "pid {pid} is not the run's evolver: {cmdline}");
    pid
}

/// Ctrl-C to a run.sh while its evolver is held still (SIGSTOP, then SIGCONT once
/// run.sh has the SIGINT): the run stops in the generation it was in when the test
/// looked, however short the generations are.
pub fn interrupt_in_this_generation(run_sh: &Started, run_dir: &Path) {
    let evolver = evolver_pid(run_dir);
    signal(evolver, libc::SIGSTOP);
    kill(run_sh, libc::SIGINT);
    signal(evolver, libc::SIGCONT);
}

/// kill(2) of a process (or, negative, a process group) a test started.
pub fn signal(pid: i32, sig: i32) {
    // SAFETY: plain kill(2); no memory is involved.
    assert_eq!(unsafe { libc::kill(pid, sig) }, 0, "kill({pid}, {sig})");
}

/// Which sims ran what: a matter of timing too, where two runs of one search differ
/// beside the measured keys.
pub const SIM_KEYS: [&str; 2] = ["sims", "sim_episodes"];

/// A metrics line without its measured keys (`shared::run_dir::MEASURED_KEYS`) and
/// the keys in `also`: what two runs of one search share.
pub fn unmeasured(m: &serde_json::Value, also: &[&str]) -> serde_json::Value {
    let mut m = m.clone();
    let fields = m.as_object_mut().expect("a metrics line is an object");
    for key in shared::run_dir::MEASURED_KEYS.iter().chain(also) {
        fields.remove(*key);
    }
    m
}
