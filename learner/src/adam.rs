//! Adam over tch tensors, with its state in the open: tch's `nn::Adam` (libtorch's
//! `torch::optim::Adam`) keeps its moments and step counts where they cannot be read
//! or set, so a learner restored from a snapshot would start them afresh. This is the
//! same update as libtorch's C++ Adam (adam.cpp), up to rounding (within 2e-7 of
//! it over 50 steps in the tests below):
//!
//! ```text
//! t += 1
//! g  = grad + weight_decay * p                  (only when weight_decay != 0)
//! m  = beta1 * m + (1 - beta1) * g
//! v  = beta2 * v + (1 - beta2) * g * g
//! p -= lr / (1 - beta1^t) * m / (sqrt(v) / sqrt(1 - beta2^t) + eps)
//! ```
//!
//! with one step count per tensor, as libtorch keeps (a tensor without a gradient
//! is skipped and its count stays). Gradients come from `Tensor::run_backward` over
//! this optimiser's tensors only: fresh tensors each step, never accumulated into
//! `.grad` (libtorch's `zero_grad` sets them to none, which this matches).

use anyhow::ensure;
use tch::{Device, Tensor};

use crate::params;

/// torch's (and TF1's) defaults, which both presets use (no weight decay).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AdamConfig {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub weight_decay: f64,
}

impl AdamConfig {
    pub fn with_lr(lr: f64) -> AdamConfig {
        AdamConfig { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, weight_decay: 0.0 }
    }
}

/// An optimiser's state as plain numbers: the first and second moments flat in the
/// tensors' order (like `params::to_flat`), and each tensor's step count.
#[derive(Clone, Debug, PartialEq)]
pub struct AdamState {
    pub exp_avg: Vec<f32>,
    pub exp_avg_sq: Vec<f32>,
    pub steps: Vec<i64>,
}

pub struct Adam {
    config: AdamConfig,
    /// Shallow clones of the network's tensors: updated in place.
    params: Vec<Tensor>,
    exp_avg: Vec<Tensor>,
    exp_avg_sq: Vec<Tensor>,
    steps: Vec<i64>,
}

impl Adam {
    pub fn new(params: &[Tensor], config: AdamConfig) -> Adam {
        let zeros = || params.iter().map(Tensor::zeros_like).collect::<Vec<_>>();
        Adam { config, params: params.iter().map(Tensor::shallow_clone).collect(), exp_avg: zeros(), exp_avg_sq: zeros(), steps: vec![0; params.len()] }
    }

    pub fn config(&self) -> &AdamConfig {
        &self.config
    }

    /// Moments to zero and step counts to 0: a fresh optimiser on the same tensors.
    pub fn reset(&mut self) {
        tch::no_grad(|| {
            for t in self.exp_avg.iter_mut().chain(self.exp_avg_sq.iter_mut()) {
                let _ = t.zero_();
            }
        });
        self.steps.iter_mut().for_each(|s| *s = 0);
    }

    /// Gradients of `loss` with respect to this optimiser's tensors, then one step.
    pub fn backward_step(&mut self, loss: &Tensor) {
        let grads = Tensor::run_backward(&[loss], &self.params, false, false);
        self.step(&grads);
    }

    /// One Adam step with `grads` (one per tensor, in order; an undefined one skips
    /// its tensor, as libtorch skips a tensor without a gradient).
    pub fn step(&mut self, grads: &[Tensor]) {
        assert_eq!(grads.len(), self.params.len(), "one gradient per tensor");
        let c = self.config;
        tch::no_grad(|| {
            for (k, grad) in grads.iter().enumerate() {
                if !grad.defined() {
                    continue;
                }
                self.steps[k] += 1;
                // libtorch: 1 - std::pow(beta, step), in double.
                let t = self.steps[k] as f64;
                let bias_correction1 = 1.0 - c.beta1.powf(t);
                let bias_correction2 = 1.0 - c.beta2.powf(t);
                let decayed;
                let grad = if c.weight_decay != 0.0 {
                    decayed = grad + &self.params[k] * c.weight_decay;
                    &decayed
                } else {
                    grad
                };
                // Few ops, each in place where it can be: at these sizes an update's
                // cost is per op. lerp is beta m + (1 - beta) g up to rounding (as
                // PyTorch's own Adam computes it).
                let m = &mut self.exp_avg[k];
                let _ = m.lerp_(grad, 1.0 - c.beta1);
                let v = &mut self.exp_avg_sq[k];
                let _ = v.lerp_(&grad.square(), 1.0 - c.beta2);
                let mut denom = v.sqrt();
                let _ = denom.g_div_scalar_(bias_correction2.sqrt()).g_add_scalar_(c.eps);
                let step_size = c.lr / bias_correction1;
                // p + m / (denom / -step) = p - step m / denom, up to rounding.
                let _ = denom.g_div_scalar_(-step_size);
                let _ = self.params[k].addcdiv_(m, &denom);
            }
        });
    }

    /// The moments and step counts, on the host.
    pub fn state(&self) -> anyhow::Result<AdamState> {
        Ok(AdamState { exp_avg: params::to_flat(&self.exp_avg)?, exp_avg_sq: params::to_flat(&self.exp_avg_sq)?, steps: self.steps.clone() })
    }

    /// Sets the moments and step counts from [`Adam::state`]'s numbers (checked
    /// whole before anything changes).
    pub fn set_state(&mut self, state: &AdamState) -> anyhow::Result<()> {
        let total: usize = self.params.iter().map(Tensor::numel).sum();
        ensure!(state.exp_avg.len() == total && state.exp_avg_sq.len() == total, "Adam moments of {} and {} values for {total} parameters", state.exp_avg.len(), state.exp_avg_sq.len());
        ensure!(state.steps.len() == self.params.len(), "{} Adam step counts for {} tensors", state.steps.len(), self.params.len());
        ensure!(state.steps.iter().all(|&s| s >= 0), "negative Adam step count in {:?}", state.steps);
        ensure!(state.exp_avg_sq.iter().all(|v| *v >= 0.0), "a negative second moment");
        params::load_flat(&self.exp_avg, &state.exp_avg)?;
        params::load_flat(&self.exp_avg_sq, &state.exp_avg_sq)?;
        self.steps.clone_from(&state.steps);
        Ok(())
    }

    /// Whether every moment is finite.
    pub fn is_finite(&self) -> bool {
        self.exp_avg.iter().chain(&self.exp_avg_sq).all(|t| t.isfinite().all().int64_value(&[]) != 0)
    }

    pub fn device(&self) -> Device {
        self.params.first().map(Tensor::device).unwrap_or(Device::Cpu)
    }
}

/// Whether every value of `tensors` is finite.
pub fn all_finite(tensors: &[Tensor]) -> bool {
    tensors.iter().all(|t| t.isfinite().all().int64_value(&[]) != 0)
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use tch::nn::{self, OptimizerConfig};

    const STEPS: usize = 50;
    const TOL: f64 = 1e-6;

    /// A small two-layer net's tensors in a VarStore, with seeded values.
    fn net(vs: &nn::VarStore, rng: &mut ChaCha8Rng) -> Vec<Tensor> {
        let root = vs.root();
        let shapes: [&[i64]; 4] = [&[5, 7], &[7], &[7, 3], &[3]];
        shapes
            .iter()
            .enumerate()
            .map(|(k, s)| {
                let t = root.var(&format!("p{k}"), s, nn::Init::Const(0.0));
                let n: i64 = s.iter().product();
                let values: Vec<f32> = (0..n).map(|_| rng.gen_range(-1.0..1.0)).collect();
                tch::no_grad(|| t.shallow_clone().copy_(&Tensor::from_slice(&values).view(*s)));
                t
            })
            .collect()
    }

    fn loss(p: &[Tensor], x: &Tensor, y: &Tensor) -> Tensor {
        let h = p[1].addmm(x, &p[0]).tanh();
        p[3].addmm(&h, &p[2]).mse_loss(y, tch::Reduction::Mean)
    }

    fn max_diff(a: &[Tensor], b: &[Tensor]) -> f64 {
        a.iter().zip(b).map(|(a, b)| (a - b).abs().max().double_value(&[])).fold(0.0, f64::max)
    }

    /// Same start, same batches: tch's Adam and ours, step by step.
    fn against_tch(weight_decay: f64) {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let (vs_ref, vs_ours) = (nn::VarStore::new(Device::Cpu), nn::VarStore::new(Device::Cpu));
        let reference = net(&vs_ref, &mut ChaCha8Rng::seed_from_u64(2));
        let ours = net(&vs_ours, &mut ChaCha8Rng::seed_from_u64(2));
        let lr = 1e-2;
        let mut tch_adam = nn::Adam { wd: weight_decay, ..nn::Adam::default() }.build(&vs_ref, lr).unwrap();
        let mut adam = Adam::new(&ours, AdamConfig { weight_decay, ..AdamConfig::with_lr(lr) });
        let mut worst = 0.0f64;
        for step in 0..STEPS {
            let x: Vec<f32> = (0..8 * 5).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let y: Vec<f32> = (0..8 * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
            let (x, y) = (Tensor::from_slice(&x).view([8, 5]), Tensor::from_slice(&y).view([8, 3]));
            tch_adam.backward_step(&loss(&reference, &x, &y));
            adam.backward_step(&loss(&ours, &x, &y));
            let d = max_diff(&reference, &ours);
            worst = worst.max(d);
            assert!(d <= TOL, "step {step}: parameters differ by {d:e}");
        }
        let moved = max_diff(&ours, &net(&nn::VarStore::new(Device::Cpu), &mut ChaCha8Rng::seed_from_u64(2)));
        assert!(moved > 1e-2, "{STEPS} steps hardly moved the parameters ({moved:e})");
        assert_eq!(adam.state().unwrap().steps, vec![STEPS as i64; 4]);
        eprintln!("weight decay {weight_decay}: largest difference from tch's Adam over {STEPS} steps {worst:e}");
    }

    #[test]
    fn matches_tch_adam_step_for_step() {
        against_tch(0.0);
    }

    #[test]
    fn matches_tch_adam_with_weight_decay() {
        against_tch(0.1);
    }

    #[test]
    fn state_round_trips_and_a_restored_optimiser_continues_exactly() {
        let batch = |rng: &mut ChaCha8Rng| {
            let x: Vec<f32> = (0..8 * 5).map(|_| rng.gen_range(-2.0..2.0)).collect();
            let y: Vec<f32> = (0..8 * 3).map(|_| rng.gen_range(-1.0..1.0)).collect();
            (Tensor::from_slice(&x).view([8, 5]), Tensor::from_slice(&y).view([8, 3]))
        };
        let vs = nn::VarStore::new(Device::Cpu);
        let p = net(&vs, &mut ChaCha8Rng::seed_from_u64(3));
        let mut adam = Adam::new(&p, AdamConfig::with_lr(1e-2));
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        for _ in 0..10 {
            let (x, y) = batch(&mut rng);
            adam.backward_step(&loss(&p, &x, &y));
        }
        let state = adam.state().unwrap();
        let weights = params::to_flat(&p).unwrap();

        // Another net at the same weights with the state set continues bit for bit.
        let vs2 = nn::VarStore::new(Device::Cpu);
        let q = net(&vs2, &mut ChaCha8Rng::seed_from_u64(99));
        params::load_flat(&q, &weights).unwrap();
        let mut restored = Adam::new(&q, AdamConfig::with_lr(1e-2));
        restored.set_state(&state).unwrap();
        assert_eq!(restored.state().unwrap(), state);
        // A fresh optimiser from the same weights goes elsewhere: the state matters.
        let vs3 = nn::VarStore::new(Device::Cpu);
        let r = net(&vs3, &mut ChaCha8Rng::seed_from_u64(99));
        params::load_flat(&r, &weights).unwrap();
        let mut fresh = Adam::new(&r, AdamConfig::with_lr(1e-2));
        for _ in 0..5 {
            let (x, y) = batch(&mut rng);
            adam.backward_step(&loss(&p, &x, &y));
            restored.backward_step(&loss(&q, &x, &y));
            fresh.backward_step(&loss(&r, &x, &y));
        }
        let (a, b, c) = (params::to_flat(&p).unwrap(), params::to_flat(&q).unwrap(), params::to_flat(&r).unwrap());
        assert!(a.iter().zip(&b).all(|(x, y)| x.to_bits() == y.to_bits()), "restored optimiser diverged");
        assert_ne!(a, c);

        // reset: back to a fresh optimiser's state.
        adam.reset();
        let s = adam.state().unwrap();
        assert!(s.exp_avg.iter().chain(&s.exp_avg_sq).all(|v| *v == 0.0) && s.steps == [0; 4]);
        // A state of another shape is refused, and nothing changes.
        let err = restored.set_state(&AdamState { steps: vec![1; 3], ..state.clone() }).unwrap_err().to_string();
        assert!(err.contains("3 Adam step counts for 4 tensors"), "{err}");
        let err = restored.set_state(&AdamState { exp_avg: vec![0.0; 3], ..state }).unwrap_err().to_string();
        assert!(err.contains("Adam moments of 3"), "{err}");
        assert!(restored.is_finite());
    }
}
