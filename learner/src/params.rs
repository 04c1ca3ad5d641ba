//! Parameter-list helpers shared by the actor and the critic. Each network keeps
//! its tensors in a `Vec<Tensor>` in a fixed order (never `VarStore::variables()`,
//! which is a HashMap), so two networks of one shape pair up index by index.

use anyhow::{ensure, Context};
use tch::{Device, Kind, Tensor};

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
