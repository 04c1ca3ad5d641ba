//! Every DDPG hyperparameter of the NS-RL improvement step (docs/reference.md#ddpg), with the
//! two named presets: `paper` (the paper's text, the default) and `authors-code`
//! (the authors' published TF1 code). Nothing else in the crate hard-codes any of
//! these numbers.

use serde::{Deserialize, Serialize};

use super::preset::Preset;
use super::valid::{Field, Rule, Section, Valid};
use crate::env::ACTION_BOUND;

/// How the constant b of the reward r = -||s'[0..2] - g|| + b is chosen.
///
/// b never changes the policy gradient (the paper's Eq. 8), only the scale of the
/// Q values the critic has to fit, so its exact value matters little.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RewardBonus {
    /// b = 0 (the authors' code).
    None,
    /// A fixed b.
    Constant(f32),
    /// b = ||g - start||: the paper calls b "the distance to the target BC" and
    /// every environment starts the ant at the origin (docs/reference.md#mazes centres the
    /// maze on the start cell), so b = ||g||. With it, r > 0 exactly when s' is
    /// closer to the goal than the start is.
    GoalDistance,
}

impl RewardBonus {
    /// The value of b for goal `goal`.
    pub fn value(self, goal: [f32; 2]) -> f32 {
        match self {
            RewardBonus::None => 0.0,
            RewardBonus::Constant(b) => b,
            RewardBonus::GoalDistance => goal[0].hypot(goal[1]),
        }
    }
}

/// What the replay buffer does with its capacity.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ReplayKind {
    /// The paper: "all the trajectories are stored". Every transition is kept
    /// until the capacity is reached; after that reservoir sampling keeps the
    /// buffer a uniform sample of every transition ever pushed, which is what
    /// sampling uniformly from all trajectories would draw from.
    KeepAll,
    /// The authors' code: a FIFO of the most recent transitions.
    Fifo,
}

/// The DDPG hyperparameters.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DdpgConfig {
    /// Discount factor.
    pub gamma: f64,
    /// Soft target update rate: theta' <- tau theta + (1 - tau) theta'.
    pub tau: f64,
    /// Adam learning rates.
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Transitions per update (the paper's m).
    pub batch_size: usize,
    /// DDPG updates per improved policy (the paper's M).
    pub steps_per_improvement: usize,
    /// The reward's constant b.
    pub reward_bonus: RewardBonus,
    /// y = r (no bootstrap) at an episode's last transition.
    pub terminal_at_episode_end: bool,
    /// Clip pi'(s') to ±this before the target critic sees it (None: no clip).
    pub target_action_clip: Option<f32>,
    /// Replay capacity in transitions.
    pub replay_capacity: usize,
    pub replay_kind: ReplayKind,
    /// Re-create the actor's Adam state whenever a new policy is copied in.
    pub reset_actor_optimizer: bool,
    /// Share of each critic minibatch whose goal is relabelled (hindsight, Andrychowicz
    /// et al. 2017) with the torso position of a later step of the same episode,
    /// reward and target recomputed for it; the rest keep the job's goal. 0 in both
    /// sources (absent from older run directories). The actor always maximises
    /// Q(s, pi(s), g) at the job's goal: it is not goal-conditioned.
    #[serde(default)]
    pub hindsight: f64,
    /// TD3+BC's alpha (Fujimoto & Gu 2021) with the copied-in policy as the behaviour:
    /// the actor minimises -alpha Q / mean|Q| + mean(((pi(s) - pi_0(s)) / 30)^2), so
    /// it keeps to what the policy it started from did while Q nudges it. 0 (plain
    /// DDPG) in every preset (absent from older run directories).
    #[serde(default)]
    pub actor_anchor: f64,
    /// AWAC's temperature (Nair et al. 2020); 0 (every preset): DDPG's actor step, up
    /// Q's action gradient. Above 0 the actor instead regresses onto the batch's own
    /// actions a, each weighted by exp(A / (T std A)) (at most
    /// [`MAX_AWAC_WEIGHT`] times the batch mean weight), A = Q(s, a, g) - Q(s, pi(s), g):
    /// it moves only towards actions the replay holds, never along Q's extrapolation
    /// between them. Absent from older run directories.
    #[serde(default)]
    pub awac_temperature: f64,
}

/// Both presets share these (docs/reference.md#presets: gamma 0.99 in both; M = 100, the
/// paper's "100 steps of gradient update").
const GAMMA: f64 = 0.99;
const STEPS_PER_IMPROVEMENT: usize = 100;
/// HER's own share of relabelled goals is 0.8 (k = 4 future goals per real one);
/// half keeps the job's goal, whose values the actor is trained on, well fitted.
const NSRL_PLUS_HINDSIGHT: f64 = 0.5;
const NSRL_PLUS_REPLAY: usize = 100_000;
const NSRL_PLUS_TAU: f64 = 0.005;

impl DdpgConfig {
    pub fn preset(preset: Preset) -> DdpgConfig {
        match preset {
            Preset::Paper => DdpgConfig::paper(),
            Preset::AuthorsCode => DdpgConfig::authors_code(),
            Preset::NsrlPlus => DdpgConfig::nsrl_plus(),
        }
    }

    /// The paper's text. Where it gives no number the choice is ours:
    /// - tau: only "tau << 1"; 0.005 is the common small value (TD3, SAC).
    /// - learning rates: not stated; the authors' 1e-4 / 1e-4 (Adam).
    /// - batch m: not stated; 256, because each policy gets only M = 100 updates
    ///   from a large, diverse replay and the update cost is per-op overhead, so
    ///   256 samples cost little more than 32 (`learner bench` times both; README, Benchmarks).
    /// - replay: "all trajectories"; capped at 2,000,000 transitions (~550 MB of
    ///   f32), past which reservoir sampling keeps a uniform sample of them all.
    /// - target action: pi'(s') as written; it is already within ±ACTION_BOUND.
    /// - actor Adam state: reset at each copy. The moments belong to the previous
    ///   individual's weights and gradients; carried over they would push the new
    ///   individual along the old one's direction for ~1/(1 - beta1) = 10 of its
    ///   100 steps. The paper's Algorithm 1 treats each copy as a fresh start.
    pub fn paper() -> DdpgConfig {
        DdpgConfig {
            gamma: GAMMA,
            tau: 0.005,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            batch_size: 256,
            steps_per_improvement: STEPS_PER_IMPROVEMENT,
            reward_bonus: RewardBonus::GoalDistance,
            terminal_at_episode_end: true,
            target_action_clip: None,
            replay_capacity: 2_000_000,
            replay_kind: ReplayKind::KeepAll,
            reset_actor_optimizer: true,
            hindsight: 0.0,
            actor_anchor: 0.0,
            awac_temperature: 0.0,
        }
    }

    /// The authors' code (algorithms/ddpg_v2.py, run_novelty_GARL.py): no b, never
    /// terminal, tau 0.05, Adam 1e-4 / 1e-4, batch 32, FIFO of 10,000, target
    /// action clipped to ±30. Its TF1 Adam slots persist across `syn_params`, so
    /// the actor's optimiser state is kept across copies.
    pub fn authors_code() -> DdpgConfig {
        DdpgConfig {
            gamma: GAMMA,
            tau: 0.05,
            actor_lr: 1e-4,
            critic_lr: 1e-4,
            batch_size: 32,
            steps_per_improvement: STEPS_PER_IMPROVEMENT,
            reward_bonus: RewardBonus::None,
            terminal_at_episode_end: false,
            target_action_clip: Some(ACTION_BOUND),
            replay_capacity: 10_000,
            replay_kind: ReplayKind::Fifo,
            reset_actor_optimizer: false,
            hindsight: 0.0,
            actor_anchor: 0.0,
            awac_temperature: 0.0,
        }
    }

    /// `nsrl+` (docs/reference.md#nsrl-plus): the authors' DDPG, with half of each
    /// critic batch relabelled to goals the same episode later reached, so the one
    /// critic learns values towards every place the search has been, not only
    /// towards this generation's goal, and a FIFO of 100,000 transitions (about three
    /// generations of 60 episodes) where the authors' 10,000 hold a sixth of one.
    /// The paper's slower target, tau = 0.005: with relabelled goals and the
    /// authors' 0.05, a seed-1 Ant-Maze run's mean Q rose from 17 after generation 1
    /// to 74,000 by generation 10 (rewards are never positive at b = 0), while at
    /// 0.005 it fell to -16 by generation 4 and kept falling, as Q of negative rewards must.
    /// Kept at the authors' b = 0 and critic lr 1e-4: with relabelled goals the
    /// paper's b = ||g|| makes the rewards of rows near their goal positive, and over
    /// 3,000 offline updates on an nsrl+ recording Q climbed to 2,290 (lr 1e-4) and
    /// 55,000 (lr 1e-3) against -40 with b = 0 (`learn-offline --set`).
    pub fn nsrl_plus() -> DdpgConfig {
        DdpgConfig { hindsight: NSRL_PLUS_HINDSIGHT, replay_capacity: NSRL_PLUS_REPLAY, tau: NSRL_PLUS_TAU, ..DdpgConfig::authors_code() }
    }

    /// Rejects values the update cannot run with, naming the field.
    pub fn validate(&self) -> anyhow::Result<()> {
        self.check()
    }
}

/// The largest batch: every update holds a few batch x 64 f32 activations per
/// layer and their gradients; 65,536 is tens of MB, 1e11 aborts inside libtorch.
pub const MAX_BATCH: u64 = 65_536;
/// The largest M: it goes to the learner as a u32 (`LearnJob::steps`), and a
/// million updates per policy are hours of one learner per job.
pub const MAX_STEPS_PER_IMPROVEMENT: u64 = 1_000_000;
/// The largest replay: about 280 bytes a transition, so 20 M are 5.6 GB per learner.
pub const MAX_REPLAY: u64 = 20_000_000;
/// The largest |b| and target clip: f32 fields, kept far from f32's range (a
/// clip of 1e39 would be inf) and from Q values the critic can fit.
pub const MAX_REWARD_SCALE: f64 = 1e6;
/// The largest actor anchor alpha: TD3+BC uses 2.5; at 1e3 the anchor weighs a
/// thousandth of the Q term, and more would be plain DDPG in all but name.
pub const MAX_ACTOR_ANCHOR: f64 = 1e3;
/// The largest AWAC temperature, in units of the batch's advantage spread: at 100 the
/// weights are within 1% of each other for most rows, plain behaviour cloning.
pub const MAX_AWAC_TEMPERATURE: f64 = 100.0;
/// AWAC's weights are clipped at this multiple of their batch mean, so that one row
/// with an outlying advantage cannot be the whole update (AWAC clips at 20 too).
pub const MAX_AWAC_WEIGHT: f64 = 20.0;

impl Section for DdpgConfig {
    fn fields(&self) -> Vec<Field> {
        let bonus = match self.reward_bonus {
            RewardBonus::Constant(b) => Some(b),
            RewardBonus::None | RewardBonus::GoalDistance => None,
        };
        vec![
            Field::new("ddpg.gamma", self.gamma, Valid::PROBABILITY),
            // tau = 0 would freeze the target networks.
            Field::new("ddpg.tau", self.tau, Valid::above(0.0, 1.0)),
            // Adam steps above 1 diverge on any network.
            Field::new("ddpg.actor_lr", self.actor_lr, Valid::above(0.0, 1.0)),
            Field::new("ddpg.critic_lr", self.critic_lr, Valid::above(0.0, 1.0)),
            Field::new("ddpg.batch_size", self.batch_size, Valid::whole(1, MAX_BATCH)),
            // 0 would make NS-RL's improvement step return its policies unchanged.
            Field::new("ddpg.steps_per_improvement", self.steps_per_improvement, Valid::whole(1, MAX_STEPS_PER_IMPROVEMENT)),
            Field::maybe("ddpg.reward_bonus.constant", bonus, Valid::real(-MAX_REWARD_SCALE, MAX_REWARD_SCALE)),
            Field::maybe("ddpg.target_action_clip", self.target_action_clip, Valid::above(0.0, MAX_REWARD_SCALE)),
            Field::new("ddpg.replay_capacity", self.replay_capacity, Valid::whole(1, MAX_REPLAY)),
            Field::new("ddpg.hindsight", self.hindsight, Valid::PROBABILITY),
            Field::new("ddpg.actor_anchor", self.actor_anchor, Valid::real(0.0, MAX_ACTOR_ANCHOR)),
            Field::new("ddpg.awac_temperature", self.awac_temperature, Valid::real(0.0, MAX_AWAC_TEMPERATURE)),
        ]
    }

    fn rules(&self) -> Vec<Rule> {
        vec![Rule::new(self.actor_anchor == 0.0 || self.awac_temperature == 0.0, || {
            format!("ddpg.actor_anchor = {} and ddpg.awac_temperature = {}: the anchor shapes DDPG's actor loss, which AWAC replaces; set one of them to 0", self.actor_anchor, self.awac_temperature)
        })]
    }
}

impl Default for DdpgConfig {
    fn default() -> DdpgConfig {
        DdpgConfig::paper()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_parse_and_default_to_paper() {
        for p in Preset::ALL {
            assert_eq!(p.to_string().parse::<Preset>().unwrap(), p);
        }
        assert_eq!(Preset::default(), Preset::Paper);
        assert_eq!(DdpgConfig::default(), DdpgConfig::preset(Preset::Paper));
    }

    #[test]
    fn presets_hold_spec_values() {
        let a = DdpgConfig::preset(Preset::AuthorsCode);
        assert_eq!((a.gamma, a.tau, a.actor_lr, a.critic_lr, a.batch_size), (0.99, 0.05, 1e-4, 1e-4, 32));
        assert_eq!((a.replay_capacity, a.replay_kind), (10_000, ReplayKind::Fifo));
        assert_eq!(a.target_action_clip, Some(30.0));
        assert!(!a.terminal_at_episode_end);
        assert_eq!(a.reward_bonus.value([3.0, 4.0]), 0.0);

        let p = DdpgConfig::preset(Preset::Paper);
        assert!(p.terminal_at_episode_end && p.tau < 0.05);
        assert_eq!(p.replay_kind, ReplayKind::KeepAll);
        assert_eq!(p.reward_bonus.value([3.0, 4.0]), 5.0);
        assert_eq!(p.steps_per_improvement, 100);
        p.validate().unwrap();
        a.validate().unwrap();
        assert_eq!((p.hindsight, a.hindsight), (0.0, 0.0), "neither source relabels goals");

        let plus = DdpgConfig::preset(Preset::NsrlPlus);
        assert_eq!(plus, DdpgConfig { hindsight: 0.5, replay_capacity: 100_000, tau: 0.005, ..a });
        plus.validate().unwrap();
    }

    /// A run directory written before hindsight, the anchor and AWAC were fields reads
    /// as the sources' DDPG: all three 0.
    #[test]
    fn an_older_config_without_the_later_fields_reads_as_plain_ddpg() {
        for p in Preset::ALL {
            let mut v = serde_json::to_value(DdpgConfig::preset(p)).unwrap();
            for later in ["hindsight", "actor_anchor", "awac_temperature"] {
                v.as_object_mut().unwrap().remove(later).expect(later);
            }
            let old = serde_json::from_value::<DdpgConfig>(v).unwrap();
            assert_eq!(old, DdpgConfig { hindsight: 0.0, actor_anchor: 0.0, awac_temperature: 0.0, ..DdpgConfig::preset(p) });
        }
    }

    #[test]
    fn an_anchor_and_awac_at_once_are_refused() {
        let both = DdpgConfig { actor_anchor: 1.0, awac_temperature: 1.0, ..DdpgConfig::paper() };
        let err = both.validate().unwrap_err();
        assert!(crate::cli::is_bad_input(&err) && err.to_string().contains("set one of them to 0"), "{err:#}");
        DdpgConfig { awac_temperature: 1.0, ..DdpgConfig::paper() }.validate().unwrap();
    }

    #[test]
    fn config_round_trips_through_json_and_rejects_unknown_fields() {
        for p in Preset::ALL {
            let c = DdpgConfig::preset(p);
            let text = serde_json::to_string(&c).unwrap();
            assert_eq!(serde_json::from_str::<DdpgConfig>(&text).unwrap(), c);
        }
        let mut v = serde_json::to_value(DdpgConfig::paper()).unwrap();
        v["gama"] = serde_json::json!(0.9);
        let err = serde_json::from_value::<DdpgConfig>(v).unwrap_err().to_string();
        assert!(err.contains("gama"), "{err}");
    }

    #[test]
    fn validate_names_the_bad_field() {
        let mut c = DdpgConfig::paper();
        c.tau = 0.0;
        assert!(c.validate().unwrap_err().to_string().contains("tau"));
        let mut c = DdpgConfig::paper();
        c.batch_size = 0;
        assert!(c.validate().unwrap_err().to_string().contains("batch_size"));
    }
}
