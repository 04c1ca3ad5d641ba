//! Helpers of the process-level tests: real binaries, real iceoryx2 shared memory,
//! tiny budgets.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::sync::{Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Release binaries sit next to the directory holding this test binary (target/release/deps).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test binary path");
    let dir = exe.parent().and_then(Path::parent).expect("target dir");
    let path = dir.join(name);
    assert!(path.exists(), "{} not built: run `cargo build --release --workspace` (launch/test.sh does)", path.display());
    path
}

pub fn repo_root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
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

impl Run {
    /// An NS-GA run that goes on for all its generations.
    pub fn init(env: &str, seed: u64, generations: u32, sets: &[&str]) -> Run {
        Run::init_algo(env, "ns-ga", seed, generations, sets)
    }

    pub fn init_algo(env: &str, algo: &str, seed: u64, generations: u32, sets: &[&str]) -> Run {
        let dir = tempfile::tempdir().unwrap();
        let mut cmd = Command::new(bin("evolver"));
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

    pub fn sim(&self, sim_id: u32) -> Child {
        Command::new(bin("sim-pool"))
            .args(["serve", "--sim-id", &sim_id.to_string(), "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
    }

    pub fn evolver(&self) -> Child {
        self.evolver_with(&[])
    }

    /// The evolver continuing the run from its checkpoint.
    pub fn resumed_evolver(&self) -> Child {
        self.evolver_with(&["--resume"])
    }

    fn evolver_with(&self, flags: &[&str]) -> Child {
        Command::new(bin("evolver"))
            .arg("run")
            .args(flags)
            .arg("--run-dir")
            .arg(self.path())
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap()
    }

    pub fn metrics(&self) -> Vec<serde_json::Value> {
        std::fs::read_to_string(self.path().join("metrics.jsonl"))
            .unwrap_or_default()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect()
    }

    pub fn archive(&self) -> String {
        std::fs::read_to_string(self.path().join("archive.csv")).unwrap()
    }

    /// Waits until metrics.jsonl has at least `n` lines.
    pub fn wait_generations(&self, n: usize, timeout: Duration) {
        let start = Instant::now();
        while self.metrics().len() < n {
            assert!(start.elapsed() < timeout, "no {n} generations within {timeout:?}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn cleanup(&self) -> Output {
        Command::new(bin("evolver")).args(["cleanup", "--run-dir"]).arg(self.path()).output().unwrap()
    }

    /// Files of this run in /dev/shm.
    pub fn shm_files(&self) -> Vec<String> {
        let prefix = format!("nsrl_{}_", self.id);
        std::fs::read_dir("/dev/shm")
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&prefix))
            .collect()
    }
}

/// Waits for a child with a timeout; kills it on timeout.
pub fn wait_with_timeout(mut child: Child, timeout: Duration) -> Output {
    let start = Instant::now();
    loop {
        if child.try_wait().unwrap().is_some() {
            return child.wait_with_output().unwrap();
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!("process did not finish within {timeout:?}: {}", stderr(&out));
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

pub fn kill(child: &Child, signal: i32) {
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
    pub fn learner(&self, learner_id: u32) -> Child {
        let log = std::fs::File::create(self.learner_log(learner_id)).unwrap();
        Command::new(bin("learner"))
            .args(["serve", "--device", "cpu", "--learner-id", &learner_id.to_string(), "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::piped())
            .stderr(log)
            .spawn()
            .unwrap()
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
    pub fn recorder(&self) -> Child {
        Command::new(bin("recorder"))
            .args(["--chunk-seconds", "0.2", "--run-dir"])
            .arg(self.path())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .unwrap()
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
        let mut cmd = Command::new(repo_root().join("launch/run.sh"));
        cmd.args(args);
        if args.first() != Some(&"--resume") {
            cmd.arg("--run-dir").arg(&self.dir);
        }
        cmd.env("NSRL_SKIP_SETUP", "1").stdin(Stdio::null());
        cmd
    }

    /// Starts run.sh with its stderr (the progress lines) in `LOG` beside the run
    /// directory: a file, not a pipe, so a long run never blocks on a full pipe.
    pub fn spawn(&self, args: &[&str], log: &str) -> Child {
        let stderr = std::fs::File::create(self.tmp.path().join(log)).unwrap();
        self.command(args).stdout(Stdio::null()).stderr(stderr).spawn().unwrap()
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

/// metrics.jsonl of a run directory, a JSON value a line (none before the first generation).
pub fn metrics_of(run_dir: &Path) -> Vec<serde_json::Value> {
    std::fs::read_to_string(run_dir.join("metrics.jsonl")).unwrap_or_default().lines().map(|l| serde_json::from_str(l).unwrap()).collect()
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
    log.split("warmed the replay from ").nth(1)?.split(": ").nth(1)?.split(' ').next()?.parse().ok()
}

/// Whether process `pid` runs: it exists and is no zombie (an orphan that ended may
/// wait a while for its reaper).
pub fn process_runs(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| stat.rsplit(") ").next().is_some_and(|rest| !rest.starts_with('Z')))
}
