//! The real `sim-pool serve` process facing a misbehaving evolver over real iceoryx2
//! shared memory: this test plays the evolver and sends jobs a sim must refuse (another
//! env's, non-finite weights) between good ones. The sim refuses them, runs the good
//! ones, stays in the run and says how many it refused.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use iceoryx2::config::Config;
use iceoryx2::prelude::{FilePath, SemanticString};
use shared::config::{Algo, Preset, RunConfig, RunSection};
use shared::env::EnvName;
use shared::messages::{EvalJob, RunControl, RunState};
use shared::services::{send, send_in_place, wake, Endpoint, Wake};
use shared::slab::{env_code, JobKind, TrajectorySlab};
use shared::transport::{self, RunId};

const TIMEOUT: Duration = Duration::from_secs(60);

#[test]
fn jobs_for_another_env_or_with_non_finite_weights_are_refused_and_the_sim_stays() {
    let dir = tempfile::tempdir().unwrap();
    let run = RunId(0x5eed_0b0b ^ std::process::id() as u64);
    let mut cfg = RunConfig::from_preset(
        RunSection {
            run_id: run.hex(),
            env: EnvName::AntMaze,
            algo: Algo::NsGa,
            preset: Preset::Paper.name().to_string(),
            seed: 1,
            generations: 1,
            success_threshold: shared::env::DEFAULT_SUCCESS_THRESHOLD,
            stop_at_goal: false,
            checkpoint_every: 10,
        },
        Preset::Paper,
    );
    cfg.transport.heartbeat_ms = 100;
    cfg.transport.peer_timeout_ms = 1000;
    cfg.save(dir.path()).unwrap();
    let iox_path = transport::write_iceoryx_config(dir.path(), run).unwrap();
    let iox = Config::from_file(&FilePath::new(iox_path.to_string_lossy().as_bytes()).unwrap()).unwrap();

    let ep = Endpoint::new(transport::create_node(&iox, "evolver").unwrap(), cfg.transport.clone());
    let control = ep.publisher::<RunControl>().unwrap();
    let jobs = ep.publisher::<EvalJob>().unwrap();
    let slabs = ep.subscriber::<TrajectorySlab>().unwrap();
    let heartbeats = ep.subscriber::<shared::messages::Heartbeat>().unwrap();
    let wake_sims = ep.notifier(Wake::Sims).unwrap();
    let mut status = RunControl { run_id: run.0, state: RunState::Running as u32, ..RunControl::default() };
    let speak = |status: &mut RunControl| {
        status.sequence += 1;
        send(&control, status).unwrap();
        wake(&wake_sims);
    };

    let mut sim = Command::new(env!("CARGO_BIN_EXE_sim-pool"))
        .args(["serve", "--sim-id", "0", "--run-dir"])
        .arg(dir.path())
        .stdout(Stdio::null())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let start = Instant::now();
    // The sim's first heartbeat: its job subscriber exists.
    loop {
        speak(&mut status);
        if heartbeats.receive().unwrap().is_some() {
            break;
        }
        assert!(start.elapsed() < TIMEOUT, "the sim never said it is alive");
        std::thread::sleep(Duration::from_millis(50));
    }
    let send_job = |job_id: u64, env: u32, poison: bool| {
        send_in_place(&jobs, |j: &mut EvalJob| {
            j.run_id = run.0;
            j.job_id = job_id;
            j.policy_id = job_id;
            j.job_kind = JobKind::Population as u32;
            j.env = env;
            j.sim_id = 0;
            if poison {
                j.params[100] = f32::INFINITY;
            }
        })
        .unwrap();
        wake(&wake_sims);
    };
    let maze = env_code(EnvName::AntMaze);
    send_job(0, env_code(EnvName::AntFall), false);
    send_job(1, maze, true);
    send_job(2, maze, false);
    let mut got = Vec::new();
    while got.is_empty() {
        speak(&mut status);
        while let Some(s) = slabs.receive().unwrap() {
            got.push(s.payload().header.job_id);
        }
        assert!(start.elapsed() < TIMEOUT, "no slab from the sim");
        assert!(sim.try_wait().unwrap().is_none(), "the sim exited on a bad job");
        std::thread::sleep(Duration::from_millis(50));
    }
    assert_eq!(got, [2], "only the good job ran");
    status.state = RunState::Finished as u32;
    speak(&mut status);
    let out = sim.wait_with_output().unwrap();
    let log = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{log}");
    // The first refusal is logged, the next only counted.
    assert!(log.contains("refused a job from evolver 0: job 0 is for env code 3, this sim runs env code 1"), "{log}");
    assert!(!log.contains("parameter 100 is inf"), "{log}");
    assert!(log.contains("2 job(s) refused"), "{log}");
    // This process played the evolver: its node's files in /dev/shm (iceoryx2 keeps a
    // management file per prefix) and the run's root go with it.
    drop((slabs, heartbeats, jobs, control, wake_sims, ep));
    transport::remove_run_leftovers(&iox, run).unwrap();
}
