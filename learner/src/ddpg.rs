//! The NS-RL improvement step (docs/reference.md#rl-step, Algorithm 1 lines 14-24):
//! goal-conditioned DDPG over the replay buffer.
//!
//! One critic, one target critic and their Adam state live for the whole run
//! (a UVFA: the goal is an input, so one critic serves every generation's goal).
//! Each improvement copies an individual into the actor and the target actor,
//! runs M updates towards the goal, and hands the actor's weights back.
//!
//! What carries over from one improvement to the next besides the replay is a
//! [`LearnerState`]: the critics, the critic's Adam moments and step counts, and the
//! actor's when its optimiser persists across copies (`reset_actor_optimizer`
//! false). Restored, a learner continues exactly (see `snapshot`).

use anyhow::{ensure, Context};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::env::{ACTION_BOUND, ACT_DIM, OBS_DIM};
use shared::policy::PARAM_COUNT;
use tch::{Device, Kind, Reduction, Tensor};

use crate::actor::TchActor;
use crate::adam::{self, Adam, AdamConfig, AdamState};
use shared::config::{DdpgConfig, RewardBonus, MAX_AWAC_WEIGHT};
use crate::critic::{self, Critic, GOAL_DIM};
use crate::params;
use crate::replay::{Batch, ReplayBuffer};

/// Which goal each row of a critic batch is trained towards.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum CriticGoals {
    /// The job's, broadcast (both sources).
    Job,
    /// The batch's own goals, relabelled in part (`ddpg.hindsight`).
    PerRow,
}

/// r = -||s'[0..2] - g|| + b per row [B, 1], at each row's goal `goals` [B, 2]:
/// `job_bonus` is b for the job's goal, which is every row's under [`CriticGoals::Job`];
/// a relabelled row's b is recomputed for its own goal.
fn rewards(rule: RewardBonus, job_bonus: f64, next_obs: &Tensor, goals: &Tensor, critic_goals: CriticGoals) -> Tensor {
    let distance = (next_obs.narrow(1, 0, GOAL_DIM as i64) - goals).norm_scalaropt_dim(2, [1], true);
    match (critic_goals, rule) {
        (CriticGoals::PerRow, RewardBonus::GoalDistance) => goals.norm_scalaropt_dim(2, [1], true) - distance,
        // The same b for every row: a constant, or the job goal's distance.
        _ => job_bonus - distance,
    }
}

/// The reward of each of an episode's transitions at `goal` (obs has one row more than it
/// has transitions), by [`rewards`] as a learn job towards `goal` trains the critic on them.
pub fn episode_rewards(config: &DdpgConfig, obs: &[[f32; OBS_DIM]], goal: [f32; GOAL_DIM]) -> Vec<f64> {
    let rows = obs.len().saturating_sub(1);
    let next_obs = Tensor::from_slice(obs[1..].as_flattened()).view([rows as i64, OBS_DIM as i64]);
    let bonus = f64::from(config.reward_bonus.value(goal));
    let r = rewards(config.reward_bonus, bonus, &next_obs, &critic::goal_rows(goal, rows, Device::Cpu), CriticGoals::Job);
    Vec::<f32>::try_from(r.reshape([-1])).expect("a CPU f32 tensor").into_iter().map(f64::from).collect()
}

/// Which states the actor's half of each update ascends Q at.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ActorStates<'a> {
    /// The critic's batch, drawn from the whole replay (DDPG, both sources).
    Replay,
    /// The improved policy's own episode: `batch_size` of these states each update,
    /// drawn uniformly from `seed`, so the actor changes what it does where it goes.
    Own { states: &'a [[f32; OBS_DIM]], seed: u64 },
}

/// What a run of updates trains.
#[derive(Clone, Copy, Debug, PartialEq)]
enum Moves<'a> {
    /// DDPG: the critic, then the actor at these states.
    CriticAndActor(ActorStates<'a>),
    /// Policy evaluation: the actor (and so the target actor) is held.
    CriticOnly,
}

/// Means over the updates of one improvement.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct ImproveStats {
    /// Mean of (y - Q(s, a, g))^2.
    pub critic_loss: f64,
    /// Mean of -Q(s, pi(s), g).
    pub actor_loss: f64,
    /// Mean Q(s, a, g) over the sampled (s, a).
    pub mean_q: f64,
    pub updates: usize,
    /// Wall time of the updates on the monotonic clock, up to reading their losses
    /// back (which waits for the device).
    pub seconds: f64,
}

/// Everything a learner carries from one improvement to the next besides its replay.
#[derive(Clone, Debug, PartialEq)]
pub struct LearnerState {
    pub critic: Vec<f32>,
    pub target_critic: Vec<f32>,
    pub critic_adam: AdamState,
    /// None where the actor's optimiser starts afresh at each copy (nothing of it persists).
    pub actor_adam: Option<AdamState>,
}

pub struct Ddpg {
    config: DdpgConfig,
    device: Device,
    actor: TchActor,
    target_actor: TchActor,
    /// The policy an improvement started from (TD3+BC's behaviour, `actor_anchor`).
    anchor: TchActor,
    critic: Critic,
    target_critic: Critic,
    actor_opt: Adam,
    critic_opt: Adam,
    replay: ReplayBuffer,
    batch: Batch,
}

impl Ddpg {
    /// Everything that depends on `seed` (critic init, replay reservoir and
    /// sampling) is drawn from Rust RNGs seeded by it; torch's global generator is
    /// never used, so the result does not depend on what else the process does with torch.
    pub fn new(config: DdpgConfig, device: Device, seed: u64) -> anyhow::Result<Ddpg> {
        // The critic draws first, the replay's seed after it.
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        Ddpg::build(config, device, &mut rng, None)
    }

    /// The critic drawn from `critic_seed`; the replay's reservoir (and sampling,
    /// until [`Ddpg::reseed_sampling`]) from `replay_seed`.
    pub fn with_seeds(config: DdpgConfig, device: Device, critic_seed: u64, replay_seed: u64) -> anyhow::Result<Ddpg> {
        Ddpg::build(config, device, &mut ChaCha8Rng::seed_from_u64(critic_seed), Some(replay_seed))
    }

    /// `replay_seed` None: drawn from `critic_rng` after the critic.
    fn build(config: DdpgConfig, device: Device, critic_rng: &mut ChaCha8Rng, replay_seed: Option<u64>) -> anyhow::Result<Ddpg> {
        config.validate()?;
        let actor = TchActor::new(device);
        let mut target_actor = TchActor::new(device);
        target_actor.freeze();
        let mut anchor = TchActor::new(device);
        anchor.freeze();
        let critic = Critic::new(device, critic_rng);
        let mut target_critic = critic.duplicate();
        target_critic.freeze();
        let actor_opt = Adam::new(actor.params(), AdamConfig::with_lr(config.actor_lr));
        let critic_opt = Adam::new(critic.params(), AdamConfig::with_lr(config.critic_lr));
        let replay = ReplayBuffer::from_config(&config, replay_seed.unwrap_or_else(|| critic_rng.gen()));
        let batch = Batch::new(config.batch_size, device);
        Ok(Ddpg { config, device, actor, target_actor, anchor, critic, target_critic, actor_opt, critic_opt, replay, batch })
    }

    /// Seeds the replay's minibatch sampling afresh (a learn job seeds it from its
    /// id, so the job's draws depend on nothing the learner did before).
    pub fn reseed_sampling(&mut self, seed: u64) {
        self.replay.reseed_sampling(seed);
    }

    pub fn config(&self) -> &DdpgConfig {
        &self.config
    }

    pub fn device(&self) -> Device {
        self.device
    }

    pub fn replay(&self) -> &ReplayBuffer {
        &self.replay
    }

    /// Adds one evaluated episode (obs has one row more than act).
    pub fn push_episode(&mut self, obs: &[[f32; OBS_DIM]], act: &[[f32; ACT_DIM]]) -> anyhow::Result<()> {
        self.replay.push_episode(obs, act)
    }

    pub fn critic(&self) -> &Critic {
        &self.critic
    }

    pub fn target_critic(&self) -> &Critic {
        &self.target_critic
    }

    /// What carries over to the next improvement: critics and optimiser state.
    pub fn state(&self) -> anyhow::Result<LearnerState> {
        Ok(LearnerState {
            critic: self.critic.to_flat()?,
            target_critic: self.target_critic.to_flat()?,
            critic_adam: self.critic_opt.state()?,
            actor_adam: if self.config.reset_actor_optimizer { None } else { Some(self.actor_opt.state()?) },
        })
    }

    /// Puts back what [`Ddpg::state`] returned, in place (the optimisers keep their
    /// tensors). Everything is checked before anything changes.
    pub fn restore(&mut self, state: &LearnerState) -> anyhow::Result<()> {
        let expected = self.critic.params().iter().map(Tensor::numel).sum::<usize>();
        ensure!(state.critic.len() == expected && state.target_critic.len() == expected, "critics of {} and {} values, a critic has {expected}", state.critic.len(), state.target_critic.len());
        ensure!(
            state.actor_adam.is_none() == self.config.reset_actor_optimizer,
            "the state {} the actor's Adam moments, and this learner's actor optimiser {}",
            if state.actor_adam.is_some() { "holds" } else { "lacks" },
            if self.config.reset_actor_optimizer { "starts afresh at each copy" } else { "persists across copies" }
        );
        ensure!(state.critic.iter().chain(&state.target_critic).all(|v| v.is_finite()), "a critic weight is not finite");
        // Checked on scratch optimisers first, so a bad state changes nothing.
        Adam::new(self.critic.params(), *self.critic_opt.config()).set_state(&state.critic_adam).context("the critic's Adam state")?;
        match &state.actor_adam {
            Some(a) => {
                Adam::new(self.actor.params(), *self.actor_opt.config()).set_state(a).context("the actor's Adam state")?;
                self.actor_opt.set_state(a)?;
            }
            // Nothing of it persists: the next copy resets it anyway.
            None => self.actor_opt.reset(),
        }
        self.critic_opt.set_state(&state.critic_adam)?;
        self.critic.load_flat(&state.critic)?;
        self.target_critic.load_flat(&state.target_critic)?;
        Ok(())
    }

    /// Whether the critics and the optimisers' moments are all finite.
    pub fn is_finite(&self) -> bool {
        adam::all_finite(self.critic.params()) && adam::all_finite(self.target_critic.params()) && self.critic_opt.is_finite() && self.actor_opt.is_finite()
    }

    pub fn actor(&self) -> &TchActor {
        &self.actor
    }

    /// Algorithm 1 lines 15-24: copy `policy` into the actor and the target
    /// actor, run `steps` updates towards `goal`, return the actor's weights.
    pub fn improve(&mut self, policy: &[f32], goal: [f32; GOAL_DIM], steps: usize) -> anyhow::Result<(Vec<f32>, ImproveStats)> {
        self.improve_at(policy, goal, steps, ActorStates::Replay)
    }

    /// [`Ddpg::improve`] with the actor trained at `actor_states`.
    pub fn improve_at(&mut self, policy: &[f32], goal: [f32; GOAL_DIM], steps: usize, actor_states: ActorStates) -> anyhow::Result<(Vec<f32>, ImproveStats)> {
        self.copy_in(policy, goal)?;
        if self.config.reset_actor_optimizer {
            self.actor_opt.reset();
        }
        let stats = self.updates(goal, steps, Moves::CriticAndActor(actor_states))?;
        Ok((self.actor.to_flat()?, stats))
    }

    /// `steps` updates of the current actor towards `goal` (no copy in or out).
    pub fn train(&mut self, goal: [f32; GOAL_DIM], steps: usize) -> anyhow::Result<ImproveStats> {
        self.updates(goal, steps, Moves::CriticAndActor(ActorStates::Replay))
    }

    /// Fitted Q evaluation (docs/reference.md#value-check): `policy` copied into the actor
    /// and the target actor, then `steps` critic updates towards `goal` with the actor
    /// held, so the critic learns that policy's Q. `actor_loss` is NaN: no actor step runs.
    pub fn evaluate_policy(&mut self, policy: &[f32], goal: [f32; GOAL_DIM], steps: usize) -> anyhow::Result<ImproveStats> {
        self.copy_in(policy, goal)?;
        self.updates(goal, steps, Moves::CriticOnly)
    }

    /// `policy` into the actor and the target actor, once it and `goal` are checked.
    fn copy_in(&mut self, policy: &[f32], goal: [f32; GOAL_DIM]) -> anyhow::Result<()> {
        ensure!(policy.len() == PARAM_COUNT, "a policy has {PARAM_COUNT} parameters, got {}", policy.len());
        ensure!(goal.iter().all(|v| v.is_finite()), "goal must be finite, got {goal:?}");
        self.actor.load_flat(policy)?;
        params::hard_copy(self.target_actor.params(), self.actor.params());
        params::hard_copy(self.anchor.params(), self.actor.params());
        Ok(())
    }

    /// The critic's Q(s_t, a_t, goal) for one episode's transitions (obs has one row more
    /// than act; its last row is only ever an s').
    pub fn q_values(&self, obs: &[[f32; OBS_DIM]], act: &[[f32; ACT_DIM]], goal: [f32; GOAL_DIM]) -> anyhow::Result<Vec<f32>> {
        ensure!(obs.len() == act.len() + 1, "an episode of {} actions has {} observations, not {}", act.len(), obs.len(), act.len() + 1);
        let rows = act.len() as i64;
        let to_tensor = |flat: &[f32], width: usize| Tensor::from_slice(flat).view([rows, width as i64]).to_device(self.device);
        let s = to_tensor(obs[..act.len()].as_flattened(), OBS_DIM);
        let a = to_tensor(act.as_flattened(), ACT_DIM);
        let q = tch::no_grad(|| self.critic.forward(&s, &a, &critic::goal_rows(goal, act.len(), self.device)));
        Ok(Vec::<f32>::try_from(q.reshape([-1]).to_device(Device::Cpu))?)
    }

    fn updates(&mut self, goal: [f32; GOAL_DIM], steps: usize, moves: Moves) -> anyhow::Result<ImproveStats> {
        ensure!(!self.replay.is_empty(), "the replay buffer is empty: push episodes before improving");
        let start = std::time::Instant::now();
        let bonus = f64::from(self.config.reward_bonus.value(goal));
        let hindsight = self.config.hindsight;
        let job_goal = goal;
        let goal = critic::goal_rows(goal, self.config.batch_size, self.device);
        // Sums stay on the device until the end: reading a loss per update
        // would sync the device every update. Summing in place also keeps no
        // per-update tensors alive (keeping them cost ~10% at batch 256 on CPU).
        let zero = || Tensor::zeros([], (Kind::Float, self.device));
        let (mut critic_sum, mut actor_sum, mut q_sum) = (zero(), zero(), zero());
        let mut own_states = match moves {
            Moves::CriticAndActor(ActorStates::Own { states, seed }) => {
                ensure!(!states.is_empty(), "no states of the policy's own to train the actor at");
                ensure!(self.config.awac_temperature == 0.0, "AWAC (ddpg.awac_temperature) regresses onto the replay's actions at their own states: it cannot train at the policy's own states");
                let all = Tensor::from_slice(states.as_flattened()).view([states.len() as i64, OBS_DIM as i64]).to_device(self.device);
                Some((all, ChaCha8Rng::seed_from_u64(seed), states.len()))
            }
            _ => None,
        };
        let batch_size = self.config.batch_size;
        for _ in 0..steps {
            let critic_goals = if hindsight > 0.0 {
                self.replay.sample_relabelled_into(&mut self.batch, job_goal, hindsight);
                CriticGoals::PerRow
            } else {
                self.replay.sample_into(&mut self.batch);
                CriticGoals::Job
            };
            let (critic_loss, q) = self.critic_update(&goal, bonus, critic_goals);
            let actor_loss = match (moves, &mut own_states) {
                (Moves::CriticOnly, _) => None,
                (_, Some((all, rng, n))) => {
                    let rows: Vec<i64> = (0..batch_size).map(|_| rng.gen_range(0..*n) as i64).collect();
                    let states = all.index_select(0, &Tensor::from_slice(&rows).to_device(self.device));
                    Some(self.actor_update(&goal, &states))
                }
                (_, None) => {
                    let states = self.batch.obs().shallow_clone();
                    Some(self.actor_update(&goal, &states))
                }
            };
            tch::no_grad(|| {
                critic_sum += critic_loss;
                if let Some(loss) = actor_loss {
                    actor_sum += loss;
                }
                q_sum += q.mean(Kind::Float);
            });
        }
        let mean = |sum: Tensor| if steps == 0 { f64::NAN } else { sum.double_value(&[]) / steps as f64 };
        let actor_loss = if moves == Moves::CriticOnly { f64::NAN } else { mean(actor_sum) };
        let (critic_loss, mean_q) = (mean(critic_sum), mean(q_sum));
        Ok(ImproveStats { critic_loss, actor_loss, mean_q, updates: steps, seconds: start.elapsed().as_secs_f64() })
    }

    /// The critic's half of one DDPG update on the batch in `self.batch`; returns the
    /// detached critic loss and Q(s, a, g). `goal` is the job's, broadcast to the batch,
    /// and `bonus` its b; the critic learns towards it or towards each row's own goal.
    fn critic_update(&mut self, goal: &Tensor, bonus: f64, critic_goals: CriticGoals) -> (Tensor, Tensor) {
        let cfg = &self.config;
        let (s, a, s2, last) = (self.batch.obs(), self.batch.act(), self.batch.next_obs(), self.batch.last());
        let critic_goal = match critic_goals {
            CriticGoals::Job => goal,
            CriticGoals::PerRow => self.batch.goal(),
        };

        // Critic target: y = r + gamma * (1 - terminal) * Q'(s', clip(pi'(s')), g),
        // with r = -||s'[0..2] - g|| + b.
        let y = tch::no_grad(|| {
            let reward = rewards(cfg.reward_bonus, bonus, s2, critic_goal, critic_goals);
            let mut next_action = self.target_actor.forward(s2);
            if let Some(c) = cfg.target_action_clip {
                next_action = next_action.clamp(-f64::from(c), f64::from(c));
            }
            let next_q = self.target_critic.forward(s2, &next_action, critic_goal);
            if cfg.terminal_at_episode_end {
                reward + (1.0 - last) * next_q * cfg.gamma
            } else {
                reward + next_q * cfg.gamma
            }
        });

        // Critic: minimise the mean squared TD error.
        let q = self.critic.forward(s, a, critic_goal);
        let critic_loss = q.mse_loss(&y, Reduction::Mean);
        self.critic_opt.backward_step(&critic_loss);
        // The target critic trails the online one.
        params::soft_update(self.target_critic.params(), self.critic.params(), cfg.tau);
        (critic_loss.detach(), q.detach())
    }

    /// The actor's half, at `states` (the critic's batch, or the policy's own), gradients
    /// only for the actor's tensors; returns the detached actor loss: DDPG's
    /// ([`Ddpg::dpg_loss`]), or AWAC's with `awac_temperature` > 0 ([`Ddpg::awac_loss`]).
    fn actor_update(&mut self, goal: &Tensor, states: &Tensor) -> Tensor {
        let pi = self.actor.forward(states);
        let actor_loss = if self.config.awac_temperature > 0.0 { self.awac_loss(goal, states, &pi) } else { self.dpg_loss(goal, states, &pi) };
        self.actor_opt.backward_step(&actor_loss);
        params::soft_update(self.target_actor.params(), self.actor.params(), self.config.tau);
        actor_loss.detach()
    }

    /// Maximise Q(s, pi(s), g) at the job's goal (the actor is not goal-conditioned).
    /// With `actor_anchor` alpha > 0, TD3+BC's loss, the copied-in policy's actions as the
    /// behaviour and Q scaled by its batch mean |Q| (detached).
    fn dpg_loss(&self, goal: &Tensor, states: &Tensor, pi: &Tensor) -> Tensor {
        let q = self.critic.forward(states, pi, goal);
        let alpha = self.config.actor_anchor;
        if alpha > 0.0 {
            let scale = q.detach().abs().mean(Kind::Float).clamp_min(f64::from(f32::EPSILON));
            let behaviour = tch::no_grad(|| self.anchor.forward(states));
            let gap = ((pi - behaviour) / f64::from(ACTION_BOUND)).square().mean(Kind::Float);
            -(q.mean(Kind::Float) * alpha) / scale + gap
        } else {
            -q.mean(Kind::Float)
        }
    }

    /// AWAC (`awac_temperature` T > 0), at the critic's batch, whose actions a it needs
    /// (`states` are its states: own states are refused before any update):
    /// mean(w ||(pi(s) - a) / 30||^2) with w = exp(A / (T std A)), clipped at
    /// [`MAX_AWAC_WEIGHT`] mean(w) and divided by mean(w), and
    /// A = Q(s, a, g) - Q(s, pi(s), g) at the job's goal (all detached).
    fn awac_loss(&self, goal: &Tensor, states: &Tensor, pi: &Tensor) -> Tensor {
        let a = self.batch.act();
        let weights = tch::no_grad(|| {
            let advantage = self.critic.forward(states, a, goal) - self.critic.forward(states, &pi.detach(), goal);
            let spread = advantage.std(true).clamp_min(f64::from(f32::EPSILON)) * self.config.awac_temperature;
            // Shifted by the batch's best before exp: the same weights, never inf.
            let w = ((&advantage - advantage.max()) / spread).exp();
            let w = w.minimum(&(w.mean(Kind::Float) * MAX_AWAC_WEIGHT));
            &w / w.mean(Kind::Float)
        });
        let gap = ((pi - a) / f64::from(ACTION_BOUND)).square().mean_dim([1i64].as_slice(), true, Kind::Float);
        (gap * weights).mean(Kind::Float)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::Preset;
    use shared::env::ACTION_BOUND;
    use shared::policy::Policy;

    /// Next position = position + POINT_GAIN * a[0..2].
    const POINT_GAIN: f32 = 0.01;
    /// Start positions and held-out states lie in [-ARENA, ARENA]^2.
    const ARENA: f32 = 2.0;
    /// obs[2..30] are uniform noise of this size: inputs the networks must ignore.
    const NOISE: f32 = 0.1;
    const EPISODE_LEN: usize = 50;
    const EPISODES: usize = 100;
    /// Improvements of M updates per goal: 400 updates in all.
    const ROUNDS: usize = 4;
    /// Steps of a rollout: enough for an actor heading for a goal to close much of
    /// the ~7 between the arena and the test's goals (the trained one closes 2 to 4).
    const ROLLOUT_STEPS: usize = 60;
    /// How much nearer a goal the trained actor's rollouts end than the untrained
    /// one's, on average.
    const ROLLOUT_GAIN: f64 = 1.0;
    /// Initial genes are scaled by this so 30 tanh(.) starts unsaturated. A
    /// N(0, 0.3^2) policy sits at ±30 on every output, where tanh's gradient
    /// vanishes and DDPG cannot turn it (observed: its cosine does not move).
    const INIT_SCALE: f32 = 0.1;

    fn point_obs(rng: &mut impl Rng, xy: [f32; 2]) -> [f32; OBS_DIM] {
        std::array::from_fn(|k| if k < 2 { xy[k] } else { rng.gen_range(-NOISE..NOISE) })
    }

    /// `n` states at uniform positions of the arena.
    fn arena_states(rng: &mut impl Rng, n: usize) -> Vec<[f32; OBS_DIM]> {
        (0..n)
            .map(|_| {
                let xy = [rng.gen_range(-ARENA..ARENA), rng.gen_range(-ARENA..ARENA)];
                point_obs(rng, xy)
            })
            .collect()
    }

    /// A point mass driven by uniform random actions: logged data from a
    /// behaviour that knows nothing about any goal.
    fn point_mass_episode(rng: &mut impl Rng) -> (Vec<[f32; OBS_DIM]>, Vec<[f32; ACT_DIM]>) {
        let mut xy = [rng.gen_range(-ARENA..ARENA), rng.gen_range(-ARENA..ARENA)];
        let mut obs = vec![point_obs(rng, xy)];
        let mut act = Vec::new();
        for _ in 0..EPISODE_LEN {
            let a: [f32; ACT_DIM] = std::array::from_fn(|_| rng.gen_range(-ACTION_BOUND..ACTION_BOUND));
            xy = [xy[0] + POINT_GAIN * a[0], xy[1] + POINT_GAIN * a[1]];
            obs.push(point_obs(rng, xy));
            act.push(a);
        }
        (obs, act)
    }

    /// Mean cosine between the policy's a[0..2] (plain-Rust forward of the
    /// exported weights) and the direction from the state to the goal.
    fn mean_cosine_to_goal(policy: &[f32], states: &[[f32; OBS_DIM]], goal: [f32; 2]) -> f64 {
        let policy = Policy::from_params(policy.to_vec()).unwrap();
        let mut sum = 0.0;
        for s in states {
            let mut a = [0.0; ACT_DIM];
            policy.act(s, &mut a);
            let (dx, dy) = (goal[0] - s[0], goal[1] - s[1]);
            sum += f64::from((a[0] * dx + a[1] * dy) / (a[0].hypot(a[1]) * dx.hypot(dy)).max(f32::MIN_POSITIVE));
        }
        sum / states.len() as f64
    }

    /// Mean distance to `goal` at the end of the policy's rollouts in the point mass
    /// (s'[0..2] = s[0..2] + POINT_GAIN a[0..2], the other inputs held), one from
    /// each start.
    fn mean_final_distance(policy: &[f32], starts: &[[f32; OBS_DIM]], goal: [f32; 2]) -> f64 {
        let policy = Policy::from_params(policy.to_vec()).unwrap();
        let mut sum = 0.0;
        for start in starts {
            let mut s = *start;
            let mut a = [0.0; ACT_DIM];
            for _ in 0..ROLLOUT_STEPS {
                policy.act(&s, &mut a);
                s[0] += POINT_GAIN * a[0];
                s[1] += POINT_GAIN * a[1];
            }
            sum += f64::from((s[0] - goal[0]).hypot(s[1] - goal[1]));
        }
        sum / starts.len() as f64
    }

    fn point_mass_learner(config: DdpgConfig, seed: u64) -> Ddpg {
        tch::set_num_threads(1);
        let mut ddpg = Ddpg::new(config, Device::Cpu, seed).unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x5eed);
        for _ in 0..EPISODES {
            let (obs, act) = point_mass_episode(&mut rng);
            ddpg.push_episode(&obs, &act).unwrap();
        }
        ddpg
    }

    fn small_random_policy(rng: &mut impl Rng) -> Vec<f32> {
        Policy::random(rng).params().iter().map(|p| p * INIT_SCALE).collect()
    }

    /// The paper preset with the critic's learning rate raised to 1e-3 (the
    /// original DDPG's): the only action-dependence of r is 0.01 a, and at
    /// 1e-4 the critic has not resolved it within a few hundred updates, so the
    /// actor follows the critic's errors instead (observed: cosine up, then down).
    fn test_config() -> DdpgConfig {
        DdpgConfig { critic_lr: 1e-3, ..DdpgConfig::preset(Preset::Paper) }
    }

    /// Runs ROUNDS improvements from `policy` towards `goal`; returns the cosine
    /// before and after, the first and last rounds' critic losses and the policy.
    fn improve_towards(ddpg: &mut Ddpg, policy: &[f32], goal: [f32; 2], held_out: &[[f32; OBS_DIM]]) -> (f64, f64, f64, f64, Vec<f32>) {
        let start = mean_cosine_to_goal(policy, held_out, goal);
        let mut policy = policy.to_vec();
        let mut losses = Vec::new();
        for _ in 0..ROUNDS {
            let (next, stats) = ddpg.improve(&policy, goal, ddpg.config().steps_per_improvement).unwrap();
            assert_eq!(stats.updates, ddpg.config().steps_per_improvement);
            assert!(stats.critic_loss.is_finite() && stats.actor_loss.is_finite() && stats.mean_q.is_finite(), "{stats:?}");
            policy = next;
            losses.push(stats.critic_loss);
        }
        let end = mean_cosine_to_goal(&policy, held_out, goal);
        eprintln!("goal {goal:?}: cosine {start:.3} -> {end:.3}, critic loss {losses:.3?}");
        (start, end, losses[0], losses[ROUNDS - 1], policy)
    }

    #[test]
    fn relabelled_rewards_are_the_reward_function_at_each_row_s_goal() {
        let job_goal = [6.0, -3.0];
        for rule in [RewardBonus::GoalDistance, RewardBonus::None, RewardBonus::Constant(2.5)] {
            let config = DdpgConfig { hindsight: 0.5, reward_bonus: rule, batch_size: 512, ..test_config() };
            let mut ddpg = point_mass_learner(config, 2);
            ddpg.replay.sample_relabelled_into(&mut ddpg.batch, job_goal, 0.5);
            let (s2, goals) = (ddpg.batch.next_obs(), ddpg.batch.goal());
            let r = Vec::<f32>::try_from(&rewards(rule, f64::from(rule.value(job_goal)), s2, goals, CriticGoals::PerRow).reshape([-1])).unwrap();
            let s2 = Vec::<f32>::try_from(&s2.reshape([-1])).unwrap();
            let goals = Vec::<f32>::try_from(&goals.reshape([-1])).unwrap();
            let mut relabelled = 0;
            for (row, &reward) in r.iter().enumerate() {
                let g = [goals[2 * row], goals[2 * row + 1]];
                let next = &s2[row * OBS_DIM..][..2];
                // The reward function, written out: -||s'[0..2] - g|| + b(g).
                let expected = -(next[0] - g[0]).hypot(next[1] - g[1]) + rule.value(g);
                assert!((reward - expected).abs() < 1e-4, "{rule:?} row {row}: {reward} != {expected}");
                relabelled += usize::from(g != job_goal);
            }
            assert!(relabelled > 150 && relabelled < 362, "{rule:?}: {relabelled} of 512 relabelled at share 0.5");
        }
    }

    #[test]
    fn learns_to_head_for_each_goal_on_a_point_mass() {
        let t = std::time::Instant::now();
        let mut ddpg = point_mass_learner(test_config(), 1);
        let mut rng = ChaCha8Rng::seed_from_u64(77);
        let held_out = arena_states(&mut rng, 200);
        let initial = small_random_policy(&mut rng);

        // Goals beyond the arena: from every held-out state "towards the goal" is
        // one broad direction, which the actor can learn in a few hundred updates.
        let goal_a = [6.0, -3.0];
        let (start, end, first_loss, last_loss, trained) = improve_towards(&mut ddpg, &initial, goal_a, &held_out);
        assert!(end > 0.5 && end > start + 0.3, "goal {goal_a:?}: cosine {start:.3} -> {end:.3}");
        assert!(last_loss < 0.5 * first_loss, "critic loss {first_loss} -> {last_loss}");
        assert_rollouts_nearer(&initial, &trained, &held_out, goal_a);

        // The opposite goal, same critic: only the goal input and the rewards
        // recomputed from it can turn the same initial policy the other way.
        let goal_b = [-6.0, 3.0];
        let (start, end, _, _, trained) = improve_towards(&mut ddpg, &initial, goal_b, &held_out);
        assert!(end > 0.5 && end > start + 0.3, "goal {goal_b:?}: cosine {start:.3} -> {end:.3}");
        assert_rollouts_nearer(&initial, &trained, &held_out, goal_b);
        eprintln!("{:?}", t.elapsed());
    }

    /// AWAC, from random-action data: the actor turns towards each goal by regressing
    /// onto the replay's actions that the critic ranks above its own; the same
    /// regression with the weights made flat (a temperature at its maximum: behaviour
    /// cloning of the random actions) does not.
    #[test]
    fn awac_heads_for_the_goal_with_the_replay_s_own_actions_and_flat_weights_do_not() {
        let mut rng = ChaCha8Rng::seed_from_u64(78);
        let held_out = arena_states(&mut rng, 200);
        let initial = small_random_policy(&mut rng);
        let cosine_after = |temperature: f64, goal: [f32; 2]| {
            let mut ddpg = point_mass_learner(DdpgConfig { awac_temperature: temperature, actor_lr: 1e-3, ..test_config() }, 5);
            let (start, end, ..) = improve_towards(&mut ddpg, &initial, goal, &held_out);
            (start, end)
        };
        // The initial policy heads away from the first goal (cosine -0.98) and towards
        // the second (0.99): AWAC turns it round, then keeps it.
        for goal in [[6.0, -3.0], [-6.0, 3.0]] {
            let (start, weighted) = cosine_after(0.3, goal);
            let (_, flat) = cosine_after(shared::config::MAX_AWAC_TEMPERATURE, goal);
            assert!(weighted > 0.5 && (start > 0.5 || weighted > start + 1.0), "goal {goal:?}: cosine {start:.3} -> {weighted:.3}");
            assert!(flat < weighted - 0.3, "goal {goal:?}: flat weights reach {flat:.3}, AWAC {weighted:.3}");
        }
    }

    #[test]
    fn awac_refuses_the_policy_s_own_states() {
        let mut ddpg = point_mass_learner(DdpgConfig { awac_temperature: 1.0, ..test_config() }, 6);
        let states = [[0.0; OBS_DIM]; 4];
        let policy = small_random_policy(&mut ChaCha8Rng::seed_from_u64(6));
        let err = ddpg.improve_at(&policy, [1.0, 0.0], 1, ActorStates::Own { states: &states, seed: 0 }).unwrap_err();
        assert!(err.to_string().contains("cannot train at the policy's own states"), "{err:#}");
    }

    /// The trained actor, driving the point mass, ends nearer the goal than the
    /// untrained one by ROLLOUT_GAIN on average.
    fn assert_rollouts_nearer(untrained: &[f32], trained: &[f32], starts: &[[f32; OBS_DIM]], goal: [f32; 2]) {
        let (before, after) = (mean_final_distance(untrained, starts, goal), mean_final_distance(trained, starts, goal));
        eprintln!("goal {goal:?}: rollouts end {before:.3} -> {after:.3} from it");
        assert!(after < before - ROLLOUT_GAIN, "goal {goal:?}: the trained actor's rollouts end {after:.3} from it, the untrained one's {before:.3}");
    }

    /// One episode of `policy` driving the point mass from `start` for EPISODE_LEN steps.
    fn policy_episode(policy: &[f32], start: [f32; 2], rng: &mut impl Rng) -> (Vec<[f32; OBS_DIM]>, Vec<[f32; ACT_DIM]>) {
        let policy = Policy::from_params(policy.to_vec()).unwrap();
        let mut obs = vec![point_obs(rng, start)];
        let mut act = Vec::new();
        for _ in 0..EPISODE_LEN {
            let s = obs[obs.len() - 1];
            let mut a = [0.0; ACT_DIM];
            policy.act(&s, &mut a);
            obs.push(point_obs(rng, [s[0] + POINT_GAIN * a[0], s[1] + POINT_GAIN * a[1]]));
            act.push(a);
        }
        (obs, act)
    }

    /// Trained at the states of its own episode only, the actor still learns to head for
    /// the goal from where that episode went, and two learners given the same states and
    /// seed agree to the bit while another seed draws other rows.
    #[test]
    fn an_actor_trained_at_its_own_states_heads_for_the_goal_from_them() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let initial = small_random_policy(&mut rng);
        let goal = [6.0, -3.0];
        let (obs, _) = policy_episode(&initial, [0.5, 0.5], &mut rng);
        let states = &obs[..EPISODE_LEN];
        let improve = |seed: u64| {
            let mut ddpg = point_mass_learner(test_config(), 1);
            let mut policy = initial.clone();
            for round in 0..ROUNDS {
                let own = ActorStates::Own { states, seed: seed + round as u64 };
                let (next, stats) = ddpg.improve_at(&policy, goal, ddpg.config().steps_per_improvement, own).unwrap();
                assert!(stats.actor_loss.is_finite(), "{stats:?}");
                policy = next;
            }
            policy
        };
        let trained = improve(5);
        assert_eq!(trained, improve(5), "the same states and seed gave other weights");
        assert_ne!(trained, improve(6), "another seed drew the same rows");
        assert_rollouts_nearer(&initial, &trained, &states[..1], goal);
    }

    /// With TD3+BC's anchor the improved actor keeps nearer the actions of the policy it
    /// started from than plain DDPG's does, after the same updates from the same critic.
    #[test]
    fn the_actor_anchor_keeps_the_improved_policy_near_its_start() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        let initial = small_random_policy(&mut rng);
        let states = arena_states(&mut rng, 100);
        let action_gap = |alpha: f64| {
            let mut ddpg = point_mass_learner(DdpgConfig { actor_anchor: alpha, ..test_config() }, 4);
            let (improved, stats) = ddpg.improve(&initial, [6.0, -3.0], 400).unwrap();
            assert!(stats.actor_loss.is_finite(), "alpha {alpha}: {stats:?}");
            let (start, end) = (Policy::from_params(initial.clone()).unwrap(), Policy::from_params(improved).unwrap());
            let mut gap = 0.0;
            for s in &states {
                let (mut a, mut b) = ([0.0; ACT_DIM], [0.0; ACT_DIM]);
                start.act(s, &mut a);
                end.act(s, &mut b);
                gap += a.iter().zip(&b).map(|(x, y)| f64::from(x - y).powi(2)).sum::<f64>();
            }
            (gap / states.len() as f64).sqrt()
        };
        let (plain, anchored) = (action_gap(0.0), action_gap(0.1));
        eprintln!("actions moved {plain:.3} (plain) and {anchored:.3} (anchored)");
        assert!(anchored < 0.5 * plain, "anchored {anchored} against plain {plain}");
    }

    /// Fitted to a policy that never wrote the replay, the critic's Q of that policy's own
    /// (held-out) episode comes to follow its discounted returns, and the actor is held.
    #[test]
    fn policy_evaluation_fits_the_returns_of_a_held_out_episode() {
        // gamma 0.9: a 10-step horizon, which a few hundred TD updates can propagate; no
        // terminal, because the point mass's inputs do not show the time left.
        let config = DdpgConfig { gamma: 0.9, critic_lr: 1e-3, batch_size: 64, ..DdpgConfig::preset(Preset::AuthorsCode) };
        let mut ddpg = point_mass_learner(config.clone(), 3);
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        let policy = small_random_policy(&mut rng);
        let goal = [1.0, 1.0];
        let (obs, act) = policy_episode(&policy, [-1.5, 0.5], &mut rng);
        let returns = crate::value_check::discounted_returns(&config, &obs, goal);
        let before = crate::value_check::value_fit(&ddpg.q_values(&obs, &act, goal).unwrap(), &returns);
        let stats = ddpg.evaluate_policy(&policy, goal, 2000).unwrap();
        assert!(stats.actor_loss.is_nan() && stats.critic_loss.is_finite(), "{stats:?}");
        assert_eq!(ddpg.actor().to_flat().unwrap(), policy, "policy evaluation moved the actor");
        let after = crate::value_check::value_fit(&ddpg.q_values(&obs, &act, goal).unwrap(), &returns);
        eprintln!("before {before:?}\nafter {after:?}");
        // Observed: rmse 26.6 -> 8.8 and r 0.19 -> 0.99; what is left is a bias that more
        // updates do not remove (mean Q -19.5 against -26.0 after 4,000).
        assert!(after.rmse < 0.4 * before.rmse, "rmse {} -> {}", before.rmse, after.rmse);
        assert!(after.correlation > 0.9, "correlation {}", after.correlation);
    }

    #[test]
    fn same_seed_gives_identical_weights_on_cpu() {
        let run = |seed: u64| {
            let mut ddpg = point_mass_learner(DdpgConfig::preset(Preset::Paper), seed);
            let policy = small_random_policy(&mut ChaCha8Rng::seed_from_u64(3));
            let (improved, _) = ddpg.improve(&policy, [1.0, 2.0], 20).unwrap();
            let (improved, _) = ddpg.improve(&improved, [-1.0, 0.5], 20).unwrap();
            (improved, ddpg.critic().to_flat().unwrap())
        };
        let (a, critic_a) = run(4);
        let (b, critic_b) = run(4);
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "actor weights differ");
        assert!(critic_a.iter().zip(&critic_b).all(|(x, y)| x.to_bits() == y.to_bits()), "critic weights differ");
        let (c, _) = run(5);
        assert_ne!(a, c, "the seed has no effect");
    }

    #[test]
    fn critic_persists_and_actor_is_replaced_at_each_improvement() {
        let mut ddpg = point_mass_learner(DdpgConfig::preset(Preset::AuthorsCode), 2);
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        let p = small_random_policy(&mut rng);
        let q = small_random_policy(&mut rng);
        let critic0 = ddpg.critic().to_flat().unwrap();
        let (p1, _) = ddpg.improve(&p, [1.0, 1.0], 10).unwrap();
        let critic1 = ddpg.critic().to_flat().unwrap();
        assert_ne!(critic0, critic1, "the critic did not train");
        assert_ne!(p1, p, "the actor did not train");
        // Zero updates hand the copied-in policy back unchanged, whatever the
        // actor held before, and leave the critic alone.
        let (q0, stats) = ddpg.improve(&q, [1.0, 1.0], 0).unwrap();
        assert_eq!(q0, q);
        assert_eq!(stats.updates, 0);
        assert_eq!(ddpg.critic().to_flat().unwrap(), critic1);
    }

    #[test]
    fn improve_rejects_bad_input() {
        let mut empty = Ddpg::new(DdpgConfig::preset(Preset::Paper), Device::Cpu, 0).unwrap();
        let policy = vec![0.0; PARAM_COUNT];
        let err = empty.improve(&policy, [0.0, 0.0], 1).unwrap_err().to_string();
        assert!(err.contains("replay buffer is empty"), "{err}");
        let mut ddpg = point_mass_learner(DdpgConfig::preset(Preset::Paper), 0);
        let err = ddpg.improve(&policy[1..], [0.0, 0.0], 1).unwrap_err().to_string();
        assert!(err.contains("6664"), "{err}");
        let err = ddpg.improve(&policy, [f32::NAN, 0.0], 1).unwrap_err().to_string();
        assert!(err.contains("finite"), "{err}");
        let mut bad = DdpgConfig::preset(Preset::Paper);
        bad.gamma = 1.5;
        assert!(Ddpg::new(bad, Device::Cpu, 0).err().unwrap().to_string().contains("gamma"));
    }

    /// The state of a learner put into another (other seeds, other history): its
    /// next improvement is the original's bit for bit, for both presets (the
    /// authors' persists the actor's Adam moments too).
    #[test]
    fn a_restored_state_continues_bit_for_bit() {
        for preset in [Preset::Paper, Preset::AuthorsCode] {
            let mut trained = point_mass_learner(DdpgConfig::preset(preset), 1);
            let mut rng = ChaCha8Rng::seed_from_u64(5);
            let (p, q) = (small_random_policy(&mut rng), small_random_policy(&mut rng));
            trained.improve(&p, [1.0, -1.0], 20).unwrap();
            let state = trained.state().unwrap();
            assert_eq!(state.actor_adam.is_some(), preset == Preset::AuthorsCode);
            assert_eq!(state.critic_adam.steps, vec![20; 6]);

            // Same replay (same episodes, same order), other critic init and history.
            let mut other = point_mass_learner(DdpgConfig::preset(preset), 1);
            other.improve(&q, [3.0, 3.0], 7).unwrap();
            assert_ne!(other.state().unwrap(), state);
            other.restore(&state).unwrap();
            assert_eq!(other.state().unwrap(), state);
            for d in [&mut trained, &mut other] {
                d.reseed_sampling(42);
            }
            let (a, _) = trained.improve(&q, [2.0, 0.5], 15).unwrap();
            let (b, _) = other.improve(&q, [2.0, 0.5], 15).unwrap();
            assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "{preset}: actor weights differ");
            assert_eq!(trained.state().unwrap(), other.state().unwrap(), "{preset}: states differ");
        }
    }

    #[test]
    fn a_state_of_another_shape_or_preset_is_refused_and_changes_nothing() {
        let mut paper = point_mass_learner(DdpgConfig::preset(Preset::Paper), 1);
        let authors = point_mass_learner(DdpgConfig::preset(Preset::AuthorsCode), 1);
        let before = paper.state().unwrap();
        let err = paper.restore(&authors.state().unwrap()).unwrap_err().to_string();
        assert!(err.contains("actor's Adam moments"), "{err}");
        let mut short = before.clone();
        short.critic.pop();
        assert!(paper.restore(&short).unwrap_err().to_string().contains("a critic has"));
        let mut bad_adam = before.clone();
        bad_adam.critic_adam.steps.push(1);
        assert!(format!("{:#}", paper.restore(&bad_adam).unwrap_err()).contains("step counts"));
        let mut nan = before.clone();
        nan.target_critic[3] = f32::NAN;
        assert!(paper.restore(&nan).unwrap_err().to_string().contains("not finite"));
        assert_eq!(paper.state().unwrap(), before);
    }
}
