//! `sim-pool bench`: the env + policy path against a bare `mj_step` loop on the same
//! model, measured side by side.
//!
//! The bare loop replays exactly the controls the policy chose, from the same reset
//! state, so both run the same physics and the ratio isolates what the env path adds
//! (policy forward, observation copies, reset noise, bookkeeping).

use std::time::{Duration, Instant};

use anyhow::Context;

use serde::Serialize;
use shared::env::{EnvSpec, ACT_DIM, ANT_NQ, EPISODE_STEPS, FRAME_SKIP, OBS_DIM};
use shared::policy::Policy;

use crate::env::{episode_rng, Action, AntEnv};

/// The env path must keep at least this share of the raw physics rate.
pub const TARGET_RATIO: f64 = 0.95;

#[derive(Debug, Serialize)]
pub struct PhysicsBench {
    pub bench: &'static str,
    pub env: String,
    pub env_steps_per_s: f64,
    pub raw_mj_steps_per_s: f64,
    /// Median over episodes of (bare replay time / env path time) for the same physics:
    /// the env path's share of the raw mj_step rate, robust to bursts of load from
    /// other processes hitting one side of a pair.
    pub ratio: f64,
    /// The same ratio from the total times.
    pub ratio_of_totals: f64,
    pub target_ratio: f64,
    pub episodes: usize,
    pub frame_skip: usize,
}

/// Times one env-path episode and a bare replay of it, in alternating order, until
/// `seconds` of timed work pass. An untimed episode first records the controls.
pub fn physics(spec: EnvSpec, seconds: f64) -> anyhow::Result<PhysicsBench> {
    let name = spec.name.to_string();
    let mut env = AntEnv::new(spec)?;
    let mut obs = vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1];
    let mut act = vec![[0.0; ACT_DIM]; EPISODE_STEPS];
    let mut timed_act = act.clone();
    let (mut env_time, mut raw_time) = (Duration::ZERO, Duration::ZERO);
    let mut episodes = 0;
    let mut pair_ratios = Vec::new();
    let budget = Duration::from_secs_f64(seconds);
    while episodes < 2 || env_time + raw_time < budget {
        let seed = episodes as u64;
        let policy = Policy::random(&mut episode_rng(seed, 99));
        env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
        let env_final = env.data().qpos()[..ANT_NQ].to_vec();
        let mut o0 = [0.0; OBS_DIM];
        env.reset(seed, &mut o0);
        let start_state = (env.data().qpos().to_vec(), env.data().qvel().to_vec());

        let mut time_env = |env: &mut AntEnv| {
            let start = Instant::now();
            env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut timed_act);
            start.elapsed()
        };
        let (env_episode, raw_episode) = if episodes % 2 == 0 {
            let e = time_env(&mut env);
            (e, bare_replay(&mut env, &start_state, &act))
        } else {
            let r = bare_replay(&mut env, &start_state, &act);
            (time_env(&mut env), r)
        };
        // Same controls, same state: the replay must end where the episode did.
        anyhow::ensure!(env.data().qpos()[..ANT_NQ] == env_final[..], "bare replay diverged from the env path");
        env_time += env_episode;
        raw_time += raw_episode;
        pair_ratios.push(raw_episode.as_secs_f64() / env_episode.as_secs_f64());
        episodes += 1;
    }
    let env_steps = (episodes * EPISODE_STEPS) as f64;
    let env_steps_per_s = env_steps / env_time.as_secs_f64();
    let raw_mj_steps_per_s = env_steps * FRAME_SKIP as f64 / raw_time.as_secs_f64();
    pair_ratios.sort_by(f64::total_cmp);
    Ok(PhysicsBench {
        bench: "physics",
        env: name,
        env_steps_per_s,
        raw_mj_steps_per_s,
        ratio: pair_ratios[pair_ratios.len() / 2],
        ratio_of_totals: env_steps_per_s * FRAME_SKIP as f64 / raw_mj_steps_per_s,
        target_ratio: TARGET_RATIO,
        episodes,
        frame_skip: FRAME_SKIP,
    })
}

/// The limit: restore the start state, then only set controls and call mj_step.
fn bare_replay(env: &mut AntEnv, (qpos, qvel): &(Vec<f64>, Vec<f64>), act: &[Action]) -> Duration {
    let data = env.data_mut();
    let start = Instant::now();
    data.reset();
    data.qpos_mut().copy_from_slice(qpos);
    data.qvel_mut().copy_from_slice(qvel);
    data.forward();
    for a in act {
        for (c, &v) in data.ctrl_mut().iter_mut().zip(a) {
            *c = v as f64;
        }
        for _ in 0..FRAME_SKIP {
            data.step();
        }
    }
    start.elapsed()
}

/// The pipeline must keep at least this share of the sims' rate without IPC.
pub const PIPELINE_TARGET_RATIO: f64 = 0.97;

/// Episodes of random policies for `seconds` on one core, no IPC: the pipeline's limit.
#[derive(Debug, Serialize, serde::Deserialize)]
pub struct LocalRun {
    pub env_steps: u64,
    pub seconds: f64,
}

/// One process's no-IPC share of the pipeline benchmark: the same work a sim does
/// for a job (policy forward + physics into a trajectory buffer), locally.
pub fn local(spec: EnvSpec, seconds: f64, seed: u64) -> anyhow::Result<LocalRun> {
    let mut env = AntEnv::new(spec)?;
    let mut obs = vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1];
    let mut act = vec![[0.0; ACT_DIM]; EPISODE_STEPS];
    let policies: Vec<Policy> = (0..16).map(|i| Policy::random(&mut episode_rng(seed, 100 + i))).collect();
    // Episodes started inside the window count, with the time to finish them, as in the pipeline.
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(seconds);
    let mut env_steps = 0;
    let mut episode = 0u64;
    while Instant::now() < until {
        let policy = &policies[episode as usize % policies.len()];
        env.run_episode(seed ^ episode, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
        env_steps += EPISODE_STEPS as u64;
        episode += 1;
    }
    Ok(LocalRun { env_steps, seconds: start.elapsed().as_secs_f64() })
}

#[derive(Debug, Serialize)]
pub struct PipelineBench {
    pub bench: &'static str,
    pub env: String,
    pub sims: usize,
    pub round: usize,
    pub pipeline_env_steps_per_s: f64,
    pub no_ipc_env_steps_per_s: f64,
    pub ratio: f64,
    pub target_ratio: f64,
    /// Copies of an episode between the physics and the evolver's read: the sim's
    /// env writes obs/act straight into the loaned shared-memory slab and the
    /// evolver reads the header in place.
    pub episode_copies: u32,
    pub slab_bytes: usize,
    pub lost_slabs: u64,
}

/// Sims -> slabs -> evolver against the same sims with no IPC, alternating rounds.
pub fn pipeline(env: shared::env::EnvName, seconds: f64, sims: usize, round: usize) -> anyhow::Result<PipelineBench> {
    use std::process::{Command, Stdio};
    let dir = std::env::current_exe()?.parent().map(|p| p.to_path_buf()).context("binary directory")?;
    let me = dir.join("sim-pool");
    let evolver = dir.join("evolver");
    anyhow::ensure!(evolver.exists(), "{} not built (cargo build --release --workspace)", evolver.display());

    // No IPC: `sims` processes run episodes locally.
    let children = (0..sims)
        .map(|i| {
            Command::new(&me)
                .args(["bench", "--local", "--env", env.as_str(), "--seconds", &seconds.to_string(), "--seed", &i.to_string()])
                .stdout(Stdio::piped())
                .spawn()
                .context("start a local bench process")
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut local_rate = 0.0;
    for child in children {
        let out = child.wait_with_output()?;
        anyhow::ensure!(out.status.success(), "local bench process failed");
        let run: LocalRun = serde_json::from_slice(&out.stdout).context("local bench output")?;
        local_rate += run.env_steps as f64 / run.seconds;
    }

    // The pipeline: a run with `sims` sim processes fed by the evolver.
    let run_dir = std::env::temp_dir().join(format!("nsrl-pipeline-bench-{}-{round}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run_dir);
    let init = Command::new(&evolver)
        .args(["init", "--algo", "ns-ga", "--env", env.as_str(), "--run-dir"])
        .arg(&run_dir)
        .stdout(Stdio::null())
        .status()?;
    anyhow::ensure!(init.success(), "evolver init failed");
    let sim_children = (0..sims)
        .map(|i| {
            Command::new(&me)
                .args(["serve", "--sim-id", &i.to_string(), "--run-dir"])
                .arg(&run_dir)
                .stderr(Stdio::null())
                .spawn()
                .context("start a sim")
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let out = Command::new(&evolver)
        .args(["feed", "--seconds", &seconds.to_string(), "--sims", &sims.to_string(), "--run-dir"])
        .arg(&run_dir)
        .output()?;
    for mut c in sim_children {
        let _ = c.wait();
    }
    let _ = Command::new(&evolver).args(["cleanup", "--run-dir"]).arg(&run_dir).stderr(Stdio::null()).status();
    let _ = std::fs::remove_dir_all(&run_dir);
    anyhow::ensure!(out.status.success(), "evolver feed failed: {}", String::from_utf8_lossy(&out.stderr));
    let fed: serde_json::Value = serde_json::from_slice(&out.stdout).context("feed output")?;
    let pipeline_rate = fed["env_steps_per_s"].as_f64().context("feed rate")?;
    Ok(PipelineBench {
        bench: "pipeline",
        env: env.to_string(),
        sims,
        round,
        pipeline_env_steps_per_s: pipeline_rate,
        no_ipc_env_steps_per_s: local_rate,
        ratio: pipeline_rate / local_rate,
        target_ratio: PIPELINE_TARGET_RATIO,
        episode_copies: 0,
        slab_bytes: std::mem::size_of::<shared::slab::TrajectorySlab>(),
        lost_slabs: fed["lost_slabs"].as_u64().unwrap_or(0),
    })
}
