//! Parameter-list helpers shared by the actor and the critic. Each network keeps
//! its tensors in a `Vec<Tensor>` in a fixed order (never `VarStore::variables()`,
//! which is a HashMap), so two networks of one shape pair up index by index.

use anyhow::{ensure, Context};
use tch::nn::{self, Init};
use tch::{Device, Kind, Tensor};

/// The weights of a dense network: W1, b1, W2, b2, ... in layout order, each W
/// [inputs x outputs] (y = x W + b), named w1, b1, w2, ... in its VarStore. The
/// actor and the critic each hold one and differ only in their forward pass.
pub struct Layers {
    vs: nn::VarStore,
    params: Vec<Tensor>,
}

impl Layers {
    /// All-zero layers of the given (inputs, outputs) shapes.
    pub fn zeros(device: Device, shapes: &[(usize, usize)]) -> Layers {
        let vs = nn::VarStore::new(device);
        let root = vs.root();
        let mut params = Vec::with_capacity(2 * shapes.len());
        for (k, &(fan_in, fan_out)) in shapes.iter().enumerate() {
            params.push(root.var(&format!("w{}", k + 1), &[fan_in as i64, fan_out as i64], Init::Const(0.0)));
            params.push(root.var(&format!("b{}", k + 1), &[fan_out as i64], Init::Const(0.0)));
        }
        Layers { vs, params }
    }

    /// The tensors in layout order.
    pub fn params(&self) -> &[Tensor] {
        &self.params
    }

    pub fn var_store(&self) -> &nn::VarStore {
        &self.vs
    }

    pub fn device(&self) -> Device {
        self.vs.device()
    }

    /// Stops gradient tracking (for a target network).
    pub fn freeze(&mut self) {
        self.vs.freeze();
    }

    /// Overwrites the weights with a flat vector, in place, so an optimiser built
    /// over these tensors keeps pointing at them.
    pub fn load_flat(&self, flat: &[f32]) -> anyhow::Result<()> {
        load_flat(&self.params, flat)
    }

    /// The weights as one flat vector, bit for bit.
    pub fn to_flat(&self) -> anyhow::Result<Vec<f32>> {
        to_flat(&self.params)
    }
}

/// A network is its layers plus a forward pass: this lets the network stand for
/// its layers (`actor.params()`, `critic.freeze()`), so neither repeats their accessors.
macro_rules! deref_to_layers {
    ($network:ty) => {
        impl std::ops::Deref for $network {
            type Target = $crate::params::Layers;
            fn deref(&self) -> &Self::Target {
                &self.layers
            }
        }

        impl std::ops::DerefMut for $network {
            fn deref_mut(&mut self) -> &mut Self::Target {
                &mut self.layers
            }
        }
    };
}
pub(crate) use deref_to_layers;

/// target <- source, in place (the tensors stay the optimiser's).
pub fn hard_copy(target: &[Tensor], source: &[Tensor]) {
    assert_eq!(target.len(), source.len(), "networks of different shapes");
    tch::no_grad(|| {
        for (t, s) in target.iter().zip(source) {
            t.shallow_clone().copy_(s);
        }
    });
}

/// target <- tau * source + (1 - tau) * target, in place: one lerp per tensor.
pub fn soft_update(target: &[Tensor], source: &[Tensor], tau: f64) {
    assert_eq!(target.len(), source.len(), "networks of different shapes");
    tch::no_grad(|| {
        for (t, s) in target.iter().zip(source) {
            let _ = t.shallow_clone().lerp_(s, tau);
        }
    });
}

/// Copies a flat f32 vector into `params` in order: one host-to-device copy of
/// the whole vector, then one copy per tensor. Exact (no arithmetic).
pub fn load_flat(params: &[Tensor], flat: &[f32]) -> anyhow::Result<()> {
    let total: usize = params.iter().map(Tensor::numel).sum();
    ensure!(flat.len() == total, "expected {total} parameters, got {}", flat.len());
    let device = params.first().map(Tensor::device).unwrap_or(Device::Cpu);
    let flat = Tensor::from_slice(flat).to_device(device);
    tch::no_grad(|| {
        let mut offset = 0i64;
        for p in params {
            let n = p.numel() as i64;
            p.shallow_clone().copy_(&flat.narrow(0, offset, n).view(p.size().as_slice()));
            offset += n;
        }
    });
    Ok(())
}

/// The parameters as one flat f32 vector, in order. Exact (no arithmetic).
pub fn to_flat(params: &[Tensor]) -> anyhow::Result<Vec<f32>> {
    let pieces: Vec<Tensor> = params.iter().map(|p| p.detach().reshape([-1])).collect();
    let flat = Tensor::cat(&pieces, 0).to_device(Device::Cpu).to_kind(Kind::Float);
    Vec::<f32>::try_from(&flat).context("cannot read parameters back from torch")
}
