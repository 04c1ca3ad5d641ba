//! `learner bench`: updates per second of the learner's real path (replay
//! sampling + [`Ddpg::improve`]) against a bare tch loop doing the same update
//! (same networks, losses, Adam and soft updates) on random tensors already on
//! the device. The ratio shows what the learner's own machinery costs.
//!
//! Both run in one process, in alternating chunks of M updates (the order
//! swapping every round), so clock or thermal drift hits both alike.

use std::time::{Duration, Instant};

use anyhow::ensure;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shared::env::{ACTION_BOUND, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::policy::Policy;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Reduction, Tensor};

use crate::actor::TchActor;
use shared::config::DdpgConfig;
use crate::critic::{Critic, GOAL_DIM};
use crate::ddpg::Ddpg;
use crate::device::device_name;
use crate::params;

/// The learner path should run at least this fraction of the bare loop's speed.
pub const TARGET_RATIO: f64 = 0.9;
/// Random episodes in the benchmark's replay buffer.
const REPLAY_EPISODES: usize = 20;
/// Untimed rounds first (allocator, lazy initialisation).
const WARMUP_ROUNDS: usize = 2;
/// Scale of the random observations: about that of the ant's positions/velocities.
const OBS_SCALE: f32 = 2.0;

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchLine {
    pub batch: usize,
    pub updates_per_s: f64,
    pub bare_tch_updates_per_s: f64,
    pub ratio: f64,
    pub target_ratio: f64,
    pub device: String,
    pub threads: i32,
    /// Updates timed per side.
    pub updates: usize,
}

/// Benchmarks `config` with its batch size replaced by `batch`, for about
/// `seconds` of timed work in total (both sides together).
pub fn run(config: &DdpgConfig, batch: usize, seconds: f64, device: Device, seed: u64) -> anyhow::Result<BenchLine> {
    ensure!(seconds > 0.0 && seconds.is_finite(), "seconds must be > 0, got {seconds}");
    let mut config = config.clone();
    config.batch_size = batch;
    let chunk = config.steps_per_improvement.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);

    let mut ddpg = Ddpg::new(config.clone(), device, rng.gen())?;
    for _ in 0..REPLAY_EPISODES {
        let (obs, act) = random_episode(&mut rng);
        ddpg.push_episode(&obs, &act)?;
    }
    let policy = Policy::random(&mut rng);
    let goal = [rng.gen_range(-OBS_SCALE..OBS_SCALE), rng.gen_range(-OBS_SCALE..OBS_SCALE)];
    let mut bare = BareLoop::new(&config, device, policy.params(), goal, &mut rng)?;

    let mut real_time = Duration::ZERO;
    let mut bare_time = Duration::ZERO;
    let mut rounds = 0usize;
    let budget = Duration::from_secs_f64(seconds);
    for round in 0.. {
        let timed = round >= WARMUP_ROUNDS;
        if timed && real_time + bare_time >= budget {
            break;
        }
        let mut time_real = || -> anyhow::Result<Duration> {
            let t = Instant::now();
            ddpg.improve(policy.params(), goal, chunk)?;
            Ok(t.elapsed())
        };
        let (r, b) = if round % 2 == 0 {
            let r = time_real()?;
            (r, bare.time(chunk))
        } else {
            let b = bare.time(chunk);
            (time_real()?, b)
        };
        if timed {
            real_time += r;
            bare_time += b;
            rounds += 1;
        }
    }
    let updates = rounds * chunk;
    let updates_per_s = updates as f64 / real_time.as_secs_f64();
    let bare_tch_updates_per_s = updates as f64 / bare_time.as_secs_f64();
    Ok(BenchLine {
        batch,
        updates_per_s,
        bare_tch_updates_per_s,
        ratio: updates_per_s / bare_tch_updates_per_s,
        target_ratio: TARGET_RATIO,
        device: device_name(device),
        threads: tch::get_num_threads(),
        updates,
    })
}

/// Uniform random observations and actions, EPISODE_STEPS long.
fn random_episode(rng: &mut impl Rng) -> (Vec<[f32; OBS_DIM]>, Vec<[f32; ACT_DIM]>) {
    let obs = (0..=EPISODE_STEPS).map(|_| std::array::from_fn(|_| rng.gen_range(-OBS_SCALE..OBS_SCALE))).collect();
    let act = (0..EPISODE_STEPS).map(|_| std::array::from_fn(|_| rng.gen_range(-ACTION_BOUND..ACTION_BOUND))).collect();
    (obs, act)
}

/// The same DDPG update as `Ddpg`, written straight through on fixed random
/// tensors: no replay, no sampling, no bookkeeping.
struct BareLoop {
    config: DdpgConfig,
    device: Device,
    actor: TchActor,
    target_actor: TchActor,
    critic: Critic,
    target_critic: Critic,
    actor_opt: nn::Optimizer,
    critic_opt: nn::Optimizer,
    s: Tensor,
    a: Tensor,
    s2: Tensor,
    last: Tensor,
    goal: Tensor,
    bonus: f64,
}

impl BareLoop {
    fn new(config: &DdpgConfig, device: Device, policy: &[f32], goal: [f32; GOAL_DIM], rng: &mut impl Rng) -> anyhow::Result<BareLoop> {
        let b = config.batch_size as i64;
        let opts = (Kind::Float, device);
        let actor = TchActor::from_flat(policy, device)?;
        let mut target_actor = TchActor::from_flat(policy, device)?;
        target_actor.freeze();
        let critic = Critic::new(device, rng);
        let mut target_critic = critic.duplicate();
        target_critic.freeze();
        Ok(BareLoop {
            actor_opt: nn::Adam::default().build(actor.var_store(), config.actor_lr)?,
            critic_opt: nn::Adam::default().build(critic.var_store(), config.critic_lr)?,
            actor,
            target_actor,
            critic,
            target_critic,
            s: Tensor::randn([b, OBS_DIM as i64], opts) * f64::from(OBS_SCALE),
            a: Tensor::randn([b, ACT_DIM as i64], opts) * f64::from(ACTION_BOUND),
            s2: Tensor::randn([b, OBS_DIM as i64], opts) * f64::from(OBS_SCALE),
            last: Tensor::zeros([b, 1], opts),
            goal: Tensor::from_slice(&goal).to_device(device).view([1, GOAL_DIM as i64]).expand([b, GOAL_DIM as i64], false),
            bonus: f64::from(config.reward_bonus.value(goal)),
            config: config.clone(),
            device,
        })
    }

    fn time(&mut self, steps: usize) -> Duration {
        let t = Instant::now();
        for _ in 0..steps {
            self.step();
        }
        if let Device::Cuda(i) = self.device {
            tch::Cuda::synchronize(i as i64);
        }
        t.elapsed()
    }

    fn step(&mut self) {
        let cfg = &self.config;
        let y = tch::no_grad(|| {
            let reward = self.bonus - (self.s2.narrow(1, 0, GOAL_DIM as i64) - &self.goal).norm_scalaropt_dim(2, [1], true);
            let mut next_action = self.target_actor.forward(&self.s2);
            if let Some(c) = cfg.target_action_clip {
                next_action = next_action.clamp(-f64::from(c), f64::from(c));
            }
            let next_q = self.target_critic.forward(&self.s2, &next_action, &self.goal);
            if cfg.terminal_at_episode_end {
                reward + (1.0 - &self.last) * next_q * cfg.gamma
            } else {
                reward + next_q * cfg.gamma
            }
        });
        let q = self.critic.forward(&self.s, &self.a, &self.goal);
        self.critic_opt.backward_step(&q.mse_loss(&y, Reduction::Mean));
        let actor_loss = -self.critic.forward(&self.s, &self.actor.forward(&self.s), &self.goal).mean(Kind::Float);
        self.actor_opt.backward_step(&actor_loss);
        params::soft_update(self.target_critic.params(), self.critic.params(), cfg.tau);
        params::soft_update(self.target_actor.params(), self.actor.params(), cfg.tau);
    }
}
