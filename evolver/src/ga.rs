//! The GA of docs/reference.md#ga: elitism, binary tournaments on novelty, mutation, no crossover.
//!
//! A generation loop reads:
//!
//! ```text
//! let novelty = archive.novelty_batch(&bcs);             // score against the archive so far
//! let next = ga::next_generation(&population, &novelty, &config, &mut rng)?;
//! archive.add_all(generation, &bcs_with_origins)?;      // then let the generation join
//! ```
//!
//! Every draw comes from the caller's RNG (a seeded `ChaCha8Rng` in a run), so a fixed
//! seed gives identical offspring.

use rand::Rng;
use shared::env::TORSO_XY;
use shared::policy::Policy;

use shared::config::GaConfig;
use crate::novelty::Origin;

/// One member of the next generation.
#[derive(Clone, Debug, PartialEq)]
pub struct Offspring {
    pub policy: Policy,
    /// Index in the previous population of the individual it was copied from.
    pub parent: usize,
    /// [`Origin::Elite`] or [`Origin::GaChild`]; tag its BC with this when it joins the archive.
    pub origin: Origin,
    /// Whether mutation touched it (always false for elites).
    pub mutated: bool,
}

/// Generation 0: `config.population` policies with genes ~ N(0, `config.init_std`^2),
/// those of the weights from the torso's (x, y) times `config.init_position_scale`
/// (the same draws: at scale 1 the sources' population exactly).
pub fn initial_population<R: Rng>(config: &GaConfig, rng: &mut R) -> Vec<Policy> {
    (0..config.population)
        .map(|_| {
            let mut policy = Policy::random_with_std(rng, config.init_std as f32);
            // Times 1 leaves every gene bit-identical.
            policy.scale_input_weights(TORSO_XY, config.init_position_scale as f32);
            policy
        })
        .collect()
}

/// The next generation from the scored one: the `config.elites` most novel first,
/// unchanged, then `config.children()` tournament winners, each mutated with
/// probability `config.mutation_prob`. The scored ones may be more than a population
/// (NS-RL's overlapped schedule selects from the population and its improved
/// policies); the next generation is `config.population` all the same.
pub fn next_generation<R: Rng>(
    population: &[Policy],
    novelty: &[f64],
    config: &GaConfig,
    rng: &mut R,
) -> anyhow::Result<Vec<Offspring>> {
    config.validate()?;
    anyhow::ensure!(
        population.len() >= config.population && novelty.len() == population.len(),
        "GA expects at least {} individuals and a novelty score each, got {} and {}",
        config.population,
        population.len(),
        novelty.len()
    );
    if let Some(i) = novelty.iter().position(|n| !n.is_finite()) {
        anyhow::bail!("novelty of individual {i} is {}, not a finite number", novelty[i]);
    }

    let mut next = Vec::with_capacity(config.population);
    for parent in elite_indices(novelty, config.elites) {
        next.push(Offspring { policy: population[parent].clone(), parent, origin: Origin::Elite, mutated: false });
    }
    for _ in 0..config.children() {
        let parent = tournament(novelty, config.tournament_size, rng);
        let mut policy = population[parent].clone();
        let mutated = mutate_child(policy.params_mut(), config, rng);
        next.push(Offspring { policy, parent, origin: Origin::GaChild, mutated });
    }
    Ok(next)
}

/// Indices of the `count` most novel individuals, most novel first; equal novelty
/// keeps the lower index first, so the choice never depends on the sort algorithm.
pub fn elite_indices(novelty: &[f64], count: usize) -> Vec<usize> {
    let mut order: Vec<usize> = (0..novelty.len()).collect();
    order.sort_by(|&a, &b| novelty[b].total_cmp(&novelty[a]).then(a.cmp(&b)));
    order.truncate(count);
    order
}

/// One tournament: `size` indices drawn uniformly with replacement, the most novel
/// wins. A tie goes to the later draw, as in the authors' code
/// (`k if f[k] > f[l] else l`), so in generation 0, where every novelty is 0, the
/// winner is uniform over the population.
pub fn tournament<R: Rng>(novelty: &[f64], size: usize, rng: &mut R) -> usize {
    assert!(!novelty.is_empty() && size >= 1, "tournament needs individuals and a size of at least 1");
    let mut winner = rng.gen_range(0..novelty.len());
    for _ in 1..size {
        let challenger = rng.gen_range(0..novelty.len());
        if novelty[challenger] >= novelty[winner] {
            winner = challenger;
        }
    }
    winner
}

/// With probability `config.mutation_prob` applies `config.mutation` to `genes`;
/// returns whether it did.
pub fn mutate_child<R: Rng>(genes: &mut [f32], config: &GaConfig, rng: &mut R) -> bool {
    let mutate = rng.gen_bool(config.mutation_prob);
    if mutate {
        config.mutation.apply(genes, rng);
    }
    mutate
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::config::Preset;
    use rand::seq::SliceRandom;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// Pearson's chi-square of observed counts against expected probabilities.
    fn chi_square(counts: &[u64], probs: &[f64]) -> f64 {
        let n: u64 = counts.iter().sum();
        counts
            .iter()
            .zip(probs)
            .map(|(&c, &p)| {
                let e = p * n as f64;
                if e == 0.0 {
                    // A category that cannot happen, happening, fails outright.
                    if c == 0 {
                        0.0
                    } else {
                        f64::INFINITY
                    }
                } else {
                    (c as f64 - e).powi(2) / e
                }
            })
            .sum()
    }

    /// 99.99th percentile of chi-square with 49 degrees of freedom is about 93.
    const CHI2_49_LIMIT: f64 = 93.0;

    /// P(rank r wins) for a binary tournament with replacement over n distinct scores,
    /// rank 1 the best: both draws at rank >= r, minus both at rank > r.
    fn binary_tournament_probs(n: usize) -> Vec<f64> {
        let n = n as f64;
        (1..=n as usize).map(|r| ((n - r as f64 + 1.0).powi(2) - (n - r as f64).powi(2)) / (n * n)).collect()
    }

    /// Novelty scores that are a shuffled permutation, and the rank (0 = best) of each index.
    fn shuffled_scores(rng: &mut ChaCha8Rng, n: usize) -> (Vec<f64>, Vec<usize>) {
        let mut novelty: Vec<f64> = (0..n).map(|i| i as f64 * 0.37 + 1.0).collect();
        novelty.shuffle(rng);
        let order = elite_indices(&novelty, n);
        let mut rank = vec![0; n];
        for (r, &i) in order.iter().enumerate() {
            rank[i] = r;
        }
        (novelty, rank)
    }

    #[test]
    fn tournament_winners_follow_the_analytic_distribution() {
        let mut rng = ChaCha8Rng::seed_from_u64(21);
        let n = 50;
        let (novelty, rank) = shuffled_scores(&mut rng, n);
        let mut counts = vec![0u64; n];
        for _ in 0..200_000 {
            counts[rank[tournament(&novelty, 2, &mut rng)]] += 1;
        }
        let chi2 = chi_square(&counts, &binary_tournament_probs(n));
        assert!(chi2 < CHI2_49_LIMIT, "chi2 {chi2}");
        // The test has the power to tell the likely mistakes apart: uniform picks,
        // drawing the pair without replacement (the worst can then never win), size 3.
        assert!(chi_square(&counts, &vec![1.0 / n as f64; n]) > 100.0 * CHI2_49_LIMIT);
        let without: Vec<f64> = (1..=n).map(|r| 2.0 * (n - r) as f64 / (n * (n - 1)) as f64).collect();
        assert!(chi_square(&counts, &without) > CHI2_49_LIMIT);
        let cube = |x: usize| (x as f64).powi(3);
        let size3: Vec<f64> = (1..=n).map(|r| (cube(n - r + 1) - cube(n - r)) / cube(n)).collect();
        assert!(chi_square(&counts, &size3) > 100.0 * CHI2_49_LIMIT);
    }

    #[test]
    fn tied_tournaments_pick_uniformly() {
        let mut rng = ChaCha8Rng::seed_from_u64(22);
        let novelty = vec![0.0; 50];
        let mut counts = vec![0u64; 50];
        for _ in 0..100_000 {
            counts[tournament(&novelty, 2, &mut rng)] += 1;
        }
        assert!(chi_square(&counts, &[1.0 / 50.0; 50]) < CHI2_49_LIMIT);

        // Replaying the same stream shows which draw a tie goes to: the later one.
        let mut replay = rng.clone();
        for _ in 0..100 {
            let first = replay.gen_range(0..novelty.len());
            let second = replay.gen_range(0..novelty.len());
            assert_eq!(tournament(&novelty, 2, &mut rng), second, "first draw was {first}");
        }
    }

    #[test]
    fn next_generation_keeps_elites_bit_identical() {
        let mut rng = ChaCha8Rng::seed_from_u64(23);
        for preset in Preset::ALL {
            let config = GaConfig::for_preset(preset);
            let population = initial_population(&config, &mut rng);
            let (novelty, rank) = shuffled_scores(&mut rng, config.population);
            let next = next_generation(&population, &novelty, &config, &mut rng).unwrap();
            assert_eq!(next.len(), 50);
            for (slot, child) in next.iter().enumerate() {
                if slot < config.elites {
                    assert_eq!(child.origin, Origin::Elite);
                    assert_eq!(rank[child.parent], slot, "elites come most novel first");
                    assert!(!child.mutated);
                    let bits = |p: &Policy| p.params().iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&child.policy), bits(&population[child.parent]));
                } else {
                    assert_eq!(child.origin, Origin::GaChild);
                    // A mutated child differs from its parent, an unmutated one is a copy.
                    assert_eq!(child.policy != population[child.parent], child.mutated, "slot {slot}");
                }
            }
        }
    }

    #[test]
    fn a_pool_larger_than_the_population_breeds_a_population_from_all_of_it() {
        let mut rng = ChaCha8Rng::seed_from_u64(29);
        let config = GaConfig { population: 8, elites: 2, ..GaConfig::for_preset(Preset::AuthorsCode) };
        let pool = (0..11).map(|_| Policy::random(&mut rng)).collect::<Vec<_>>();
        // The two most novel are past the population's 8: they are the elites.
        let novelty = [1.0, 2.0, 0.5, 0.1, 3.0, 0.2, 0.3, 0.4, 0.6, 9.0, 8.0];
        let next = next_generation(&pool, &novelty, &config, &mut rng).unwrap();
        assert_eq!(next.len(), 8);
        assert_eq!((next[0].parent, next[1].parent), (9, 10));
        assert!(next.iter().all(|o| o.parent < pool.len()));
    }

    #[test]
    fn elite_ties_keep_the_lower_index() {
        assert_eq!(elite_indices(&[1.0, 3.0, 3.0, 2.0, 3.0], 3), vec![1, 2, 4]);
        assert_eq!(elite_indices(&[0.0; 4], 2), vec![0, 1]);
    }

    #[test]
    fn parents_of_children_follow_the_tournament_distribution() {
        // Without mutation the generation step is selection alone: check it end to end.
        let mut rng = ChaCha8Rng::seed_from_u64(24);
        let config = GaConfig { mutation_prob: 0.0, ..GaConfig::for_preset(Preset::AuthorsCode) };
        let population = initial_population(&config, &mut rng);
        let (novelty, rank) = shuffled_scores(&mut rng, config.population);
        let mut counts = vec![0u64; config.population];
        for _ in 0..400 {
            for child in next_generation(&population, &novelty, &config, &mut rng).unwrap() {
                if child.origin == Origin::GaChild {
                    assert_eq!(child.policy, population[child.parent]);
                    counts[rank[child.parent]] += 1;
                }
            }
        }
        assert!(chi_square(&counts, &binary_tournament_probs(config.population)) < CHI2_49_LIMIT);
    }

    #[test]
    fn fixed_seed_gives_identical_offspring() {
        for preset in Preset::ALL {
            let config = GaConfig::for_preset(preset);
            let run = |seed: u64| {
                let mut rng = ChaCha8Rng::seed_from_u64(seed);
                let population = initial_population(&config, &mut rng);
                let novelty: Vec<f64> = (0..config.population).map(|_| rng.gen_range(0.0..10.0)).collect();
                next_generation(&population, &novelty, &config, &mut rng).unwrap()
            };
            assert_eq!(run(5), run(5));
            assert_ne!(run(5), run(6));
        }
    }

    #[test]
    fn initial_position_weights_are_the_same_draws_scaled() {
        use shared::policy::HIDDEN;
        let sources = GaConfig::for_preset(Preset::AuthorsCode);
        let plus = GaConfig { init_position_scale: 0.125, ..sources.clone() };
        let a = initial_population(&sources, &mut ChaCha8Rng::seed_from_u64(3));
        let b = initial_population(&plus, &mut ChaCha8Rng::seed_from_u64(3));
        // At scale 1: the sources' draws, untouched.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        assert!(a.iter().all(|p| *p == Policy::random_with_std(&mut rng, sources.init_std as f32)));
        let rows = TORSO_XY.start * HIDDEN..TORSO_XY.end * HIDDEN;
        for (a, b) in a.iter().zip(&b) {
            for (i, (x, y)) in a.params().iter().zip(b.params()).enumerate() {
                let want = if rows.contains(&i) { x * 0.125 } else { *x };
                assert_eq!(*y, want, "gene {i}");
            }
        }
    }

    #[test]
    fn children_are_mutated_with_probability_alpha() {
        let mut rng = ChaCha8Rng::seed_from_u64(27);
        for alpha in [0.0, 0.3, 0.9, 1.0] {
            let config = GaConfig { mutation_prob: alpha, ..GaConfig::for_preset(Preset::Paper) };
            let trials = 20_000;
            let mut mutated = 0;
            for _ in 0..trials {
                // Non-zero genes: any mutation then changes them.
                let before: Vec<f32> = (0..8).map(|_| rng.gen_range(0.5f32..1.5)).collect();
                let mut after = before.clone();
                let did = mutate_child(&mut after, &config, &mut rng);
                assert_eq!(did, after != before);
                mutated += did as usize;
            }
            // Binomial sd at most 0.0036.
            let rate = mutated as f64 / trials as f64;
            assert!((rate - alpha).abs() < 0.015, "alpha {alpha}: rate {rate}");
        }
    }

    #[test]
    fn bad_inputs_are_reported() {
        let mut rng = ChaCha8Rng::seed_from_u64(28);
        let config = GaConfig::default();
        let population = initial_population(&config, &mut rng);
        let err = next_generation(&population[..49], &[0.0; 49], &config, &mut rng).unwrap_err();
        assert!(err.to_string().contains("50"), "{err}");
        assert!(next_generation(&population, &[0.0; 49], &config, &mut rng).is_err(), "a novelty score each");
        let mut novelty = vec![1.0; 50];
        novelty[7] = f64::NAN;
        let err = next_generation(&population, &novelty, &config, &mut rng).unwrap_err();
        assert!(err.to_string().contains("individual 7"), "{err}");
        let bad = GaConfig { elites: 60, ..config };
        assert!(next_generation(&population, &[1.0; 50], &bad, &mut rng).is_err());
    }
}
