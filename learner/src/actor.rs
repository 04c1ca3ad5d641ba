//! The policy MLP of docs/reference.md#policy in tch, in exactly `shared::policy`'s flat layout:
//! W1[30x64] row-major with one row per input (y = x W + b), b1[64], W2[64x64],
//! b2[64], W3[64x8], b3[8]; ReLU, ReLU, then ACTION_BOUND * tanh. A policy moves
//! between the plain-Rust evaluator and this actor as 6664 floats, unchanged.

use shared::env::ACTION_BOUND;
use shared::policy::{LAYERS, PARAM_COUNT, TENSOR_NAMES};
use tch::{Device, Tensor};

use crate::params::Layers;

/// The policy's layers (W1, b1, W2, b2, W3, b3: the flat layout's order) and its forward pass.
pub struct TchActor {
    layers: Layers,
}

impl TchActor {
    /// An all-zero actor; [`Layers::load_flat`] gives it a policy. (NS-RL never
    /// trains an actor from its own initialisation: every improvement starts by
    /// copying an individual in.)
    pub fn new(device: Device) -> TchActor {
        let layers = Layers::zeros(device, &LAYERS);
        debug_assert_eq!(layers.params().iter().map(Tensor::numel).sum::<usize>(), PARAM_COUNT);
        debug_assert!(layers.var_store().variables().keys().all(|name| TENSOR_NAMES.contains(&name.as_str())));
        TchActor { layers }
    }

    pub fn from_flat(flat: &[f32], device: Device) -> anyhow::Result<TchActor> {
        let actor = TchActor::new(device);
        actor.load_flat(flat)?;
        Ok(actor)
    }

    /// Actions for a batch of observations [B, OBS_DIM] -> [B, ACT_DIM].
    pub fn forward(&self, obs: &Tensor) -> Tensor {
        let [w1, b1, w2, b2, w3, b3] = self.params() else { unreachable!("three layers") };
        // addmm(b, x, W) = b + x W in one op; the cost here is per-op overhead.
        let h1 = b1.addmm(obs, w1).relu();
        let h2 = b2.addmm(&h1, w2).relu();
        b3.addmm(&h2, w3).tanh() * f64::from(ACTION_BOUND)
    }
}

crate::params::deref_to_layers!(TchActor);

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared::env::{ACT_DIM, OBS_DIM};
    use shared::policy::Policy;

    #[test]
    fn flat_round_trip_is_bit_exact() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        let mut flat = Policy::random(&mut rng).params().to_vec();
        // Values that a sloppy path (f64 detour, reordering) would change.
        flat[0] = f32::MIN_POSITIVE;
        flat[1] = -0.0;
        flat[PARAM_COUNT - 1] = 1.0 + f32::EPSILON;
        let actor = TchActor::from_flat(&flat, Device::Cpu).unwrap();
        let back = actor.to_flat().unwrap();
        assert_eq!(back.len(), PARAM_COUNT);
        for (i, (a, b)) in flat.iter().zip(&back).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "parameter {i}");
        }
    }

    #[test]
    fn layout_matches_the_flat_offsets() {
        // Parameter k holds the value k: each tensor must see its own slice.
        let flat: Vec<f32> = (0..PARAM_COUNT).map(|k| k as f32).collect();
        let actor = TchActor::from_flat(&flat, Device::Cpu).unwrap();
        let w1 = &actor.params()[0];
        // W1 row-major [30 x 64]: element (i, j) is flat[i * 64 + j].
        assert_eq!(w1.size(), [30, 64]);
        assert_eq!(w1.double_value(&[2, 5]), (2 * 64 + 5) as f64);
        let b1 = &actor.params()[1];
        assert_eq!(b1.double_value(&[0]), (30 * 64) as f64);
        let b3 = &actor.params()[5];
        assert_eq!(b3.double_value(&[7]), (PARAM_COUNT - 1) as f64);
    }

    #[test]
    fn wrong_length_is_rejected() {
        let err = TchActor::from_flat(&[0.0; 10], Device::Cpu).err().unwrap().to_string();
        assert!(err.contains("6664"), "{err}");
    }

    /// Agreement within 1e-5 of the action bound, i.e. 1e-5 on the tanh output
    /// before the fixed x30. An absolute 1e-5 on the actions themselves is ~5 ulps
    /// of f32 at 30: libtorch's GEMM sums in another order (and with FMA) than the
    /// plain loop, which moves a pre-activation by a few ulps of the sum of its
    /// terms' magnitudes; after x30 that was seen at 2.7e-5 (1.858 vs 1.858).
    #[test]
    fn forward_agrees_with_plain_rust_policy() {
        const TOL: f32 = 1e-5 * ACTION_BOUND;
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let batch = 64;
        let mut worst = 0.0f32;
        for _ in 0..20 {
            let policy = Policy::random(&mut rng);
            let actor = TchActor::from_flat(policy.params(), Device::Cpu).unwrap();
            // Mixed scales: small inputs keep tanh unsaturated so differences are
            // not hidden by saturation; large ones exercise it.
            let scale = if rng.gen_bool(0.5) { 0.05 } else { 2.0 };
            let obs: Vec<[f32; OBS_DIM]> = (0..batch).map(|_| std::array::from_fn(|_| rng.gen_range(-scale..scale))).collect();
            let flat_obs: Vec<f32> = obs.iter().flatten().copied().collect();
            let t_obs = Tensor::from_slice(&flat_obs).view([batch as i64, OBS_DIM as i64]);
            let t_act = tch::no_grad(|| actor.forward(&t_obs));
            let got: Vec<f32> = Vec::try_from(&t_act.reshape([-1])).unwrap();
            for (b, o) in obs.iter().enumerate() {
                let mut want = [0.0f32; ACT_DIM];
                policy.act(o, &mut want);
                for j in 0..ACT_DIM {
                    let d = (got[b * ACT_DIM + j] - want[j]).abs();
                    worst = worst.max(d);
                    assert!(d < TOL, "obs {b} action {j}: tch {} vs rust {}", got[b * ACT_DIM + j], want[j]);
                }
            }
        }
        eprintln!("largest tch/rust action difference: {worst:e} (tolerance {TOL:e})");
    }
}
