//! The process pipeline: sims and the evolver over real iceoryx2 shared memory.

mod common;

use std::path::Path;
use std::process::Command;
use std::time::Duration;

use common::*;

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
    let run = Run::init("ant-maze", 3, GENERATIONS, TINY);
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

#[test]
fn a_sim_whose_episodes_outlast_the_peer_timeout_is_not_taken_for_dead() {
    let _serial = serial();
    // One Ant-Fall episode takes ~0.3 s of physics here, well over the 120 ms
    // peer timeout: only the beats a sim sends during its episodes keep it alive.
    let sets = ["ga.population=8", "ga.elites=2", "rl.k=3", "transport.heartbeat_ms=50", "transport.peer_timeout_ms=120"];
    let run = Run::init("ant-fall", 5, 2, &sets);
    let sim = run.sim(0);
    let out = wait_with_timeout(run.evolver(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(wait_with_timeout(sim, TIMEOUT).status.success());
    assert_complete(&run, 2);
    let m = last(&run);
    let episode_s = m["sim_s"].as_f64().unwrap() / POPULATION as f64;
    assert!(episode_s > 0.12, "episodes took {episode_s:.3} s, no longer than the peer timeout: the test shows nothing");
    // A sim taken for dead has its jobs re-issued: every job, were it silent during
    // episodes. A stall of the machine now and then may still cost one.
    assert!(m["reissued_jobs"].as_u64().unwrap() <= 2, "{m}");
}

#[test]
fn kill_9_of_a_sim_mid_run_loses_nothing() {
    let _serial = serial();
    // Reference: the same run, undisturbed, on one sim.
    let reference = Run::init("ant-maze", 5, GENERATIONS + 1, TINY);
    let sim = reference.sim(0);
    assert!(wait_with_timeout(reference.evolver(), TIMEOUT).status.success());
    wait_with_timeout(sim, TIMEOUT);

    let run = Run::init("ant-maze", 5, GENERATIONS + 1, TINY);
    let victim = run.sim(0);
    let survivor = run.sim(1);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    // Mid-generation: both sims hold jobs now.
    std::thread::sleep(Duration::from_millis(300));
    kill(&victim, libc::SIGKILL);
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

#[test]
fn two_runs_side_by_side_do_not_interfere() {
    let _serial = serial();
    let a = Run::init("ant-maze", 9, GENERATIONS, TINY);
    let b = Run::init("ant-maze", 9, GENERATIONS, TINY);
    assert_ne!(a.id, b.id);
    let sims = [a.sim(0), b.sim(0)];
    let (ea, eb) = (a.evolver(), b.evolver());
    let (oa, ob) = (wait_with_timeout(ea, TIMEOUT), wait_with_timeout(eb, TIMEOUT));
    assert!(oa.status.success() && ob.status.success(), "{} {}", stderr(&oa), stderr(&ob));
    for sim in sims {
        wait_with_timeout(sim, TIMEOUT);
    }
    for run in [&a, &b] {
        assert_complete(run, GENERATIONS);
        assert_eq!(last(run)["duplicate_results"], 0, "a run saw the other's slabs");
        assert!(run.cleanup().status.success());
    }
    // Same seed, same config: same search, though each had its own sim.
    assert_eq!(a.archive(), b.archive());
}

#[test]
fn a_sim_started_mid_run_takes_work() {
    let _serial = serial();
    let run = Run::init("ant-maze", 4, 6, TINY);
    let first = run.sim(0);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    let late = run.sim(7);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    wait_with_timeout(first, TIMEOUT);
    wait_with_timeout(late, TIMEOUT);
    let metrics = run.metrics();
    assert!(metrics[0]["sim_episodes"].get("7").is_none());
    let late_work: u64 = metrics.iter().filter_map(|m| m["sim_episodes"].get("7")).map(|v| v.as_u64().unwrap()).sum();
    assert!(late_work > 0, "sim 7 never ran an episode: {metrics:?}");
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
            .spawn()
            .unwrap()
    };
    let run_id = |name: &str| {
        let text = std::fs::read_to_string(dirs.path().join(name).join("config.toml")).unwrap();
        text.lines().find_map(|l| l.strip_prefix("run_id = ")).unwrap().trim_matches('"').to_string()
    };
    let shm_of = |id: &str| {
        std::fs::read_dir("/dev/shm").unwrap().filter_map(Result::ok).filter(|e| e.file_name().to_string_lossy().starts_with(&format!("nsrl_{id}_"))).count()
    };

    let out = wait_with_timeout(run_sh("done", "2"), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    let id = run_id("done");
    assert_eq!(shm_of(&id), 0);
    let root = iceoryx_root(&dirs.path().join("done"));
    assert!(root.parent().is_some_and(Path::exists), "the user root stays, {} goes", root.display());
    assert!(!root.exists(), "{} is left", root.display());

    let child = run_sh("stopped", "1000");
    let metrics = dirs.path().join("stopped/metrics.jsonl");
    let start = std::time::Instant::now();
    while std::fs::read_to_string(&metrics).map(|t| t.lines().count()).unwrap_or(0) < 1 {
        assert!(start.elapsed() < TIMEOUT, "run.sh made no progress");
        std::thread::sleep(Duration::from_millis(50));
    }
    kill(&child, libc::SIGTERM);
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    let id = run_id("stopped");
    assert_eq!(shm_of(&id), 0);
    let alive = Command::new("pgrep").args(["-f", dirs.path().join("stopped").to_str().unwrap()]).output().unwrap();
    assert!(alive.stdout.is_empty(), "processes of the run are still alive: {}", String::from_utf8_lossy(&alive.stdout));
}

/// A crashed run (every process SIGKILLed) leaves shared memory; the next run.sh's
/// start-up sweep (`evolver cleanup --stale`) removes it, and leaves live runs alone.
#[test]
fn stale_shared_memory_of_a_crashed_run_is_swept() {
    let _serial = serial();
    let crashed = Run::init("ant-maze", 1, 50, TINY);
    let sim = crashed.sim(0);
    let evolver = crashed.evolver();
    crashed.wait_generations(1, TIMEOUT);
    kill(&evolver, libc::SIGKILL);
    kill(&sim, libc::SIGKILL);
    let _ = wait_with_timeout(evolver, TIMEOUT);
    let _ = wait_with_timeout(sim, TIMEOUT);
    assert!(!crashed.shm_files().is_empty(), "a SIGKILLed run should leave shared memory behind");

    let live = Run::init("ant-maze", 1, 50, TINY);
    let live_sim = live.sim(0);
    let live_evolver = live.evolver();
    live.wait_generations(1, TIMEOUT);

    let out = Command::new(bin("evolver")).args(["cleanup", "--stale"]).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains(&crashed.id), "{}", stderr(&out));
    assert!(crashed.shm_files().is_empty(), "{:?}", crashed.shm_files());
    assert!(!iceoryx_root(crashed.path()).exists());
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
