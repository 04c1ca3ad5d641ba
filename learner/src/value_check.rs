//! How well a critic's values match what an episode really earned
//! (docs/reference.md#value-check): Q(s_t, a_t, g) against the discounted return G_t of the
//! same recorded episode, both under the DDPG's own reward r = -||s'[0..2] - g|| + b.
//!
//! The episodes the check reads are held out of the replay, and the critic is first
//! fitted to the policy that produced each one (`Ddpg::evaluate_policy`), so a deterministic
//! env and policy make G_t that policy's true Q at (s_t, a_t): what is left is the
//! critic's error, not the difference between two policies' values.

use serde::Serialize;
use shared::config::DdpgConfig;
use shared::env::OBS_DIM;

use crate::critic::GOAL_DIM;

/// G_t for every transition of an episode with observations `obs` (one row more than it has
/// transitions), at `goal`.
///
/// Where the DDPG bootstraps past an episode's end (`terminal_at_episode_end` false), the
/// return past the last step is taken as an ant resting where the episode left it:
/// r_{T-1} / (1 - gamma) from the last transition on, exact for an ant that stops there.
pub fn discounted_returns(config: &DdpgConfig, obs: &[[f32; OBS_DIM]], goal: [f32; GOAL_DIM]) -> Vec<f64> {
    let rewards = crate::ddpg::episode_rewards(config, obs, goal);
    // The return after the last transition: none, or the resting tail, so that
    // G_{T-1} = r_{T-1} + gamma r_{T-1} / (1 - gamma) = r_{T-1} / (1 - gamma).
    let mut next = match rewards.last() {
        Some(&last) if !config.terminal_at_episode_end => last / (1.0 - config.gamma),
        _ => 0.0,
    };
    let mut returns: Vec<f64> = rewards
        .iter()
        .rev()
        .map(|r| {
            next = r + config.gamma * next;
            next
        })
        .collect();
    returns.reverse();
    returns
}

/// Q against G over one episode's transitions.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct ValueFit {
    pub mean_q: f64,
    pub mean_return: f64,
    /// mean(Q - G): how far the critic over- (positive) or under-estimates.
    pub bias: f64,
    /// sqrt(mean((Q - G)^2)).
    pub rmse: f64,
    /// Pearson's r of Q and G over the episode's steps: whether the critic orders the states
    /// of the episode as their returns do, whatever its offset. NaN where either is constant.
    pub correlation: f64,
    /// Q and G at the first step, from the start state: what the critic thinks the whole
    /// episode is worth.
    pub first_q: f64,
    pub first_return: f64,
}

pub fn value_fit(q: &[f32], returns: &[f64]) -> ValueFit {
    assert_eq!(q.len(), returns.len(), "one Q per return");
    assert!(!q.is_empty(), "an episode has at least one transition");
    let n = q.len() as f64;
    let q: Vec<f64> = q.iter().map(|&v| f64::from(v)).collect();
    let mean_q = q.iter().sum::<f64>() / n;
    let mean_return = returns.iter().sum::<f64>() / n;
    let (mut error2, mut cov, mut var_q, mut var_g) = (0.0, 0.0, 0.0, 0.0);
    for (&qv, &g) in q.iter().zip(returns) {
        error2 += (qv - g).powi(2);
        cov += (qv - mean_q) * (g - mean_return);
        var_q += (qv - mean_q).powi(2);
        var_g += (g - mean_return).powi(2);
    }
    let correlation = if var_q > 0.0 && var_g > 0.0 { cov / (var_q * var_g).sqrt() } else { f64::NAN };
    ValueFit { mean_q, mean_return, bias: mean_q - mean_return, rmse: (error2 / n).sqrt(), correlation, first_q: q[0], first_return: returns[0] }
}

/// The update counts at which a fit of `steps` updates is reported: 0, then doubling up to
/// `steps` (steps/16, steps/8, ..., steps), without repeats.
pub fn report_points(steps: usize) -> Vec<usize> {
    let mut points: Vec<usize> = (0..=4).rev().map(|j| steps >> j).collect();
    points.insert(0, 0);
    points.dedup();
    points
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::{Preset, RewardBonus};

    fn at(xy: [f32; 2]) -> [f32; OBS_DIM] {
        std::array::from_fn(|k| if k < 2 { xy[k] } else { 0.7 })
    }

    #[test]
    fn returns_of_a_three_step_episode_worked_by_hand() {
        // Positions after each step: 3, 2 and 1 from the goal at the origin.
        let obs = [at([9.0, 9.0]), at([3.0, 0.0]), at([0.0, 2.0]), at([-1.0, 0.0])];
        let terminal = DdpgConfig { gamma: 0.5, reward_bonus: RewardBonus::None, terminal_at_episode_end: true, ..DdpgConfig::preset(Preset::Paper) };
        // r = -3, -2, -1: G_2 = -1, G_1 = -2 + 0.5 (-1) = -2.5, G_0 = -3 + 0.5 (-2.5) = -4.25.
        assert_eq!(discounted_returns(&terminal, &obs, [0.0, 0.0]), vec![-4.25, -2.5, -1.0]);
        // b = 4: r = 1, 2, 3: G = 1 + 0.5 (2 + 0.5 * 3), 2 + 0.5 * 3, 3.
        let bonus = DdpgConfig { reward_bonus: RewardBonus::Constant(4.0), ..terminal.clone() };
        assert_eq!(discounted_returns(&bonus, &obs, [0.0, 0.0]), vec![2.75, 3.5, 3.0]);
        // Bootstrapping past the end: the last step's -1 for ever is -1 / (1 - 0.5) = -2.
        let resting = DdpgConfig { terminal_at_episode_end: false, ..terminal };
        assert_eq!(discounted_returns(&resting, &obs, [0.0, 0.0]), vec![-3.0 + 0.5 * (-2.0 + 0.5 * -2.0), -2.0 + 0.5 * -2.0, -2.0]);
    }

    #[test]
    fn a_resting_ant_earns_the_same_return_at_every_step_without_a_terminal() {
        let obs = vec![at([4.0, 3.0]); 11];
        let config = DdpgConfig { terminal_at_episode_end: false, ..DdpgConfig::preset(Preset::AuthorsCode) };
        for g in discounted_returns(&config, &obs, [0.0, 0.0]) {
            assert!((g - -5.0 / (1.0 - config.gamma)).abs() < 1e-9, "{g}");
        }
    }

    #[test]
    fn fit_of_worked_values() {
        let fit = value_fit(&[1.0, 2.0, 3.0], &[2.0, 4.0, 6.0]);
        assert_eq!((fit.mean_q, fit.mean_return, fit.bias), (2.0, 4.0, -2.0));
        // Errors -1, -2, -3: sqrt(14 / 3).
        assert!((fit.rmse - (14.0f64 / 3.0).sqrt()).abs() < 1e-12);
        assert!((fit.correlation - 1.0).abs() < 1e-12);
        assert_eq!((fit.first_q, fit.first_return), (1.0, 2.0));
        assert!((value_fit(&[3.0, 2.0, 1.0], &[2.0, 4.0, 6.0]).correlation + 1.0).abs() < 1e-12);
        assert!(value_fit(&[5.0, 5.0], &[1.0, 2.0]).correlation.is_nan());
    }

    #[test]
    fn reports_double_up_to_the_fit() {
        assert_eq!(report_points(1600), vec![0, 100, 200, 400, 800, 1600]);
        assert_eq!(report_points(3), vec![0, 1, 3]);
        assert_eq!(report_points(0), vec![0]);
    }
}
