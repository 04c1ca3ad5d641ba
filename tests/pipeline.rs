//! The process pipeline: sims and the evolver over real iceoryx2 shared memory.

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use crate::common::*;

const GENERATIONS: u32 = 3;
const POPULATION: u64 = 8;
const TIMEOUT: Duration = Duration::from_secs(120);

fn last(run: &Run) -> serde_json::Value {
    run.metrics().last().cloned().expect("metrics")
}

/// The counts every complete run must show: each job's result accepted exactly once.
fn assert_complete(run: &Run, generations: u32) {
    let metrics = run.metrics();
    assert_eq!(metrics.len(), generations as usize);
    for (g, m) in metrics.iter().enumerate() {
        assert_eq!(m["generation"], g as u64);
        assert_eq!(m["episodes"], (g as u64 + 1) * POPULATION, "{m}");
        let per_sim: u64 = m["sim_episodes"].as_object().unwrap().values().map(|v| v.as_u64().unwrap()).sum();
        assert_eq!(per_sim, POPULATION, "generation {g}: {m}");
    }
    assert_eq!(archive_rows(&run.archive()), generations as usize * POPULATION as usize);
}

#[test]
fn two_sims_complete_every_job_once() {
    let _serial = serial();
    // No sim is taken for dead: no job runs twice.
    let run = Run::init("ant-maze", 3, GENERATIONS, &steady());
    let sims = [run.sim(0), run.sim(1)];
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    for sim in sims {
        let out = wait_with_timeout(sim, TIMEOUT);
        assert!(out.status.success(), "sim did not leave cleanly");
    }
    assert_complete(&run, GENERATIONS);
    let m = last(&run);
    assert_eq!(m["duplicate_results"], 0);
    assert_eq!(m["lost_slabs"], 0);
    // Both sims took work.
    let busy: Vec<String> = run.metrics().iter().flat_map(|m| m["sim_episodes"].as_object().unwrap().keys().cloned().collect::<Vec<_>>()).collect();
    assert!(busy.contains(&"0".to_string()) && busy.contains(&"1".to_string()), "{busy:?}");
    // The result line on stdout agrees.
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(result["episodes"], GENERATIONS as u64 * POPULATION);
    assert!(run.cleanup().status.success());
    assert!(run.shm_files().is_empty(), "{:?}", run.shm_files());
}

/// Mean seconds of one episode on one sim in the last generation of a finished run.
fn episode_seconds(run: &Run) -> f64 {
    last(run)["sim_s"].as_f64().unwrap() / POPULATION as f64
}

/// Peer timeouts per episode in the test below: its episodes outlast the timeout
/// this many times over on whatever machine runs it.
const TIMEOUTS_PER_EPISODE: f64 = 4.0;
/// Heartbeats per peer timeout (more than the two the config requires).
const BEATS_PER_TIMEOUT: u64 = 4;
/// The config's least heartbeat (transport.heartbeat_ms).
const MIN_HEARTBEAT_MS: u64 = 10;

#[test]
fn a_sim_whose_episodes_outlast_the_peer_timeout_is_not_taken_for_dead() {
    let _serial = serial();
    // This machine's Ant-Fall episode time, from a run that cannot take its sim
    // for dead (its second generation: the sim attached and warm).
    let probe = Run::init("ant-fall", 5, 2, &steady());
    let sim = probe.sim(0);
    assert!(wait_with_timeout(probe.evolver(), TIMEOUT).status.success());
    wait_with_timeout(sim, TIMEOUT);
    let probe_episode_ms = episode_seconds(&probe) * 1000.0;
    // A peer timeout a fraction of that: only the beats a sim sends during its
    // episodes can keep it alive.
    let heartbeat_ms = ((probe_episode_ms / TIMEOUTS_PER_EPISODE) as u64 / BEATS_PER_TIMEOUT).max(MIN_HEARTBEAT_MS);
    let peer_timeout_ms = heartbeat_ms * BEATS_PER_TIMEOUT;
    let (heartbeat, peer_timeout) = (format!("transport.heartbeat_ms={heartbeat_ms}"), format!("transport.peer_timeout_ms={peer_timeout_ms}"));
    let sets = ["ga.population=8", "ga.elites=2", "rl.k=3", &heartbeat, &peer_timeout];
    let generations = 2;
    let run = Run::init("ant-fall", 5, generations, &sets);
    let sim = run.sim(0);
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(wait_with_timeout(sim, TIMEOUT).status.success());
    assert_complete(&run, generations);
    let episode_ms = episode_seconds(&run) * 1000.0;
    assert!(
        episode_ms > peer_timeout_ms as f64,
        "episodes took {episode_ms:.0} ms (the probe's {probe_episode_ms:.0} ms), no longer than the {peer_timeout_ms} ms peer timeout: the test shows nothing"
    );
    // A sim taken for dead has its jobs re-issued: every job, were it silent during
    // its episodes. A stall of the machine now and then may cost one or two.
    let jobs = u64::from(generations) * POPULATION;
    let reissued = last(&run)["reissued_jobs"].as_u64().unwrap();
    assert!(reissued < jobs / 2, "{reissued} of {jobs} jobs re-issued: {}", last(&run));
}

/// TINY, with a dead sim noticed after 5 s: longer than a generation's tail.
const NOTICED_IN_5_S: &[&str] = &["ga.population=8", "ga.elites=2", "rl.k=3", "transport.peer_timeout_ms=5000", "transport.heartbeat_ms=100"];

#[test]
fn kill_9_of_a_sim_mid_run_loses_nothing() {
    let _serial = serial();
    // Reference: the same run, undisturbed, on one sim.
    let reference = Run::init("ant-maze", 5, GENERATIONS + 1, NOTICED_IN_5_S);
    let sim = reference.sim(0);
    assert!(wait_with_timeout(reference.evolver(), TIMEOUT).status.success());
    wait_with_timeout(sim, TIMEOUT);

    let run = Run::init("ant-maze", 5, GENERATIONS + 1, NOTICED_IN_5_S);
    let victim = run.sim(0);
    let survivor = run.sim(1);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    // Killed while it holds jobs or before the evolver notices (5 s): generation 1's
    // jobs went to both sims as generation 0 ended, and until the peer timeout the
    // dead sim is given its share of any generation that starts.
    kill(&victim, libc::SIGKILL);
    assert!(run.metrics().len() < GENERATIONS as usize + 1, "the run ended before the kill");
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(survivor, TIMEOUT);
    wait_with_timeout(victim, TIMEOUT);
    assert_complete(&run, GENERATIONS + 1);
    assert!(last(&run)["reissued_jobs"].as_u64().unwrap() >= 1, "{}", last(&run));
    assert!(stderr(&out).contains("sim 0 left"), "{}", stderr(&out));
    // Which sim ran an episode does not change the search.
    assert_eq!(run.archive(), reference.archive());
    // The killed sim's shared memory is cleaned.
    assert!(run.cleanup().status.success());
    assert!(run.shm_files().is_empty(), "{:?}", run.shm_files());
}

/// What the evolver says when a slab of another run reaches it (evolver/tests/bad_peers.rs shows it does).
const FOREIGN_SLABS_SAID: &str = "slabs of another run are counted (foreign_slabs) and ignored";

#[test]
fn two_runs_side_by_side_do_not_interfere() {
    let _serial = serial();
    let a = Run::init("ant-maze", 9, GENERATIONS, &steady());
    let b = Run::init("ant-maze", 9, GENERATIONS, &steady());
    assert_ne!(a.id, b.id);
    let sims = [a.sim(0), b.sim(0)];
    let (ea, eb) = (a.evolver(), b.evolver());
    let (oa, ob) = (wait_with_timeout(ea, TIMEOUT), wait_with_timeout(eb, TIMEOUT));
    assert!(oa.status.success() && ob.status.success(), "{} {}", stderr(&oa), stderr(&ob));
    for sim in sims {
        wait_with_timeout(sim, TIMEOUT);
    }
    // Their sims were busy at the same time, each publishing as sim 0: had the
    // namespaces leaked, each evolver would have seen the other's slabs.
    for (run, out) in [(&a, &oa), (&b, &ob)] {
        assert_complete(run, GENERATIONS);
        assert!(!stderr(out).contains(FOREIGN_SLABS_SAID), "a run saw the other's slabs: {}", stderr(out));
        assert!(run.cleanup().status.success());
    }
    // Same seed, same config: same search, though each had its own sim.
    assert_eq!(a.archive(), b.archive());
}

#[test]
fn a_sim_started_mid_run_takes_work() {
    let _serial = serial();
    let run = Run::init("ant-maze", 4, UNTIL_STOPPED, TINY);
    let first = run.sim(0);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    let late = run.sim(7);
    let metrics = wait_metrics(run.path(), "episode of sim 7", TIMEOUT, |m| m.iter().any(|m| m["sim_episodes"].get("7").is_some()));
    assert!(metrics[0]["sim_episodes"].get("7").is_none());
    kill(&evolver, libc::SIGTERM);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    wait_with_timeout(first, TIMEOUT);
    wait_with_timeout(late, TIMEOUT);
    assert!(run.cleanup().status.success());
}

/// run.sh end to end: a clean finish and a SIGTERM both leave nothing behind.
#[test]
fn run_sh_leaves_nothing_in_shared_memory() {
    let _serial = serial();
    let dirs = tempfile::tempdir().unwrap();
    let run_sh = |name: &str, generations: &str| {
        launch("run.sh")
            .args(["ant-maze", "--algo", "ns-ga", "--sims", "2", "--no-record", "--generations", generations])
            .args(["--set", "ga.population=6", "--set", "ga.elites=1", "--set", "rl.k=1", "--set", "run.stop_at_goal=false"])
            .arg("--run-dir")
            .arg(dirs.path().join(name))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .start()
    };
    let run_id = |name: &str| {
        let text = std::fs::read_to_string(dirs.path().join(name).join("config.toml")).unwrap();
        text.lines().find_map(|l| l.strip_prefix("run_id = ")).unwrap().trim_matches('"').to_string()
    };
    let shm_of = |id: &str| shm_with_prefix(&format!("nsrl_{id}_")).len();

    let out = wait_with_timeout(run_sh("done", "2"), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    let id = run_id("done");
    assert_eq!(shm_of(&id), 0);
    let root = iceoryx_root(&dirs.path().join("done"));
    assert!(root.parent().is_some_and(Path::exists), "the user root stays, {} goes", root.display());
    assert!(!root.exists(), "{} is left", root.display());

    let child = run_sh("stopped", "1000");
    wait_metrics(&dirs.path().join("stopped"), "generation", TIMEOUT, |m| !m.is_empty());
    kill(&child, libc::SIGTERM);
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let id = run_id("stopped");
    assert_eq!(shm_of(&id), 0);
    let alive = Command::new("pgrep").args(["-f", dirs.path().join("stopped").to_str().unwrap()]).output().unwrap();
    assert!(alive.stdout.is_empty(), "processes of the run are still alive: {}", String::from_utf8_lossy(&alive.stdout));
}

/// A joined host's domain of `run` (launch/join.sh's layout: prefix `nsrl_<id>j<tag>_`,
/// root `<id>j<tag>/` beside the run's), left by a sim SIGKILLed in it.
struct JoinedDomain {
    prefix: String,
    root: std::path::PathBuf,
    _dir: tempfile::TempDir,
}

fn crashed_joined_domain(runtime_dir: &Path, run: &Run) -> JoinedDomain {
    let dir = tempfile::tempdir().unwrap();
    let run_root = iceoryx_root(run.path());
    let root = run_root.parent().unwrap().join(format!("{}j7", run.id));
    let prefix = format!("nsrl_{}j7_", run.id);
    std::fs::copy(run.path().join("config.toml"), dir.path().join("config.toml")).unwrap();
    std::fs::write(dir.path().join("iceoryx2.toml"), format!("[global]\nroot-path = \"{}/\"\nprefix = \"{prefix}\"\n", root.display())).unwrap();
    let sim = Command::new(bin("sim-pool"))
        .args(["serve", "--sim-id", "1", "--run-dir"])
        .arg(dir.path())
        .env(RUNTIME_DIR_VAR, runtime_dir)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::null())
        .start();
    let deadline = std::time::Instant::now() + TIMEOUT;
    while shm_with_prefix(&prefix).is_empty() {
        assert!(std::time::Instant::now() < deadline, "the joined sim made no shared memory");
        std::thread::sleep(Duration::from_millis(50));
    }
    kill(&sim, libc::SIGKILL);
    let _ = wait_with_timeout(sim, TIMEOUT);
    assert!(root.exists());
    JoinedDomain { prefix, root, _dir: dir }
}

/// A crashed run (every process SIGKILLed) leaves shared memory; the next run.sh's
/// start-up sweep (`evolver cleanup --stale`) removes it, and leaves live runs alone.
#[test]
fn stale_shared_memory_of_a_crashed_run_is_swept() {
    let _serial = serial();
    // This user's other sessions sweep their user root too: this test's is its own.
    let runtime_dir = tempfile::tempdir().unwrap();
    let crashed = Run::init_rooted_in(runtime_dir.path(), "ant-maze", 1, UNTIL_STOPPED, TINY);
    let sim = crashed.sim(0);
    let evolver = crashed.evolver();
    crashed.wait_generations(1, TIMEOUT);
    kill(&evolver, libc::SIGKILL);
    kill(&sim, libc::SIGKILL);
    let _ = wait_with_timeout(evolver, TIMEOUT);
    let _ = wait_with_timeout(sim, TIMEOUT);
    assert!(!crashed.shm_files().is_empty(), "a SIGKILLed run should leave shared memory behind");
    let joined = crashed_joined_domain(runtime_dir.path(), &crashed);

    let live = Run::init_rooted_in(runtime_dir.path(), "ant-maze", 1, UNTIL_STOPPED, TINY);
    let live_sim = live.sim(0);
    let live_evolver = live.evolver();
    live.wait_generations(1, TIMEOUT);

    let out = Command::new(bin("evolver")).args(["cleanup", "--stale"]).env(RUNTIME_DIR_VAR, runtime_dir.path()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains(&crashed.id), "{}", stderr(&out));
    assert!(crashed.shm_files().is_empty(), "{:?}", crashed.shm_files());
    assert!(!iceoryx_root(crashed.path()).exists());
    assert!(stderr(&out).contains(&format!("joined domain 7 of run {}", crashed.id)), "{}", stderr(&out));
    assert!(shm_with_prefix(&joined.prefix).is_empty(), "{:?}", shm_with_prefix(&joined.prefix));
    assert!(!joined.root.exists());
    // The live run is untouched and goes on.
    assert!(!live.shm_files().is_empty());
    let n = live.metrics().len();
    live.wait_generations(n + 1, TIMEOUT);
    kill(&live_evolver, libc::SIGTERM);
    assert_eq!(wait_with_timeout(live_evolver, TIMEOUT).status.code(), Some(130));
    wait_with_timeout(live_sim, TIMEOUT);
    assert!(live.cleanup().status.success());
    assert!(live.shm_files().is_empty());
}
