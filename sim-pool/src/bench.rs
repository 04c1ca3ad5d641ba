//! `sim-pool bench`: the env + policy path against a bare `mj_step` loop on the same
//! model, measured side by side.
//!
//! The bare loop replays exactly the controls the policy chose, from the same reset
//! state, so both run the same physics and the ratio isolates what the env path adds
//! (policy forward, observation copies, reset noise, bookkeeping).

use std::time::{Duration, Instant};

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
