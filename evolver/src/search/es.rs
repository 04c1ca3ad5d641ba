//! The pure building blocks of NS-ES (docs/reference.md#baselines): mirrored noise,
//! fitness shaping, the gradient estimate, the optimiser step and parent selection.
//! No episodes run here; `search::ns_es` runs them.
//!
//! One generation reads:
//!
//! ```text
//! let parent = es::select_parent(&member_novelty, &mut rng)?;
//! let noise = es::MirroredNoise::draw(&mut rng, config.pairs, PARAM_COUNT);
//! // evaluate noise.perturbed(theta, sigma, i) for i in 0..noise.len(), score each BC
//! let shaped = es::shape(&novelty, config.shaping)?;
//! let g = noise.gradient(&shaped)?;
//! es::ascend(theta, &g, &mut members[parent].optimizer, &config)?;
//! ```
//!
//! Perturbation order: index `2i` is `theta + sigma * eps_i`, index `2i + 1` is
//! `theta - sigma * eps_i` (plus first in each pair, as Conti et al.'s `returns_n2`
//! rows and the authors' forward/backward lists). Scores passed to [`shape`] and
//! [`MirroredNoise::gradient`] are in the same order.
//!
//! One `g` serves both presets. The authors' `ns_es.py` feeds its Adam
//! `lr / n * sum_i (r+ - r-) * sigma * eps_i`, `2 * lr * sigma` times the `g` here, and
//! puts epsilon after the bias correction (`m^ / (sqrt(v^) + eps)`) where Conti's
//! `optimizers.py`, which [`ascend`] follows, puts it before (`eps` then weighs up to
//! `1 / sqrt(1 - beta2)` times more at the first steps). Adam's step does not change
//! when its gradient is scaled by a constant, so the two differ only through epsilon
//! (1e-8): for genes whose gradient is within a few orders of it.

use anyhow::{bail, ensure};
use rand::distributions::WeightedIndex;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};
use serde::{Deserialize, Serialize};

use shared::config::{EsConfig, Optimizer, Shaping};

/// `n` noise vectors `eps_i ~ N(0, I)`, each used twice: `theta + sigma * eps_i` and
/// `theta - sigma * eps_i`.
#[derive(Clone, Debug, PartialEq)]
pub struct MirroredNoise {
    dim: usize,
    /// `pairs * dim` floats, `eps_i` at `[i * dim, (i + 1) * dim)`.
    eps: Vec<f32>,
}

impl MirroredNoise {
    /// `pairs` vectors of `dim` standard normal floats, drawn in pair order from `rng`
    /// (so the first `k` pairs of a larger draw from the same state are the same).
    pub fn draw(rng: &mut ChaCha8Rng, pairs: usize, dim: usize) -> MirroredNoise {
        MirroredNoise { dim, eps: (0..pairs * dim).map(|_| StandardNormal.sample(rng)).collect() }
    }

    pub fn pairs(&self) -> usize {
        self.eps.len().checked_div(self.dim).unwrap_or(0)
    }

    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Perturbations: 2n.
    pub fn len(&self) -> usize {
        2 * self.pairs()
    }

    pub fn is_empty(&self) -> bool {
        self.eps.is_empty()
    }

    /// `eps_i`.
    pub fn eps(&self, pair: usize) -> &[f32] {
        &self.eps[pair * self.dim..(pair + 1) * self.dim]
    }

    /// Perturbation `index` of `theta` (module docs: `2i` plus, `2i + 1` minus).
    pub fn perturbed(&self, theta: &[f32], sigma: f32, index: usize) -> anyhow::Result<Vec<f32>> {
        ensure!(theta.len() == self.dim, "parameters have {} values, the noise {}", theta.len(), self.dim);
        ensure!(index < self.len(), "perturbation {index} of {}", self.len());
        let sign = if index.is_multiple_of(2) { 1.0 } else { -1.0 };
        Ok(theta.iter().zip(self.eps(index / 2)).map(|(&t, &e)| t + sign * (sigma * e)).collect())
    }

    /// `g = sum_i (s_2i - s_2i+1) eps_i / (2n)` from the shaped scores of the 2n
    /// perturbations. Divided by 2n, not by sigma, as Conti et al.'s `es.py`: for a
    /// smooth f and small sigma, `E[g] = sigma * grad f` (see the tests).
    pub fn gradient(&self, shaped: &[f64]) -> anyhow::Result<Vec<f32>> {
        ensure!(shaped.len() == self.len(), "{} scores for {} perturbations", shaped.len(), self.len());
        let mut sum = vec![0.0f64; self.dim];
        for (pair, scores) in shaped.chunks_exact(2).enumerate() {
            let weight = scores[0] - scores[1];
            for (s, &e) in sum.iter_mut().zip(self.eps(pair)) {
                *s += weight * e as f64;
            }
        }
        let perturbations = self.len() as f64;
        Ok(sum.into_iter().map(|s| (s / perturbations) as f32).collect())
    }
}

/// The scores that weight the noise, from the perturbations' novelty.
pub fn shape(novelty: &[f64], shaping: Shaping) -> anyhow::Result<Vec<f64>> {
    if let Some(i) = novelty.iter().position(|n| !n.is_finite()) {
        bail!("novelty of perturbation {i} is {}, not a finite number", novelty[i]);
    }
    Ok(match shaping {
        Shaping::CentredRanks => centred_ranks(novelty),
        Shaping::Raw => novelty.to_vec(),
    })
}

/// Ranks 0..N-1 scaled to [-0.5, 0.5] (Conti / Salimans `compute_centered_ranks`).
/// Equal values share the mean of their ranks, so a pair whose halves tie weighs
/// nothing and the result does not depend on a sort's order (numpy's argsort leaves
/// tie order unspecified; without ties the two agree). Values must be finite.
pub fn centred_ranks(values: &[f64]) -> Vec<f64> {
    let n = values.len();
    if n < 2 {
        return vec![0.0; n];
    }
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| values[a].total_cmp(&values[b]));
    let mut ranks = vec![0.0; n];
    let mut start = 0;
    while start < n {
        // total_cmp orders -0.0 before 0.0; == puts them in one tie group.
        let end = start + order[start..].iter().take_while(|&&i| values[i] == values[order[start]]).count();
        let mean_rank = (start + end - 1) as f64 / 2.0;
        for &i in &order[start..end] {
            ranks[i] = mean_rank / (n - 1) as f64 - 0.5;
        }
        start = end;
    }
    ranks
}

/// One meta-population member's optimiser memory: steps taken and, for Adam, the
/// moments (empty until the first Adam step). Serialised exactly: the moments as
/// their f32 bit patterns, so any value (NaN and infinities too) survives JSON.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct OptimizerState {
    pub steps: u64,
    #[serde(with = "f32_bits")]
    first_moment: Vec<f32>,
    #[serde(with = "f32_bits")]
    second_moment: Vec<f32>,
}

impl OptimizerState {
    pub fn first_moment(&self) -> &[f32] {
        &self.first_moment
    }

    pub fn second_moment(&self) -> &[f32] {
        &self.second_moment
    }
}

/// Moves `theta` up the novelty gradient estimate `gradient` by one optimiser step.
/// As Conti et al.'s `es.py`, the optimiser descends `-gradient + l2 * theta` (so the
/// L2 term decays the genes through the optimiser, Adam's normalisation included);
/// Adam is their `optimizers.py`: `a = lr * sqrt(1 - beta2^t) / (1 - beta1^t)`,
/// `theta -= a * m / (sqrt(v) + epsilon)`. SGD: `theta -= lr * (-gradient + l2 * theta)`.
pub fn ascend(theta: &mut [f32], gradient: &[f32], state: &mut OptimizerState, config: &EsConfig) -> anyhow::Result<()> {
    ensure!(theta.len() == gradient.len(), "{} parameters, {} gradient values", theta.len(), gradient.len());
    if let Some(i) = gradient.iter().position(|g| !g.is_finite()) {
        bail!("gradient value {i} is {}, not a finite number", gradient[i]);
    }
    let l2 = config.l2 as f32;
    let descent = |t: f32, g: f32| -g + l2 * t;
    match config.optimizer {
        Optimizer::Sgd => {
            let lr = config.lr as f32;
            for (t, &g) in theta.iter_mut().zip(gradient) {
                *t -= lr * descent(*t, g);
            }
        }
        Optimizer::Adam { beta1, beta2, epsilon } => {
            if state.first_moment.is_empty() {
                state.first_moment = vec![0.0; theta.len()];
                state.second_moment = vec![0.0; theta.len()];
            }
            ensure!(
                state.first_moment.len() == theta.len() && state.second_moment.len() == theta.len(),
                "optimiser moments have {} and {} values for {} parameters",
                state.first_moment.len(),
                state.second_moment.len(),
                theta.len()
            );
            let t = (state.steps + 1) as f64;
            let a = (config.lr * (1.0 - beta2.powf(t)).sqrt() / (1.0 - beta1.powf(t))) as f32;
            let (b1, b2, eps) = (beta1 as f32, beta2 as f32, epsilon as f32);
            for (((t, &g), m), v) in theta.iter_mut().zip(gradient).zip(&mut state.first_moment).zip(&mut state.second_moment) {
                let d = descent(*t, g);
                *m = b1 * *m + (1.0 - b1) * d;
                *v = b2 * *v + (1.0 - b2) * (d * d);
                *t -= a * *m / (v.sqrt() + eps);
            }
        }
    }
    state.steps += 1;
    Ok(())
}

/// The meta-population member to perturb this generation: member `i` with
/// probability novelty_i / sum(novelty), uniformly when every novelty is 0 (as at
/// the start, or when the archive only holds the members' own BCs).
pub fn select_parent<R: Rng>(novelty: &[f64], rng: &mut R) -> anyhow::Result<usize> {
    ensure!(!novelty.is_empty(), "no meta-population to pick a parent from");
    if let Some(i) = novelty.iter().position(|n| !(n.is_finite() && *n >= 0.0)) {
        bail!("novelty of member {i} is {}, not a finite number >= 0", novelty[i]);
    }
    if novelty.iter().all(|&n| n == 0.0) {
        return Ok(rng.gen_range(0..novelty.len()));
    }
    Ok(WeightedIndex::new(novelty)?.sample(rng))
}

/// `#[serde(with)]` for f32 vectors as their bit patterns (u32), exact for every value.
mod f32_bits {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(values: &[f32], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(values.iter().map(|v| v.to_bits()))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<f32>, D::Error> {
        Ok(Vec::<u32>::deserialize(d)?.into_iter().map(f32::from_bits).collect())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use shared::config::Preset;
    use shared::policy::PARAM_COUNT;

    fn rng(seed: u64) -> ChaCha8Rng {
        ChaCha8Rng::seed_from_u64(seed)
    }

    fn dot(a: &[f64], b: &[f64]) -> f64 {
        a.iter().zip(b).map(|(x, y)| x * y).sum()
    }

    fn norm(a: &[f64]) -> f64 {
        dot(a, a).sqrt()
    }

    #[test]
    fn mirrored_pairs_use_each_noise_vector_twice_with_opposite_signs() {
        let noise = MirroredNoise::draw(&mut rng(1), 4, 16);
        assert_eq!((noise.pairs(), noise.len(), noise.dim()), (4, 8, 16));
        // At theta = 0 the halves of a pair are exact negatives of each other.
        let zero = vec![0.0f32; 16];
        let sigma = 0.02f32;
        for pair in 0..4 {
            let plus = noise.perturbed(&zero, sigma, 2 * pair).unwrap();
            let minus = noise.perturbed(&zero, sigma, 2 * pair + 1).unwrap();
            for j in 0..16 {
                assert_eq!(plus[j].to_bits(), (sigma * noise.eps(pair)[j]).to_bits());
                assert_eq!(minus[j].to_bits(), (-plus[j]).to_bits());
            }
        }
        // Around any theta: theta + sigma * eps_i, then theta - sigma * eps_i.
        let theta: Vec<f32> = (0..16).map(|j| j as f32 * 0.1 - 0.7).collect();
        for index in 0..8 {
            let eps = noise.eps(index / 2);
            let sign = if index.is_multiple_of(2) { 1.0 } else { -1.0 };
            let expected: Vec<f32> = (0..16).map(|j| theta[j] + sign * sigma * eps[j]).collect();
            assert_eq!(noise.perturbed(&theta, sigma, index).unwrap(), expected);
        }
        // Distinct pairs have distinct noise.
        assert_ne!(noise.eps(0), noise.eps(1));
        assert!(noise.perturbed(&theta, sigma, 8).is_err());
        assert!(noise.perturbed(&zero[..15], sigma, 0).is_err());
    }

    #[test]
    fn noise_is_standard_normal_and_a_function_of_the_rng() {
        let noise = MirroredNoise::draw(&mut rng(2), 50, PARAM_COUNT);
        let n = noise.eps.len() as f64;
        let mean = noise.eps.iter().map(|&e| e as f64).sum::<f64>() / n;
        let var = noise.eps.iter().map(|&e| (e as f64 - mean).powi(2)).sum::<f64>() / n;
        // 333,200 draws: the mean's sd is 0.0017, the variance's 0.0025.
        assert!(mean.abs() < 0.01 && (var - 1.0).abs() < 0.015, "mean {mean} var {var}");
        assert_eq!(MirroredNoise::draw(&mut rng(2), 50, PARAM_COUNT), noise);
        let fewer = MirroredNoise::draw(&mut rng(2), 3, PARAM_COUNT);
        assert_eq!((0..3).map(|i| fewer.eps(i)).collect::<Vec<_>>(), (0..3).map(|i| noise.eps(i)).collect::<Vec<_>>());
        assert_ne!(MirroredNoise::draw(&mut rng(3), 50, PARAM_COUNT), noise);
    }

    /// f(theta) = -|theta - c|^2, its gradient by central finite differences.
    fn quadratic(theta: &[f32], c: &[f32]) -> f64 {
        -theta.iter().zip(c).map(|(&t, &c)| (t as f64 - c as f64).powi(2)).sum::<f64>()
    }

    fn finite_difference_gradient(theta: &[f32], c: &[f32]) -> Vec<f64> {
        const H: f32 = 1e-2;
        (0..theta.len())
            .map(|j| {
                let (mut up, mut down) = (theta.to_vec(), theta.to_vec());
                up[j] += H;
                down[j] -= H;
                (quadratic(&up, c) - quadratic(&down, c)) / (up[j] as f64 - down[j] as f64)
            })
            .collect()
    }

    fn estimate(theta: &[f32], c: &[f32], sigma: f32, pairs: usize, shaping: Shaping, seed: u64) -> Vec<f64> {
        let noise = MirroredNoise::draw(&mut rng(seed), pairs, theta.len());
        let f: Vec<f64> = (0..noise.len()).map(|i| quadratic(&noise.perturbed(theta, sigma, i).unwrap(), c)).collect();
        noise.gradient(&shape(&f, shaping).unwrap()).unwrap().into_iter().map(f64::from).collect()
    }

    #[test]
    fn gradient_estimate_is_sigma_times_the_gradient() {
        // For this quadratic, f(theta + s eps) - f(theta - s eps) = 2 s eps . grad f
        // exactly, so g = sum_i 2 s (eps_i . grad f) eps_i / (2n) = s * C grad f, with C
        // the sample second moment of the eps: E[g] = sigma * grad f. Dividing by n
        // instead of 2n doubles it; dividing by sigma makes it grad f / sigma times less.
        let dim = 10;
        let theta: Vec<f32> = (0..dim).map(|j| 0.3 * j as f32 - 1.0).collect();
        let c: Vec<f32> = (0..dim).map(|j| if j % 2 == 0 { 0.5 } else { -0.25 }).collect();
        let exact = finite_difference_gradient(&theta, &c);
        let sigma = 0.02;
        let g = estimate(&theta, &c, sigma, 5_000, Shaping::Raw, 4);
        let cosine = dot(&g, &exact) / (norm(&g) * norm(&exact));
        // |C - I| is about sqrt(dim / n) = 0.045 here.
        assert!(cosine > 0.99, "cosine {cosine}");
        let scale = norm(&g) / (sigma as f64 * norm(&exact));
        assert!((scale - 1.0).abs() < 0.1, "|g| / (sigma |grad f|) = {scale}");

        // Centred ranks keep the direction (a monotone transform of f), not the scale.
        let ranked = estimate(&theta, &c, sigma, 5_000, Shaping::CentredRanks, 4);
        let cosine = dot(&ranked, &exact) / (norm(&ranked) * norm(&exact));
        assert!(cosine > 0.95, "centred ranks: cosine {cosine}");
    }

    #[test]
    fn gradient_weights_each_pair_by_its_difference() {
        let noise = MirroredNoise::draw(&mut rng(5), 2, 3);
        let g = noise.gradient(&[3.0, 1.0, 0.5, 0.5]).unwrap();
        // Pair 0 weighs (3 - 1) / 4; pair 1's tied halves weigh nothing.
        for (&gj, &e0) in g.iter().zip(noise.eps(0)) {
            let expected = 2.0 * e0 as f64 / 4.0;
            assert!((gj as f64 - expected).abs() < 1e-7, "{gj} vs {expected}");
        }
        assert!(noise.gradient(&[1.0; 3]).is_err());
    }

    #[test]
    fn centred_ranks_of_a_known_vector() {
        let ranks = centred_ranks(&[0.3, -1.0, 2.5, 0.0, 7.0]);
        assert_eq!(ranks, vec![0.0, -0.5, 0.25, -0.25, 0.5]);
        // Ties share their mean rank; -0.0 ties 0.0; the ranks still sum to 0.
        let tied = centred_ranks(&[1.0, 0.0, 1.0, -0.0, 5.0, 1.0]);
        let expected = [0.1, -0.4, 0.1, -0.4, 0.5, 0.1];
        assert!(tied.iter().zip(expected).all(|(r, e)| (r - e).abs() < 1e-12), "{tied:?}");
        assert!(tied.iter().sum::<f64>().abs() < 1e-12);
        assert_eq!(centred_ranks(&[4.0; 4]), vec![0.0; 4]);
        assert_eq!(centred_ranks(&[4.0]), vec![0.0]);
        // Raw shaping passes novelty through; non-finite novelty is refused.
        assert_eq!(shape(&[0.3, 2.0], Shaping::Raw).unwrap(), vec![0.3, 2.0]);
        assert_eq!(shape(&[0.3, 2.0], Shaping::CentredRanks).unwrap(), vec![-0.5, 0.5]);
        assert!(shape(&[0.3, f64::NAN], Shaping::Raw).unwrap_err().to_string().contains("perturbation 1"));
    }

    fn adam_config() -> EsConfig {
        EsConfig { lr: 0.01, l2: 0.005, optimizer: Optimizer::Adam { beta1: 0.9, beta2: 0.999, epsilon: 1e-8 }, ..EsConfig::for_preset(Preset::Paper) }
    }

    fn assert_close(actual: &[f32], expected: &[f64]) {
        for (a, e) in actual.iter().zip(expected) {
            assert!((*a as f64 - e).abs() < 1e-6 * e.abs().max(1.0), "{actual:?} vs {expected:?}");
        }
    }

    #[test]
    fn adam_matches_hand_computed_steps() {
        // Step 1: d = -g + 0.005 theta = (-0.495, -0.01); m = 0.1 d; v = 0.001 d^2;
        // a = 0.01 sqrt(0.001) / 0.1; theta -= a m / (sqrt(v) + 1e-8).
        let config = adam_config();
        let mut theta = vec![1.0f32, -2.0];
        let mut state = OptimizerState::default();
        ascend(&mut theta, &[0.5, 0.0], &mut state, &config).unwrap();
        assert_close(&theta, &[1.00999999, -1.99000032]);
        assert_close(state.first_moment(), &[-0.0495, -0.001]);
        assert_close(state.second_moment(), &[0.000245025, 1e-7]);
        assert_eq!(state.steps, 1);
        // Step 2 from there, with g = (-0.25, 0.1).
        ascend(&mut theta, &[-0.25, 0.1], &mut state, &config).unwrap();
        assert_close(&theta, &[1.01254607, -1.98198291]);
        assert_close(state.first_moment(), &[-0.019045, -0.0118950002]);
        assert_close(state.second_moment(), &[0.000309830477, 1.21889028e-05]);
        assert_eq!(state.steps, 2);

        assert!(ascend(&mut theta, &[0.0], &mut state, &config).is_err());
        assert!(ascend(&mut [0.0; 3], &[0.0; 3], &mut state, &config).unwrap_err().to_string().contains("moments"));
        assert!(ascend(&mut theta, &[f32::NAN, 0.0], &mut state, &config).is_err());
    }

    #[test]
    fn sgd_steps_up_the_gradient_with_decay() {
        let config = EsConfig { lr: 0.1, l2: 0.005, optimizer: Optimizer::Sgd, ..EsConfig::default() };
        let mut theta = vec![1.0f32, -2.0];
        let mut state = OptimizerState::default();
        ascend(&mut theta, &[0.5, 0.0], &mut state, &config).unwrap();
        // theta + 0.1 (g - 0.005 theta)
        assert_close(&theta, &[1.0495, -1.999]);
        assert_eq!(state.steps, 1);
        assert!(state.first_moment().is_empty());
    }

    #[test]
    fn ascent_climbs_the_novelty_surface() {
        // The whole step, iterated: the parent moves to the maximum of f = -|theta - c|^2.
        let dim = 20;
        let c: Vec<f32> = (0..dim).map(|j| (j as f32 * 0.7).sin()).collect();
        for (shaping, optimizer) in [(Shaping::CentredRanks, shared::config::es::CONTI_ADAM), (Shaping::Raw, shared::config::es::AUTHORS_ADAM)] {
            let config = EsConfig { sigma: 0.05, lr: 0.02, l2: 0.0, shaping, optimizer, ..EsConfig::default() };
            let mut theta = vec![0.0f32; dim];
            let mut state = OptimizerState::default();
            let mut rng = rng(6);
            let start = -quadratic(&theta, &c);
            for _ in 0..300 {
                let noise = MirroredNoise::draw(&mut rng, 50, dim);
                let f: Vec<f64> = (0..noise.len()).map(|i| quadratic(&noise.perturbed(&theta, config.sigma as f32, i).unwrap(), &c)).collect();
                let g = noise.gradient(&shape(&f, config.shaping).unwrap()).unwrap();
                ascend(&mut theta, &g, &mut state, &config).unwrap();
            }
            let end = -quadratic(&theta, &c);
            assert!(end < 0.05 * start, "{shaping:?}: |theta - c|^2 from {start} to {end}");
        }
    }

    #[test]
    fn optimizer_state_round_trips_through_json_exactly() {
        let mut state = OptimizerState::default();
        let mut theta: Vec<f32> = (0..PARAM_COUNT).map(|j| (j as f32 * 0.37).sin()).collect();
        let g: Vec<f32> = (0..PARAM_COUNT).map(|j| (j as f32 * 1.3).cos() * 1e-3).collect();
        for _ in 0..3 {
            ascend(&mut theta, &g, &mut state, &adam_config()).unwrap();
        }
        // Values a decimal round trip could miss: subnormals, NaN, -0.0, infinities.
        state.first_moment[0] = f32::from_bits(1);
        state.first_moment[1] = f32::NAN;
        state.second_moment[0] = -0.0;
        state.second_moment[1] = f32::INFINITY;
        let text = serde_json::to_string(&state).unwrap();
        let back: OptimizerState = serde_json::from_str(&text).unwrap();
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(back.steps, 3);
        assert_eq!(bits(back.first_moment()), bits(state.first_moment()));
        assert_eq!(bits(back.second_moment()), bits(state.second_moment()));
        let fresh: OptimizerState = serde_json::from_str(&serde_json::to_string(&OptimizerState::default()).unwrap()).unwrap();
        assert_eq!(fresh, OptimizerState::default());
    }

    /// Whether `count` of `draws` is within 5 standard deviations of probability `p`.
    fn binomially_plausible(count: u64, draws: u64, p: f64) -> bool {
        let (n, mean) = (draws as f64, draws as f64 * p);
        (count as f64 - mean).abs() <= 5.0 * (n * p * (1.0 - p)).sqrt()
    }

    #[test]
    fn parents_are_picked_in_proportion_to_novelty() {
        let mut rng = rng(7);
        let draws = 100_000;
        let novelty = [0.0, 1.0, 2.0, 3.0, 4.0];
        let mut counts = [0u64; 5];
        for _ in 0..draws {
            counts[select_parent(&novelty, &mut rng).unwrap()] += 1;
        }
        assert_eq!(counts[0], 0, "a member of novelty 0 is never picked while another has some");
        for (i, &n) in novelty.iter().enumerate() {
            assert!(binomially_plausible(counts[i], draws, n / 10.0), "member {i}: {counts:?}");
            // A uniform pick is told apart (members 1 and 4 are 10 sd off 1/5 each).
            assert!(i == 2 || !binomially_plausible(counts[i], draws, 0.2), "member {i}: {counts:?}");
        }

        let mut uniform = [0u64; 3];
        for _ in 0..draws {
            uniform[select_parent(&[0.0; 3], &mut rng).unwrap()] += 1;
        }
        assert!(uniform.iter().all(|&c| binomially_plausible(c, draws, 1.0 / 3.0)), "{uniform:?}");

        let picks = |seed| {
            let mut rng = self::rng(seed);
            (0..20).map(|_| select_parent(&novelty, &mut rng).unwrap()).collect::<Vec<_>>()
        };
        assert_eq!(picks(8), picks(8));
        assert_ne!(picks(8), picks(9));
        assert!(select_parent(&[], &mut rng).is_err());
        assert!(select_parent(&[1.0, -0.5], &mut rng).unwrap_err().to_string().contains("member 1"));
        assert!(select_parent(&[f64::NAN], &mut rng).is_err());
    }
}
