//! `sim-pool bench`: the env + policy path against a bare `mj_step` loop on the same
//! model, measured side by side; and the pipeline (sims -> slabs -> evolver) against
//! the same sims without IPC.
//!
//! The bare loop replays exactly the controls the policy chose, from the same reset
//! state, so both run the same physics and the ratio isolates what the env path adds
//! (policy forward, observation copies, reset noise, bookkeeping). Every pair's final
//! states are compared: a bare loop that diverged would not be the env path's limit.

use std::time::{Duration, Instant};

use anyhow::Context;

use serde::Serialize;
use shared::bench::{run_round, BenchJobs, PairedRound, Rounds, Side, Spread};
use shared::env::{EnvSpec, ACT_DIM, EPISODE_STEPS, FRAME_SKIP, OBS_DIM};
use shared::policy::Policy;

use crate::env::{episode_rng, Action, AntEnv};

/// The env path must keep at least this share of the raw physics rate.
pub const TARGET_RATIO: f64 = 0.95;
/// Rounds of the physics bench by default: each takes an equal share of its seconds.
pub const PHYSICS_ROUNDS: usize = 5;
/// The RNG stream the physics bench draws each episode's random policy from.
const POLICY_STREAM: u64 = 99;

#[derive(Debug, Serialize)]
pub struct PhysicsBench {
    pub bench: &'static str,
    pub env: String,
    /// The figure: env steps/s of the env + policy path, per round.
    pub env_steps_per_s: Spread,
    /// The limit: the bare loop's rate in env steps/s (FRAME_SKIP mj_steps each), per round.
    pub bare_env_steps_per_s: Spread,
    /// The same limit counted in mj_step calls.
    pub bare_mj_steps_per_s: Spread,
    /// Per round: env path rate / bare loop rate. The env path does strictly more work
    /// on the same physics, so a ratio above 1 is noise: the spread shows how much.
    pub ratio: Spread,
    pub target_ratio: f64,
    pub rounds: usize,
    /// Pairs (env episode, bare replay of it), each checked for divergence.
    pub episodes: usize,
    pub frame_skip: usize,
}

/// The final state of the physics: where a replay must end if it did the same work.
fn final_state(env: &AntEnv) -> (Vec<f64>, Vec<f64>) {
    (env.data().qpos().to_vec(), env.data().qvel().to_vec())
}

/// `rounds` rounds of about `seconds / rounds` of timed work each; a round is pairs of
/// one env-path episode and a bare replay of it, the order alternating pair by pair.
/// An untimed episode before each pair records the controls the replay uses.
pub fn physics(spec: EnvSpec, seconds: f64, rounds: usize) -> anyhow::Result<PhysicsBench> {
    anyhow::ensure!(rounds > 0, "the physics bench needs at least one round");
    let name = spec.name.to_string();
    let mut env = AntEnv::new(spec)?;
    let mut obs = vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1];
    let mut act = vec![[0.0; ACT_DIM]; EPISODE_STEPS];
    let mut timed_act = act.clone();
    let per_round = Duration::from_secs_f64(seconds / rounds as f64);
    let mut measured = Rounds::default();
    let mut episodes = 0;
    for _ in 0..rounds {
        let mut round = PairedRound::default();
        while !round.is_full(per_round) {
            let seed = episodes as u64;
            let policy = Policy::random(&mut episode_rng(seed, POLICY_STREAM));
            env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
            let mut o0 = [0.0; OBS_DIM];
            env.reset(seed, &mut o0);
            let start_state = final_state(&env);
            let ((env_time, env_final), (bare_time, bare_final)) = run_round(
                round.pairs,
                &mut env,
                |env| {
                    let start = Instant::now();
                    env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut timed_act);
                    anyhow::Ok((start.elapsed(), final_state(env)))
                },
                |env| Ok((bare_replay(env, &start_state, &act), final_state(env))),
            )?;
            // Same controls, same state: the replay must end where the timed episode did.
            anyhow::ensure!(env_final == bare_final, "{name}, episode {episodes}: the bare replay diverged from the env path");
            round.add(env_time, bare_time);
            episodes += 1;
        }
        let (env_rate, bare_rate) = round.rates(EPISODE_STEPS as f64);
        measured.push(env_rate, bare_rate);
    }
    Ok(PhysicsBench {
        bench: "physics",
        env: name,
        env_steps_per_s: measured.figure(),
        bare_env_steps_per_s: measured.limit(),
        bare_mj_steps_per_s: measured.limit().map(|rate| rate * FRAME_SKIP as f64),
        ratio: measured.ratio(),
        target_ratio: TARGET_RATIO,
        rounds,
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
/// Rounds of the pipeline bench by default: an odd count has a middle round.
pub const PIPELINE_ROUNDS: usize = 3;
/// Seed of the pipeline bench's episodes ([`BenchJobs`]), on both sides.
const PIPELINE_SEED: u64 = 1;

/// What one process ran without IPC: the pipeline's limit, summed over its processes.
#[derive(Debug, Serialize, serde::Deserialize)]
pub struct LocalRun {
    pub env_steps: u64,
    pub seconds: f64,
}

/// The jobs one no-IPC process runs: `first`, `first + stride`, ... of [`BenchJobs`],
/// so `stride` processes together run the job stream the evolver feeds its sims.
#[derive(Clone, Copy, Debug)]
pub struct JobShare {
    pub seed: u64,
    pub first: u64,
    pub stride: u64,
}

impl JobShare {
    /// The share's job indices, in order.
    pub fn jobs(self) -> impl Iterator<Item = u64> {
        (self.first..).step_by(self.stride as usize)
    }
}

/// One process's no-IPC share of the pipeline benchmark: the work a sim does for a
/// job (policy forward + physics into a trajectory buffer), on the same episodes.
pub fn local(spec: EnvSpec, seconds: f64, share: JobShare) -> anyhow::Result<LocalRun> {
    anyhow::ensure!(share.stride > 0, "a job share needs a stride > 0");
    let mut env = AntEnv::new(spec)?;
    let mut obs = vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1];
    let mut act = vec![[0.0; ACT_DIM]; EPISODE_STEPS];
    let jobs = BenchJobs::new(share.seed);
    // Episodes started inside the window count, with the time to finish them, as in the pipeline.
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(seconds);
    let mut env_steps = 0;
    for i in share.jobs() {
        if Instant::now() >= until {
            break;
        }
        let job = jobs.job(i);
        env.run_episode(job.episode_seed, &mut |o, a| job.policy.act(o, a), &mut obs, &mut act);
        env_steps += EPISODE_STEPS as u64;
    }
    Ok(LocalRun { env_steps, seconds: start.elapsed().as_secs_f64() })
}

/// One round of the pipeline bench.
#[derive(Debug, Serialize)]
pub struct PipelineRound {
    pub bench: &'static str,
    pub env: String,
    pub sims: usize,
    pub round: usize,
    /// `figure`: the pipeline ran first this round; `limit`: the no-IPC sims did.
    pub first: Side,
    pub pipeline_env_steps_per_s: f64,
    pub no_ipc_env_steps_per_s: f64,
    pub ratio: f64,
    pub lost_slabs: u64,
}

/// The pipeline bench over all its rounds. There is no count of episode copies: the
/// sim's env writes obs/act straight into the loaned shared-memory slab and the evolver
/// reads the header in place, so no code path copies an episode to count.
#[derive(Debug, Serialize)]
pub struct PipelineSummary {
    pub bench: &'static str,
    pub env: String,
    pub sims: usize,
    pub rounds: usize,
    pub seconds_per_phase: f64,
    pub pipeline_env_steps_per_s: Spread,
    pub no_ipc_env_steps_per_s: Spread,
    pub ratio: Spread,
    pub target_ratio: f64,
    pub slab_bytes: usize,
    pub lost_slabs: u64,
}

/// Sims -> slabs -> evolver against the same sims with no IPC, `rounds` rounds whose
/// order alternates; `each_round` sees every round as it ends.
pub fn pipeline(
    env: shared::env::EnvName,
    seconds: f64,
    sims: usize,
    rounds: usize,
    mut each_round: impl FnMut(&PipelineRound) -> anyhow::Result<()>,
) -> anyhow::Result<PipelineSummary> {
    anyhow::ensure!(rounds > 0, "the pipeline bench needs at least one round");
    let dir = std::env::current_exe()?.parent().map(|p| p.to_path_buf()).context("binary directory")?;
    let binaries = Binaries { sim_pool: dir.join("sim-pool"), evolver: dir.join("evolver") };
    anyhow::ensure!(binaries.evolver.exists(), "{} not built (cargo build --release --workspace)", binaries.evolver.display());
    let mut measured = Rounds::default();
    let mut lost_slabs = 0;
    for round in 0..rounds {
        let ((pipeline_rate, lost), local_rate) =
            run_round(round, &mut (), |_| fed_rate(&binaries, env, seconds, sims, round), |_| no_ipc_rate(&binaries, env, seconds, sims))?;
        measured.push(pipeline_rate, local_rate);
        lost_slabs += lost;
        each_round(&PipelineRound {
            bench: "pipeline",
            env: env.to_string(),
            sims,
            round,
            first: shared::bench::first_side(round),
            pipeline_env_steps_per_s: pipeline_rate,
            no_ipc_env_steps_per_s: local_rate,
            ratio: pipeline_rate / local_rate,
            lost_slabs: lost,
        })?;
    }
    Ok(PipelineSummary {
        bench: "pipeline-summary",
        env: env.to_string(),
        sims,
        rounds,
        seconds_per_phase: seconds,
        pipeline_env_steps_per_s: measured.figure(),
        no_ipc_env_steps_per_s: measured.limit(),
        ratio: measured.ratio(),
        target_ratio: PIPELINE_TARGET_RATIO,
        slab_bytes: std::mem::size_of::<shared::slab::TrajectorySlab>(),
        lost_slabs,
    })
}

struct Binaries {
    sim_pool: std::path::PathBuf,
    evolver: std::path::PathBuf,
}

/// The limit: `sims` processes run their shares of the episodes locally, side by side.
fn no_ipc_rate(bin: &Binaries, env: shared::env::EnvName, seconds: f64, sims: usize) -> anyhow::Result<f64> {
    use std::process::{Command, Stdio};
    let children = (0..sims)
        .map(|i| {
            Command::new(&bin.sim_pool)
                .args(["bench", "--local", "--env", env.as_str(), "--seconds", &seconds.to_string()])
                .args(["--seed", &PIPELINE_SEED.to_string(), "--first-job", &i.to_string(), "--job-stride", &sims.to_string()])
                .stdout(Stdio::piped())
                .spawn()
                .context("start a local bench process")
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let mut rate = 0.0;
    for child in children {
        let out = child.wait_with_output()?;
        anyhow::ensure!(out.status.success(), "local bench process failed");
        let run: LocalRun = serde_json::from_slice(&out.stdout).context("local bench output")?;
        rate += run.env_steps as f64 / run.seconds;
    }
    Ok(rate)
}

/// The figure: a run with `sims` sim processes fed the same episodes by `evolver feed`;
/// returns its env steps/s and the slabs it lost.
fn fed_rate(bin: &Binaries, env: shared::env::EnvName, seconds: f64, sims: usize, round: usize) -> anyhow::Result<(f64, u64)> {
    use std::process::{Command, Stdio};
    let run_dir = std::env::temp_dir().join(format!("nsrl-pipeline-bench-{}-{round}", std::process::id()));
    let _ = std::fs::remove_dir_all(&run_dir);
    let init = Command::new(&bin.evolver)
        .args(["init", "--algo", "ns-ga", "--env", env.as_str(), "--seed", &PIPELINE_SEED.to_string(), "--run-dir"])
        .arg(&run_dir)
        .stdout(Stdio::null())
        .status()?;
    anyhow::ensure!(init.success(), "evolver init failed");
    let sim_children = (0..sims)
        .map(|i| {
            Command::new(&bin.sim_pool)
                .args(["serve", "--sim-id", &i.to_string(), "--run-dir"])
                .arg(&run_dir)
                .stderr(Stdio::null())
                .spawn()
                .context("start a sim")
        })
        .collect::<anyhow::Result<Vec<_>>>()?;
    let out = Command::new(&bin.evolver)
        .args(["feed", "--seconds", &seconds.to_string(), "--sims", &sims.to_string(), "--run-dir"])
        .arg(&run_dir)
        .output()?;
    for mut c in sim_children {
        let _ = c.wait();
    }
    let _ = Command::new(&bin.evolver).args(["cleanup", "--run-dir"]).arg(&run_dir).stderr(Stdio::null()).status();
    let _ = std::fs::remove_dir_all(&run_dir);
    anyhow::ensure!(out.status.success(), "evolver feed failed: {}", String::from_utf8_lossy(&out.stderr));
    let fed: serde_json::Value = serde_json::from_slice(&out.stdout).context("feed output")?;
    let rate = fed["env_steps_per_s"].as_f64().context("feed rate")?;
    Ok((rate, fed["lost_slabs"].as_u64().context("feed lost_slabs")?))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::env::EnvName;

    #[test]
    fn shares_of_the_no_ipc_side_run_the_feed_stream_between_them() {
        let sims = 3;
        let mut all: Vec<u64> = (0..sims).flat_map(|first| JobShare { seed: 1, first, stride: sims }.jobs().take(4)).collect();
        all.sort();
        assert_eq!(all, (0..12).collect::<Vec<u64>>());
    }

    /// Each round runs a pair in each order at least; every pair is checked, so a
    /// bare replay diverging in either order would fail here.
    #[test]
    fn physics_rounds_check_pairs_in_both_orders() {
        let bench = physics(EnvName::AntMaze.spec(), 1e-3, 2).unwrap();
        assert_eq!((bench.rounds, bench.episodes), (2, 4));
        assert!(bench.ratio.min <= bench.ratio.median && bench.ratio.median <= bench.ratio.max);
        assert_eq!(bench.bare_mj_steps_per_s.median, bench.bare_env_steps_per_s.median * FRAME_SKIP as f64);
    }
}
