//! The GA's mutation operators on a policy's genes (docs/reference.md#ga): shared by
//! the evolver's searches and by `sim-pool bc-spread`, which measures how far a
//! mutation moves a policy's behaviour.

use rand::Rng;
use rand_distr::{Distribution, Normal, StandardNormal};

use crate::config::Mutation;

impl Mutation {
    /// Applies one mutation to every gene it selects. Every draw comes from `rng`, so
    /// a fixed seed gives identical children.
    pub fn apply<R: Rng>(&self, genes: &mut [f32], rng: &mut R) {
        match *self {
            Mutation::Multiplicative { gene_prob, std } => {
                let factor = Normal::new(1.0f32, std as f32).expect("std validated finite and >= 0");
                for g in genes.iter_mut() {
                    if rng.gen_bool(gene_prob) {
                        *g *= factor.sample(rng);
                    }
                }
            }
            Mutation::Additive { sigma } => {
                let sigma = sigma as f32;
                for g in genes.iter_mut() {
                    let z: f32 = StandardNormal.sample(rng);
                    *g += sigma * z;
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn mean_std(v: &[f64]) -> (f64, f64) {
        let n = v.len() as f64;
        let mean = v.iter().sum::<f64>() / n;
        (mean, (v.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / (n - 1.0)).sqrt())
    }

    /// Genes away from 0, so that new / old recovers a factor precisely.
    fn signed_genes(rng: &mut ChaCha8Rng, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.gen_range(0.5f32..1.5) * if rng.gen_bool(0.5) { 1.0 } else { -1.0 }).collect()
    }

    #[test]
    fn multiplicative_mutation_rate_and_scale() {
        let mut rng = ChaCha8Rng::seed_from_u64(25);
        let before = signed_genes(&mut rng, 300_000);
        let mut after = before.clone();
        Mutation::Multiplicative { gene_prob: 0.9, std: 0.1 }.apply(&mut after, &mut rng);
        let factors: Vec<f64> =
            before.iter().zip(&after).filter(|(b, a)| a != b).map(|(&b, &a)| a as f64 / b as f64).collect();
        // Binomial sd of the changed fraction is 0.00055; of the factors' mean 0.0002, std 0.00014.
        let rate = factors.len() as f64 / before.len() as f64;
        assert!((rate - 0.9).abs() < 0.004, "changed fraction {rate}");
        let (mean, std) = mean_std(&factors);
        assert!((mean - 1.0).abs() < 0.002, "factor mean {mean}");
        assert!((std - 0.1).abs() < 0.002, "factor std {std}");
    }

    #[test]
    fn additive_mutation_changes_every_gene_by_sigma() {
        let mut rng = ChaCha8Rng::seed_from_u64(26);
        let before = signed_genes(&mut rng, 300_000);
        let mut after = before.clone();
        Mutation::Additive { sigma: 0.05 }.apply(&mut after, &mut rng);
        let deltas: Vec<f64> = before.iter().zip(&after).map(|(&b, &a)| a as f64 - b as f64).collect();
        let unchanged = deltas.iter().filter(|d| **d == 0.0).count();
        assert!(unchanged < 100, "{unchanged} genes unchanged");
        let (mean, std) = mean_std(&deltas);
        assert!(mean.abs() < 0.001, "delta mean {mean}");
        assert!((std - 0.05).abs() < 0.001, "delta std {std}");
    }
}
