//! Faults that used to hang or starve a run, over real processes: a sim restarted
//! under a dead one's id, an evolver stopped for a while, a hang-up of the terminal,
//! a dead evolver, and sims added to a live run.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::common::*;

const TIMEOUT: Duration = Duration::from_secs(180);
const POPULATION: u64 = 8;

/// Each generation's result accepted exactly once: `generations` lines, episode
/// counts exact, every BC in the archive once.
fn assert_complete(run_dir: &Path, metrics: &[serde_json::Value], generations: u64) {
    assert_eq!(metrics.len() as u64, generations);
    for (g, m) in metrics.iter().enumerate() {
        assert_eq!(m["generation"], g as u64, "{m}");
        assert_eq!(m["episodes"], (g as u64 + 1) * POPULATION, "{m}");
    }
    let archive = std::fs::read_to_string(run_dir.join("archive.csv")).unwrap();
    assert_eq!(archive_rows(&archive) as u64, generations * POPULATION);
}

/// Waits until some metrics line satisfies `done`.
fn wait_line(run_dir: &Path, what: &str, done: impl Fn(&serde_json::Value) -> bool) {
    wait_metrics(run_dir, &format!("a line with {what}"), TIMEOUT, |m| m.iter().any(&done));
}

#[test]
fn a_sim_restarted_under_a_dead_ones_id_gets_its_jobs_and_the_run_completes() {
    let _serial = serial();
    // Neither silence nor deadlines may rescue the dead sim's jobs: only seeing
    // that a new process holds id 0 can.
    let sets = [TINY, &["transport.peer_timeout_ms=60000", "transport.evolver_grace_ms=60000", "transport.job_deadline_ms=600000"]].concat();
    let generations = 4;
    let run = Run::init("ant-maze", 3, generations as u32, &sets);
    let first = run.sim(0);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    // Generation 1's jobs went to sim 0 the moment generation 0 ended.
    kill(&first, libc::SIGKILL);
    wait_with_timeout(first, TIMEOUT);
    let second = run.sim(0);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(wait_with_timeout(second, TIMEOUT).status.success());
    assert!(stderr(&out).contains("sim 0 restarted"), "{}", stderr(&out));
    let metrics = run.metrics();
    assert_complete(run.path(), &metrics, generations);
    assert!(metrics.last().unwrap()["reissued_jobs"].as_u64().unwrap() >= 1, "{:?}", metrics.last());
    let result: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    assert_eq!(result["episodes"], generations * POPULATION);
    assert!(run.cleanup().status.success());
}

#[test]
fn an_evolver_stopped_for_5_peer_timeouts_finds_every_worker_still_attached() {
    let _serial = serial();
    const PAUSE: Duration = Duration::from_secs(5);
    let generations = 4;
    // TINY's peer timeout is 1 s: five times shorter than the pause.
    let run = Run::init("ant-maze", 4, generations as u32, TINY);
    let sims: Vec<Started> = (0..2).map(|i| run.sim(i)).collect();
    let recorder = Command::new(bin("recorder")).arg("--run-dir").arg(run.path()).stdout(Stdio::null()).stderr(Stdio::piped()).start();
    let evolver = run.evolver();
    wait_line(run.path(), "2 sims", |m| m["sims"] == 2);
    signal(evolver.id() as i32, libc::SIGSTOP);
    std::thread::sleep(PAUSE);
    signal(evolver.id() as i32, libc::SIGCONT);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(stderr(&out).contains("did not run for"), "{}", stderr(&out));
    assert!(!stderr(&out).contains(" left"), "a worker was dropped: {}", stderr(&out));
    for sim in sims {
        let s = wait_with_timeout(sim, TIMEOUT);
        assert!(s.status.success(), "a sim did not wait for the stopped evolver: {}", stderr(&s));
    }
    let rec = wait_with_timeout(recorder, TIMEOUT);
    assert!(rec.status.success(), "the recorder did not wait for the stopped evolver: {}", stderr(&rec));
    let metrics = run.metrics();
    assert_complete(run.path(), &metrics, generations);
    let after_first_two_sims = metrics.iter().skip_while(|m| m["sims"] != 2);
    for m in after_first_two_sims {
        assert_eq!(m["sims"], 2, "{m}");
    }
    // The jobs in flight across the pause keep their deadlines (20 s, counted from
    // the wake): nothing was issued twice.
    assert_eq!(metrics.last().unwrap()["reissued_jobs"], 0, "{:?}", metrics.last());
    assert!(run.cleanup().status.success());
}

#[test]
fn a_dead_evolver_is_left_at_once_however_long_the_grace() {
    let _serial = serial();
    let run = Run::init("ant-maze", 5, 50, &[TINY, &["transport.evolver_grace_ms=600000"]].concat());
    let sim = run.sim(0);
    let evolver = run.evolver();
    run.wait_generations(1, TIMEOUT);
    kill(&evolver, libc::SIGKILL);
    let killed = Instant::now();
    let _ = wait_with_timeout(evolver, TIMEOUT);
    let out = wait_with_timeout(sim, TIMEOUT);
    assert!(killed.elapsed() < Duration::from_secs(60), "the sim waited {:?} for a dead evolver", killed.elapsed());
    assert_eq!(out.status.code(), Some(1));
    assert!(run.cleanup().status.success());
}

/// Whether process `pid` runs (exists and is no zombie: an orphan that ended may
/// wait a while for its reaper).
fn running(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|stat| stat.rsplit(") ").next().is_some_and(|rest| !rest.starts_with('Z')))
}

fn tiny_sets(cmd: &mut Command, extra: &[&str]) {
    for s in TINY.iter().chain(extra) {
        cmd.args(["--set", s]);
    }
}

#[test]
fn a_hang_up_checkpoints_the_run_and_resume_completes_it() {
    let _serial = serial();
    let dir = tempfile::tempdir().unwrap();
    let run_dir: PathBuf = dir.path().join("run");
    let generations = 6;
    let mut cmd = launch("run.sh");
    cmd.args(["ant-maze", "--algo", "ns-ga", "--sims", "1", "--seed", "2", "--generations", &generations.to_string(), "--run-dir"]).arg(&run_dir);
    // No periodic checkpoint before the end: the one there is the hang-up's.
    tiny_sets(&mut cmd, &["run.checkpoint_every=1000"]);
    // Its own process group, as a terminal's job is: the hang-up goes to all of it.
    // And a hang-up's default action, as in a terminal, whatever this test was
    // started under (nohup's ignored SIGHUP stays ignored across exec, and the
    // processes of the run keep an ignored one ignored).
    // SAFETY: signal(2) is async-signal-safe, all a pre_exec hook may call.
    unsafe {
        cmd.pre_exec(|| {
            libc::signal(libc::SIGHUP, libc::SIG_DFL);
            Ok(())
        });
    }
    let child = cmd.process_group(0).stdout(Stdio::null()).stderr(Stdio::piped()).start();
    let group = child.id() as i32;
    wait_line(&run_dir, "generation 1", |m| m["generation"] == 1);
    signal(-group, libc::SIGHUP);
    let out = wait_with_timeout(child, TIMEOUT);
    assert_eq!(out.status.code(), Some(130), "{}", stderr(&out));
    assert!(run_dir.join("checkpoint.json").exists(), "no checkpoint after the hang-up: {}", stderr(&out));
    let evolver_log = std::fs::read_to_string(run_dir.join("logs/evolver.log")).unwrap();
    assert!(evolver_log.contains("interrupted"), "{evolver_log}");
    assert!(!evolver_log.contains("panicked"), "{evolver_log}");
    let alive = Command::new("pgrep").args(["-f", run_dir.to_str().unwrap()]).output().unwrap();
    assert!(alive.stdout.is_empty(), "processes of the run outlived the hang-up: {}", String::from_utf8_lossy(&alive.stdout));
    let stopped_at = metrics_of(&run_dir).len() as u64;
    assert!(stopped_at < generations, "the run ended before the hang-up");

    let mut resume = launch("run.sh");
    resume.arg("--resume").arg(&run_dir).args(["--sims", "1"]);
    let out = wait_with_timeout(resume.stdout(Stdio::null()).stderr(Stdio::piped()).start(), TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert_complete(&run_dir, &metrics_of(&run_dir), generations);
}

#[test]
fn attach_sim_adds_a_sim_to_a_live_run() {
    let _serial = serial();
    let run = Run::init("ant-maze", 6, 12, TINY);
    let sim = run.sim(0);
    let evolver = run.evolver();

    // Bad arguments are refused before anything starts.
    for args in [&["--sims", "0"][..], &["--sims", "x"], &["--bogus"], &["--sims"]] {
        let out = launch("attach-sim.sh").arg(run.path()).args(args).output().unwrap();
        assert_eq!(out.status.code(), Some(2), "{args:?}: {}", stderr(&out));
    }
    let out = launch("attach-sim.sh").arg(run.path().join("nowhere")).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", stderr(&out));

    run.wait_generations(1, TIMEOUT);
    let out = launch("attach-sim.sh").arg(run.path()).output().unwrap();
    assert!(out.status.success(), "{}", stderr(&out));
    // Sim 0 is alive: the new one takes id 1.
    assert!(stderr(&out).contains("sim 1 (pid"), "{}", stderr(&out));
    let pid: i32 = String::from_utf8(out.stdout).unwrap().trim().parse().unwrap();
    wait_line(run.path(), "2 sims", |m| m["sims"] == 2);
    let out = wait_with_timeout(evolver, TIMEOUT);
    assert!(out.status.success(), "{}", stderr(&out));
    assert!(wait_with_timeout(sim, TIMEOUT).status.success());
    // The attached sim is not our child: wait for it to leave with the run.
    let start = Instant::now();
    while running(pid) {
        assert!(start.elapsed() < TIMEOUT, "the attached sim did not leave with the run");
        std::thread::sleep(Duration::from_millis(50));
    }
    let log = std::fs::read_to_string(run.path().join("logs/sim-1.log")).unwrap();
    assert!(log.contains("joined run") && log.contains("RunOver"), "{log}");
    assert_complete(run.path(), &run.metrics(), 12);
    // A finished run takes no sims.
    let out = launch("attach-sim.sh").arg(run.path()).output().unwrap();
    assert_eq!(out.status.code(), Some(1), "{}", stderr(&out));
    assert!(run.cleanup().status.success());
}

/// The MuJoCo library sim-pool loads, as its dynamic section names it (e.g.
/// `libmujoco.so.3.17.0`).
fn mujoco_soname() -> String {
    let out = Command::new("ldd").arg(bin_dir().join("sim-pool")).output().unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    let name = text.split_whitespace().find(|w| w.starts_with("libmujoco.so")).unwrap_or_else(|| panic!("sim-pool names no libmujoco: {text}"));
    name.to_owned()
}

#[test]
fn sims_that_cannot_start_stop_the_run_with_status_1_and_resume_completes_it() {
    let _serial = serial();
    let run = ShRun::new();
    // A MuJoCo library that does not load, ahead of sim-pool's run path: only the sims
    // link MuJoCo, so the evolver and recorder start and every sim fails at once.
    let broken = tempfile::tempdir().unwrap();
    std::fs::write(broken.path().join(mujoco_soname()), b"not a library").unwrap();
    let generations = 2;
    let generations_arg = generations.to_string();
    let mut args = vec!["ant-maze", "--algo", "ns-ga", "--sims", "2", "--seed", "3", "--generations", &generations_arg];
    for s in TINY {
        args.extend(["--set", s]);
    }
    let stderr_log = std::fs::File::create(run.parent().join("broken.log")).unwrap();
    let child = run.command(&args).env("LD_LIBRARY_PATH", broken.path()).stdout(Stdio::null()).stderr(stderr_log).start();
    let out = wait_with_timeout(child, TIMEOUT);
    let said = run.log("broken.log");
    assert_eq!(out.status.code(), Some(1), "{said}");
    for sim in 0..2 {
        assert!(said.contains(&format!("run.sh: sim {sim} exited with status 127: ")), "{said}");
    }
    assert!(said.contains("every sim started here failed"), "{said}");
    assert!(run.metrics().is_empty(), "a generation ran without sims: {:?}", run.metrics());
    // What the run wrote is kept: once the sims can start, it resumes and completes.
    // (The sims may fail while the evolver still waits for the recorder, before its
    // first checkpoint: then the run had computed nothing and there is nothing to resume.)
    if run.path().join("checkpoint.json").exists() {
        let (code, said) = run.run(&["--resume", run.path_str(), "--sims", "2"], "resume.log", TIMEOUT);
        assert_eq!(code, Some(0), "{said}");
        assert_complete(run.path(), &run.metrics(), generations);
    }
}
