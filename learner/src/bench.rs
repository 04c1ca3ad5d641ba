//! `learner bench`: updates per second of the learner's real path (replay
//! sampling + [`Ddpg::improve`]) against a bare tch loop doing the same update
//! (same networks, losses, Adam and soft updates) on random tensors already on
//! the device. The ratio shows what the learner's own machinery costs.
//!
//! Both run in one process, in rounds of pairs of chunks of M updates (the order
//! swapping pair by pair), so clock or thermal drift hits both alike; the spread of
//! the rounds is reported. The replay is filled to a given size first: sampling from
//! the paper preset's 2,000,000 transitions (552 MB) misses the caches that 10,000 fit in.

use std::time::{Duration, Instant};

use anyhow::ensure;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shared::bench::{run_round, PairedRound, Rounds, Spread};
use shared::env::{ACTION_BOUND, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::policy::Policy;
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Reduction, Tensor};

use crate::actor::TchActor;
use shared::config::DdpgConfig;
use crate::critic::{self, Critic, GOAL_DIM};
use crate::ddpg::Ddpg;
use crate::device::device_name;
use crate::params;

/// The learner path should run at least this fraction of the bare loop's speed.
pub const TARGET_RATIO: f64 = 0.9;
/// Replay sizes benched by default: the authors-code preset's capacity and the paper's.
pub const DEFAULT_REPLAY_SIZES: [usize; 2] = [10_000, 2_000_000];
/// Rounds by default; each takes an equal share of the seconds.
pub const DEFAULT_ROUNDS: usize = 5;
/// Untimed pairs first (allocator, lazy initialisation).
const WARMUP_PAIRS: usize = 2;
/// Scale of the random observations: about that of the ant's positions/velocities.
const OBS_SCALE: f32 = 2.0;

/// What one benchmark measures.
#[derive(Clone, Copy, Debug)]
pub struct BenchSetup {
    pub batch: usize,
    /// Transitions in the replay the learner path samples from.
    pub replay: usize,
    /// Timed seconds in all (both sides together).
    pub seconds: f64,
    pub rounds: usize,
}

#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct BenchLine {
    pub bench: &'static str,
    pub batch: usize,
    pub replay_transitions: usize,
    /// The figure: the learner path's updates/s, per round.
    pub updates_per_s: Spread,
    /// The limit: the bare tch loop's updates/s, per round.
    pub bare_tch_updates_per_s: Spread,
    /// Per round: learner path rate / bare loop rate.
    pub ratio: Spread,
    pub target_ratio: f64,
    pub device: String,
    pub threads: i32,
    pub rounds: usize,
    /// Updates timed per side.
    pub updates: usize,
}

/// `config` with its batch size and replay capacity replaced by `setup`'s; refused
/// (bad input) outside their valid ranges.
pub fn config_for(config: &DdpgConfig, setup: &BenchSetup) -> anyhow::Result<DdpgConfig> {
    let mut config = config.clone();
    config.batch_size = setup.batch;
    config.replay_capacity = setup.replay;
    config.validate()?;
    Ok(config)
}

/// Benchmarks [`config_for`]`(config, setup)`, the replay filled with random episodes
/// up to `setup.replay` transitions.
pub fn run(config: &DdpgConfig, setup: BenchSetup, device: Device, seed: u64) -> anyhow::Result<BenchLine> {
    ensure!(setup.seconds > 0.0 && setup.seconds.is_finite(), "seconds must be > 0, got {}", setup.seconds);
    ensure!(setup.rounds > 0, "a bench needs at least one round");
    let config = config_for(config, &setup)?;
    let chunk = config.steps_per_improvement.max(1);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);

    let mut ddpg = Ddpg::new(config.clone(), device, rng.gen())?;
    while ddpg.replay().len() < setup.replay {
        let (obs, act) = random_episode(&mut rng);
        // The last episode is cut to the size asked for.
        let room = (setup.replay - ddpg.replay().len()).min(EPISODE_STEPS);
        ddpg.push_episode(&obs[..=room], &act[..room])?;
    }
    let policy = Policy::random(&mut rng);
    let goal = [rng.gen_range(-OBS_SCALE..OBS_SCALE), rng.gen_range(-OBS_SCALE..OBS_SCALE)];
    let mut bare = BareLoop::new(&config, device, policy.params(), goal, &mut rng)?;

    let real_path = |ddpg: &mut Ddpg| -> anyhow::Result<Duration> {
        let t = Instant::now();
        ddpg.improve(policy.params(), goal, chunk)?;
        Ok(t.elapsed())
    };
    for pair in 0..WARMUP_PAIRS {
        run_round(pair, &mut ddpg, real_path, |_| Ok(bare.time(chunk)))?;
    }
    let per_round = Duration::from_secs_f64(setup.seconds / setup.rounds as f64);
    let mut measured = Rounds::default();
    let mut pairs = 0;
    for _ in 0..setup.rounds {
        let mut round = PairedRound::default();
        while !round.is_full(per_round) {
            let (real, bare_time) = run_round(round.pairs, &mut ddpg, real_path, |_| Ok(bare.time(chunk)))?;
            round.add(real, bare_time);
        }
        let (real_rate, bare_rate) = round.rates(chunk as f64);
        measured.push(real_rate, bare_rate);
        pairs += round.pairs;
    }
    Ok(BenchLine {
        bench: "learner",
        batch: setup.batch,
        replay_transitions: ddpg.replay().len(),
        updates_per_s: measured.figure(),
        bare_tch_updates_per_s: measured.limit(),
        ratio: measured.ratio(),
        target_ratio: TARGET_RATIO,
        device: device_name(device),
        threads: tch::get_num_threads(),
        rounds: setup.rounds,
        updates: pairs * chunk,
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
            goal: critic::goal_rows(goal, config.batch_size, device),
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

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::Preset;

    #[test]
    fn the_replay_is_filled_to_the_size_asked_and_each_round_runs_both_orders() {
        let config = DdpgConfig::preset(Preset::AuthorsCode);
        let setup = BenchSetup { batch: 8, replay: 1234, seconds: 1e-3, rounds: 1 };
        let line = run(&config, setup, Device::Cpu, 0).unwrap();
        assert_eq!(line.replay_transitions, 1234, "the last episode is cut to fit");
        assert_eq!(line.updates, 2 * config.steps_per_improvement, "one pair in each order");
        assert_eq!((line.batch, line.rounds), (8, 1));
    }

    #[test]
    fn sizes_outside_the_configs_ranges_are_bad_input() {
        let config = DdpgConfig::preset(Preset::Paper);
        let setup = BenchSetup { batch: 32, replay: usize::MAX, seconds: 1.0, rounds: 1 };
        let e = config_for(&config, &setup).unwrap_err();
        assert!(e.is::<shared::cli::BadInput>() && e.to_string().contains("replay_capacity"), "{e}");
    }
}
