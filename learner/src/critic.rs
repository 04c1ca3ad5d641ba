//! The goal-conditioned critic of docs/reference.md#ddpg (a UVFA): Q(s[30], a[8], g[2]) ->
//! 64 -> 64 (ReLU) -> 1. Initialised as the authors' code does (TF slim's
//! defaults): Xavier-uniform weights, zero biases. The weights are drawn from the
//! caller's seeded RNG, not torch's global generator, so two critics made from
//! one seed are identical even while other threads use torch.

use rand::Rng;
use shared::env::{ACT_DIM, OBS_DIM};
use tch::{Device, Tensor};

use crate::params::{self, Layers};

/// A goal is a target BC: the final torso (x, y).
pub const GOAL_DIM: usize = 2;
pub const CRITIC_HIDDEN: usize = 64;
/// The critic reads [s, a, g] concatenated.
pub const CRITIC_INPUT: usize = OBS_DIM + ACT_DIM + GOAL_DIM;
/// (inputs, outputs) of each dense layer, in parameter order.
pub const CRITIC_LAYERS: [(usize, usize); 3] = [(CRITIC_INPUT, CRITIC_HIDDEN), (CRITIC_HIDDEN, CRITIC_HIDDEN), (CRITIC_HIDDEN, 1)];

/// One goal as the critic's goal input for `rows` rows [rows, 2]: expand is a view, no copy.
pub fn goal_rows(goal: [f32; GOAL_DIM], rows: usize, device: Device) -> Tensor {
    Tensor::from_slice(&goal).to_device(device).view([1, GOAL_DIM as i64]).expand([rows as i64, GOAL_DIM as i64], false)
}

/// The critic's layers (W1, b1, W2, b2, W3, b3) and its forward pass.
pub struct Critic {
    layers: Layers,
}

impl Critic {
    /// Xavier-uniform weights: U(-l, l) with l = sqrt(6 / (fan_in + fan_out)); zero biases.
    pub fn new(device: Device, rng: &mut impl Rng) -> Critic {
        let critic = Critic::zeros(device);
        tch::no_grad(|| {
            for (k, &(fan_in, fan_out)) in CRITIC_LAYERS.iter().enumerate() {
                let limit = (6.0 / (fan_in + fan_out) as f64).sqrt() as f32;
                let values: Vec<f32> = (0..fan_in * fan_out).map(|_| rng.gen_range(-limit..=limit)).collect();
                let w = Tensor::from_slice(&values).view([fan_in as i64, fan_out as i64]).to_device(device);
                critic.params()[2 * k].shallow_clone().copy_(&w);
            }
        });
        critic
    }

    fn zeros(device: Device) -> Critic {
        Critic { layers: Layers::zeros(device, &CRITIC_LAYERS) }
    }

    /// Q values [B, 1] for obs [B, OBS_DIM], actions [B, ACT_DIM], goals [B, GOAL_DIM].
    pub fn forward(&self, obs: &Tensor, act: &Tensor, goal: &Tensor) -> Tensor {
        let [w1, b1, w2, b2, w3, b3] = self.params() else { unreachable!("three layers") };
        let x = Tensor::cat(&[obs, act, goal], 1);
        let h1 = b1.addmm(&x, w1).relu();
        let h2 = b2.addmm(&h1, w2).relu();
        b3.addmm(&h2, w3)
    }

    /// A copy with the same weights (the target critic starts as one).
    pub fn duplicate(&self) -> Critic {
        let copy = Critic::zeros(self.device());
        params::hard_copy(copy.params(), self.params());
        copy
    }
}

crate::params::deref_to_layers!(Critic);

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn init_is_xavier_uniform_with_zero_bias_and_seeded() {
        let critic = Critic::new(Device::Cpu, &mut ChaCha8Rng::seed_from_u64(3));
        for (k, &(fan_in, fan_out)) in CRITIC_LAYERS.iter().enumerate() {
            let limit = (6.0 / (fan_in + fan_out) as f64).sqrt();
            let w: Vec<f32> = Vec::try_from(&critic.params()[2 * k].reshape([-1])).unwrap();
            let max = w.iter().fold(0.0f32, |m, v| m.max(v.abs())) as f64;
            // Uniform on [-l, l]: the extremes come close to l, never past it.
            assert!(max <= limit && max > 0.9 * limit, "layer {k}: max |w| {max}, limit {limit}");
            let var = w.iter().map(|v| (*v as f64).powi(2)).sum::<f64>() / w.len() as f64;
            let want = limit * limit / 3.0;
            assert!((var - want).abs() < 0.25 * want, "layer {k}: var {var}, want {want}");
            let b: Vec<f32> = Vec::try_from(&critic.params()[2 * k + 1]).unwrap();
            assert!(b.iter().all(|v| *v == 0.0));
        }
        let again = Critic::new(Device::Cpu, &mut ChaCha8Rng::seed_from_u64(3));
        assert_eq!(critic.to_flat().unwrap(), again.to_flat().unwrap());
        let other = Critic::new(Device::Cpu, &mut ChaCha8Rng::seed_from_u64(4));
        assert_ne!(critic.to_flat().unwrap(), other.to_flat().unwrap());
        assert_eq!(critic.duplicate().to_flat().unwrap(), critic.to_flat().unwrap());
    }

    #[test]
    fn forward_reads_state_action_and_goal() {
        let critic = Critic::new(Device::Cpu, &mut ChaCha8Rng::seed_from_u64(9));
        let obs = Tensor::randn([5, OBS_DIM as i64], (tch::Kind::Float, Device::Cpu));
        let act = Tensor::randn([5, ACT_DIM as i64], (tch::Kind::Float, Device::Cpu));
        let goal = Tensor::randn([5, GOAL_DIM as i64], (tch::Kind::Float, Device::Cpu));
        let q = critic.forward(&obs, &act, &goal);
        assert_eq!(q.size(), [5, 1]);
        // Each input part must reach the output.
        let moved_goal = critic.forward(&obs, &act, &(&goal + 1.0));
        let moved_act = critic.forward(&obs, &(&act + 1.0), &goal);
        assert!((&q - moved_goal).abs().max().double_value(&[]) > 1e-4);
        assert!((&q - moved_act).abs().max().double_value(&[]) > 1e-4);
    }
}
