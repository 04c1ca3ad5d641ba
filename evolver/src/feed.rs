//! `evolver feed`: the evolver's side of the pipeline benchmark (`sim-pool bench
//! --pipeline`). It keeps a run's sims busy with [`shared::bench::BenchJobs`]' episodes,
//! the ones the benchmark's no-IPC side runs too, and reports the throughput.

use std::path::Path;
use std::time::{Duration, Instant};

use shared::bench::BenchJobs;
use shared::config::RunConfig;
use shared::messages::{Role, RunState};
use shared::services::Endpoint;
use shared::slab::JobKind;
use shared::transport;

use crate::hub::Hub;
use crate::pool::{EvalRequest, SimPool};

/// How long the sims have to attach before the bench gives up.
const ATTACH_TIMEOUT: Duration = Duration::from_secs(60);
/// How often to look for attaching sims.
const ATTACH_POLL: Duration = Duration::from_millis(20);
/// Jobs queued per sim beyond what the window can take, and per sim per second of
/// it: more than the sims can finish (an episode takes > 0.1 s), so they never wait for work.
const SPARE_JOBS_PER_SIM: usize = 1_000;
const JOBS_PER_SIM_SECOND: usize = 100;

/// Waits for `sims` sims on the run in `run_dir`, feeds them for `seconds` (the jobs
/// sent by then are let finish) and prints one JSON line: episodes, env steps, seconds,
/// env steps/s, lost slabs, duplicates.
pub fn run(run_dir: &Path, seconds: f64, sims: usize) -> anyhow::Result<()> {
    let config = RunConfig::load(run_dir)?;
    let iox = transport::load_iceoryx_config(run_dir)?;
    let node = transport::create_node(iox, "evolver")?;
    let mut hub = Hub::new(Endpoint::new(node, config.transport.clone()), config.run.run_id()?.0)?;
    let mut pool = SimPool::new(&hub, shared::slab::env_code(config.run.env))?;
    let wait_start = Instant::now();
    while hub.count(Role::Sim) < sims {
        anyhow::ensure!(
            wait_start.elapsed() < ATTACH_TIMEOUT,
            "only {} of {sims} sims attached within {} s",
            hub.count(Role::Sim),
            ATTACH_TIMEOUT.as_secs()
        );
        hub.pump()?;
        hub.wait(ATTACH_POLL);
    }
    let bench_jobs = BenchJobs::new(config.run.seed);
    let jobs = SPARE_JOBS_PER_SIM * sims + (seconds as usize) * JOBS_PER_SIM_SECOND * sims;
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(seconds);
    let results = pool.stream(
        &mut hub,
        jobs,
        |i| {
            let job = bench_jobs.job(i as u64);
            EvalRequest { policy_id: job.policy_index as u64, params: job.policy.params(), episode_seed: job.episode_seed, kind: JobKind::Bench }
        },
        until,
    )?;
    let elapsed = start.elapsed().as_secs_f64();
    hub.finish(RunState::Finished)?;
    let env_steps = pool.totals.env_steps;
    println!(
        "{}",
        serde_json::json!({
            "episodes": results.len(),
            "env_steps": env_steps,
            "seconds": elapsed,
            "env_steps_per_s": env_steps as f64 / elapsed,
            "lost_slabs": pool.totals.lost_slabs,
            "duplicates": pool.totals.dispatch.duplicates,
            "sims": sims,
        })
    );
    Ok(())
}
