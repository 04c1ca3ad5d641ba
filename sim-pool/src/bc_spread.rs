//! `sim-pool bc-spread`: how much of a recorded population's behaviour belongs to its
//! policies, and how much to the env's reset noise and to one mutation.
//!
//! Novelty search selects a policy by one episode's BC (its final torso x, y). That
//! selects for something heritable only where a policy's BC is mostly the policy's:
//! here each of N recorded policies is rolled out under R fresh reset draws, and M
//! mutants of each (the run's own `ga.mutation`, or a smaller one) under the parent's
//! first draw, so the mutant differs from its parent by the mutation alone.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shared::config::Mutation;
use shared::env::{EnvSpec, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::policy::Policy;

use crate::env::AntEnv;

/// What to measure.
pub struct SpreadPlan {
    /// The recorded generation the policies come from (reported back).
    pub generation: u32,
    pub policies: Vec<Policy>,
    pub resets: usize,
    pub mutants: usize,
    pub mutation: Mutation,
    /// Seeds the reset draws and the mutations.
    pub seed: u64,
}

#[derive(Debug, Serialize)]
pub struct Spread {
    pub generation: u32,
    pub mutation: Mutation,
    pub policies: usize,
    pub resets: usize,
    pub mutants: usize,
    /// Mean distance of a BC from the start (0, 0) over every policy and reset.
    pub mean_distance_from_start: f64,
    /// Mean distance between one policy's BCs under two different reset draws.
    pub reset_spread: f64,
    /// Mean distance between two different policies' BCs (the same reset index).
    pub population_spread: f64,
    /// Mean distance between a mutant's BC and its parent's, both under the parent's
    /// first reset draw.
    pub mutant_spread: f64,
    /// The share of the BC's variance that is between policies, not within one policy
    /// over resets (one-way intraclass correlation ICC(1)), of x and of y; 1 when the
    /// reset noise moves nothing, near 0 when it moves a BC as far as another policy would.
    pub icc_x: f64,
    pub icc_y: f64,
}

pub fn measure(spec: EnvSpec, plan: &SpreadPlan) -> anyhow::Result<Spread> {
    anyhow::ensure!(plan.policies.len() >= 2 && plan.resets >= 2, "bc-spread needs at least 2 policies and 2 resets");
    let mut rng = ChaCha8Rng::seed_from_u64(plan.seed);
    let reset_seeds: Vec<u64> = (0..plan.resets).map(|_| rng.gen()).collect();
    // One env and one pair of buffers for every episode, as a sim keeps them: a reset
    // from a seed gives that seed's episode exactly, whatever ran before.
    let mut env = AntEnv::new(spec)?;
    let (mut obs, mut act) = (vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1], vec![[0.0; ACT_DIM]; EPISODE_STEPS]);
    let mut final_xy = |policy: &Policy, seed: u64| -> [f64; 2] {
        let end = env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act);
        [end.torso[0], end.torso[1]]
    };

    // bcs[policy][reset]
    let mut bcs = Vec::with_capacity(plan.policies.len());
    let mut mutant_distances = Vec::new();
    for policy in &plan.policies {
        let own: Vec<[f64; 2]> = reset_seeds.iter().map(|&s| final_xy(policy, s)).collect();
        for _ in 0..plan.mutants {
            let mut mutant = policy.clone();
            plan.mutation.apply(mutant.params_mut(), &mut rng);
            mutant_distances.push(distance(final_xy(&mutant, reset_seeds[0]), own[0]));
        }
        bcs.push(own);
    }

    let mut reset_pairs = Vec::new();
    for own in &bcs {
        for (i, a) in own.iter().enumerate() {
            reset_pairs.extend(own[i + 1..].iter().map(|b| distance(*a, *b)));
        }
    }
    let mut population_pairs = Vec::new();
    for (i, a) in bcs.iter().enumerate() {
        for b in &bcs[i + 1..] {
            population_pairs.extend(a.iter().zip(b).map(|(p, q)| distance(*p, *q)));
        }
    }
    let axis = |k: usize| -> Vec<Vec<f64>> { bcs.iter().map(|own| own.iter().map(|bc| bc[k]).collect()).collect() };
    Ok(Spread {
        generation: plan.generation,
        mutation: plan.mutation.clone(),
        policies: plan.policies.len(),
        resets: plan.resets,
        mutants: plan.mutants,
        mean_distance_from_start: mean(bcs.iter().flatten().map(|bc| distance(*bc, [0.0, 0.0]))),
        reset_spread: mean(reset_pairs.into_iter()),
        population_spread: mean(population_pairs.into_iter()),
        mutant_spread: if mutant_distances.is_empty() { f64::NAN } else { mean(mutant_distances.into_iter()) },
        icc_x: icc1(&axis(0)),
        icc_y: icc1(&axis(1)),
    })
}

fn distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn mean(values: impl Iterator<Item = f64>) -> f64 {
    let (sum, n) = values.fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    sum / n as f64
}

/// One-way random-effects ICC(1) of groups of equal size k (Shrout & Fleiss 1979):
/// (MSB - MSW) / (MSB + (k - 1) MSW).
fn icc1(groups: &[Vec<f64>]) -> f64 {
    let (n, k) = (groups.len() as f64, groups[0].len() as f64);
    let grand = mean(groups.iter().flatten().copied());
    let means: Vec<f64> = groups.iter().map(|g| mean(g.iter().copied())).collect();
    let msb = k * means.iter().map(|m| (m - grand).powi(2)).sum::<f64>() / (n - 1.0);
    let msw = groups.iter().zip(&means).map(|(g, m)| g.iter().map(|x| (x - m).powi(2)).sum::<f64>()).sum::<f64>() / (n * (k - 1.0));
    (msb - msw) / (msb + (k - 1.0) * msw)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn icc_of_hand_worked_groups() {
        // No within-group variance: every difference is between groups.
        assert_eq!(icc1(&[vec![1.0, 1.0], vec![3.0, 3.0]]), 1.0);
        // Equal group means: MSB = 0, MSW = 1, so (0 - 1) / (0 + 1) = -1.
        assert_eq!(icc1(&[vec![0.0, 2.0], vec![2.0, 0.0]]), -1.0);
        // Means 1 and 4 (grand 2.5): MSB = 2 * 4.5 = 9; MSW = (1 + 1 + 0 + 0) / 2 = 1;
        // (9 - 1) / (9 + 1) = 0.8.
        assert!((icc1(&[vec![0.0, 2.0], vec![4.0, 4.0]]) - 0.8).abs() < 1e-12);
    }
}
