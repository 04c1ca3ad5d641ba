//! Variation of genes bounded to a box, as pymoo 0.4's real-coded NSGA-II does it
//! for the authors' `ns_lc.py` (docs/reference.md#baselines; the `authors-code`
//! preset's [`shared::config::Variation::Bounded`]): uniform initialisation in the
//! box (`real_random`), simulated binary crossover (`real_sbx`) and polynomial
//! mutation (`real_pm`), the bounded forms of Deb & Agrawal 1995 (SBX) and Deb &
//! Goyal 1996 (polynomial mutation) that Deb's NSGA-II code and pymoo use.
//!
//! Genes are f32 (the policy's); the operators compute in f64 and the result is
//! clamped into the box after rounding, so a gene never leaves it.

use rand::Rng;

/// Every gene's box: `lo <= gene <= hi`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Bounds {
    pub lo: f32,
    pub hi: f32,
}

impl Bounds {
    /// `[-bound, bound]`, as `ns_lc.py` bounds every gene.
    pub fn symmetric(bound: f64) -> anyhow::Result<Bounds> {
        anyhow::ensure!(bound.is_finite() && bound > 0.0, "gene bound must be finite and positive, got {bound}");
        let b = bound as f32;
        Ok(Bounds { lo: -b, hi: b })
    }

    fn width(self) -> f64 {
        self.hi as f64 - self.lo as f64
    }

    /// Rounds to a gene inside the box.
    fn gene(self, value: f64) -> f32 {
        (value as f32).clamp(self.lo, self.hi)
    }
}

/// Every gene drawn uniformly in the box (pymoo's `real_random` sampling).
pub fn uniform_genes<R: Rng>(genes: &mut [f32], bounds: Bounds, rng: &mut R) {
    for g in genes.iter_mut() {
        *g = bounds.gene(rng.gen_range(bounds.lo as f64..=bounds.hi as f64));
    }
}

/// Polynomial mutation: each gene, with probability `gene_prob`, moves by
/// `delta_q * (hi - lo)`, where delta_q follows the bounded polynomial
/// distribution of index `eta` (larger eta: smaller steps). With
/// `d1 = (y - lo) / (hi - lo)`, `d2 = (hi - y) / (hi - lo)` and u ~ U[0, 1):
///
/// ```text
/// u <= 1/2:  delta_q = (2u + (1 - 2u) (1 - d1)^(eta+1))^(1/(eta+1)) - 1        in [-d1, 0]
/// u >  1/2:  delta_q = 1 - (2(1 - u) + 2(u - 1/2) (1 - d2)^(eta+1))^(1/(eta+1))  in [0, d2]
/// ```
///
/// so a step never crosses a bound; far from both the steps are the unbounded
/// polynomial distribution, density (eta + 1)/2 (1 - |delta|)^eta on [-1, 1].
/// Returns how many genes drew a step (a step may round to no change).
pub fn polynomial_mutation<R: Rng>(genes: &mut [f32], bounds: Bounds, gene_prob: f64, eta: f64, rng: &mut R) -> usize {
    let width = bounds.width();
    let power = 1.0 / (eta + 1.0);
    let mut mutated = 0;
    for g in genes.iter_mut() {
        if !rng.gen_bool(gene_prob) {
            continue;
        }
        mutated += 1;
        let y = (*g as f64).clamp(bounds.lo as f64, bounds.hi as f64);
        let u: f64 = rng.gen();
        let delta_q = if u <= 0.5 {
            let d1 = (y - bounds.lo as f64) / width;
            (2.0 * u + (1.0 - 2.0 * u) * (1.0 - d1).powf(eta + 1.0)).powf(power) - 1.0
        } else {
            let d2 = (bounds.hi as f64 - y) / width;
            1.0 - (2.0 * (1.0 - u) + 2.0 * (u - 0.5) * (1.0 - d2).powf(eta + 1.0)).powf(power)
        };
        *g = bounds.gene(y + delta_q * width);
    }
    mutated
}

/// SBX swaps each gene pair's roles with this probability, and crosses each gene
/// with it (Deb's code and pymoo 0.4: 0.5 per variable).
pub const SBX_GENE_PROB: f64 = 0.5;
/// Genes of two parents closer than this are left as they are: the spread is
/// relative to their gap, which is then nothing (pymoo 0.4's 1e-14).
pub const SBX_MIN_GAP: f64 = 1e-14;

/// Simulated binary crossover of two children, in place (each starts as a copy of
/// its parent). With probability `prob` the pair crosses at all; then each gene,
/// with probability [`SBX_GENE_PROB`], becomes two values spread about the
/// parents' mean by a factor beta_q of their gap, drawn from SBX's polynomial
/// distribution of index `eta` cut at the bounds, and the two land in either child
/// with equal probability. With `y1 < y2` the parents' genes and u ~ U[0, 1):
///
/// ```text
/// c1 = (y1 + y2)/2 - beta_q(b1) (y2 - y1)/2,   b1 = 1 + 2 (y1 - lo) / (y2 - y1)
/// c2 = (y1 + y2)/2 + beta_q(b2) (y2 - y1)/2,   b2 = 1 + 2 (hi - y2) / (y2 - y1)
/// alpha = 2 - b^-(eta+1)
/// beta_q(b) = (u alpha)^(1/(eta+1))              if u <= 1/alpha
///             (1 / (2 - u alpha))^(1/(eta+1))    otherwise
/// ```
///
/// Far from the bounds alpha -> 2 and beta_q has density (eta+1)/2 beta^eta on
/// [0, 1] and (eta+1)/2 beta^-(eta+2) beyond: half the draws contract, and
/// c1 + c2 = y1 + y2. Returns whether the pair crossed.
pub fn simulated_binary_crossover<R: Rng>(a: &mut [f32], b: &mut [f32], bounds: Bounds, prob: f64, eta: f64, rng: &mut R) -> bool {
    assert_eq!(a.len(), b.len(), "SBX crosses genomes of one length");
    if !rng.gen_bool(prob) {
        return false;
    }
    let power = 1.0 / (eta + 1.0);
    let (lo, hi) = (bounds.lo as f64, bounds.hi as f64);
    for (x, z) in a.iter_mut().zip(b.iter_mut()) {
        if !rng.gen_bool(SBX_GENE_PROB) {
            continue;
        }
        let (y1, y2) = if x <= z { (*x as f64, *z as f64) } else { (*z as f64, *x as f64) };
        let gap = y2 - y1;
        if gap <= SBX_MIN_GAP {
            continue;
        }
        let u: f64 = rng.gen();
        let beta_q = |beta: f64| {
            let alpha = 2.0 - beta.powf(-(eta + 1.0));
            if u <= 1.0 / alpha {
                (u * alpha).powf(power)
            } else {
                (1.0 / (2.0 - u * alpha)).powf(power)
            }
        };
        let mid = 0.5 * (y1 + y2);
        let c1 = mid - 0.5 * beta_q(1.0 + 2.0 * (y1 - lo) / gap) * gap;
        let c2 = mid + 0.5 * beta_q(1.0 + 2.0 * (hi - y2) / gap) * gap;
        let (c1, c2) = if rng.gen_bool(SBX_GENE_PROB) { (c2, c1) } else { (c1, c2) };
        *x = bounds.gene(c1);
        *z = bounds.gene(c2);
    }
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const BOX: f64 = 10_000.0;

    fn bounds() -> Bounds {
        Bounds::symmetric(BOX).unwrap()
    }

    #[test]
    fn uniform_genes_fill_the_box_evenly() {
        let mut rng = ChaCha8Rng::seed_from_u64(41);
        let mut genes = vec![0.0f32; 100_000];
        uniform_genes(&mut genes, bounds(), &mut rng);
        assert!(genes.iter().all(|g| (-10_000.0..=10_000.0).contains(g)));
        let n = genes.len() as f64;
        let mean = genes.iter().map(|&g| g as f64).sum::<f64>() / n;
        let var = genes.iter().map(|&g| (g as f64 - mean).powi(2)).sum::<f64>() / n;
        // U[-B, B]: mean 0 (standard error B / sqrt(3n) = 18), variance B^2 / 3.
        assert!(mean.abs() < 100.0, "{mean}");
        assert!((var / (BOX * BOX / 3.0) - 1.0).abs() < 0.02, "{var}");
        // A tenth of the box holds a tenth of the genes.
        let low = genes.iter().filter(|&&g| g < -8_000.0).count() as f64 / n;
        assert!((low - 0.1).abs() < 0.005, "{low}");
        assert!(Bounds::symmetric(0.0).is_err() && Bounds::symmetric(f64::NAN).is_err());
    }

    #[test]
    fn polynomial_mutation_at_probability_zero_is_the_identity() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let mut genes = vec![0.0f32; 1000];
        uniform_genes(&mut genes, bounds(), &mut rng);
        let before = genes.clone();
        assert_eq!(polynomial_mutation(&mut genes, bounds(), 0.0, 20.0, &mut rng), 0);
        assert_eq!(genes, before);
        // At probability 1 every gene is drawn again.
        assert_eq!(polynomial_mutation(&mut genes, bounds(), 1.0, 20.0, &mut rng), 1000);
        assert!(genes.iter().zip(&before).filter(|(a, b)| a != b).count() > 990);
    }

    /// The steps of genes at `start` mutated `n` times, in units of the box's width.
    fn steps(start: f32, eta: f64, n: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
        let b = bounds();
        let mut genes = vec![start; n];
        polynomial_mutation(&mut genes, b, 1.0, eta, rng);
        genes.iter().map(|&g| (g as f64 - start as f64) / b.width()).collect()
    }

    /// E|delta| of the steps from the box's centre. There the bounds are half a
    /// width away on each side, and each half of the step distribution is the
    /// unbounded density (eta+1)/2 (1 - |t|)^eta cut at |t| = 1/2 and scaled to mass
    /// 1/2 (its CDF below 0 is ((1+t)^(eta+1) - c) / (2(1 - c)), c = (1/2)^(eta+1)).
    /// Integrating t (eta+1)(1-t)^eta over [0, 1/2] gives the numerator.
    fn centre_mean_abs_step(eta: f64) -> f64 {
        let c = 0.5f64.powf(eta + 1.0);
        (1.0 / (eta + 2.0) - c + (eta + 1.0) / (eta + 2.0) * c * 0.5) / (1.0 - c)
    }

    #[test]
    fn polynomial_steps_follow_the_distribution() {
        let mut rng = ChaCha8Rng::seed_from_u64(43);
        // eta 0 is uniform on [-1/2, 1/2]: the formula's 1/4.
        assert!((centre_mean_abs_step(0.0) - 0.25).abs() < 1e-15);
        for eta in [0.0, 5.0, 20.0, 60.0] {
            let d = steps(0.0, eta, 200_000, &mut rng);
            let n = d.len() as f64;
            let mean = d.iter().sum::<f64>() / n;
            let abs = d.iter().map(|x| x.abs()).sum::<f64>() / n;
            let sq = d.iter().map(|x| x * x).sum::<f64>() / n;
            assert!(d.iter().all(|x| x.abs() <= 0.5), "eta {eta}: a step left the box");
            // Centred: within five standard errors of 0.
            assert!(mean.abs() < 5.0 * (sq / n).sqrt(), "eta {eta}: mean {mean}");
            assert!((abs / centre_mean_abs_step(eta) - 1.0).abs() < 0.01, "eta {eta}: E|d| {abs}");
            if eta >= 20.0 {
                // (1/2)^(eta+1) < 1e-6: the unbounded distribution, whose
                // E|delta| = 1/(eta+2) and E[delta^2] = 2/((eta+2)(eta+3)).
                assert!((abs * (eta + 2.0) - 1.0).abs() < 0.01, "eta {eta}: E|d| {abs}");
                assert!((sq * (eta + 2.0) * (eta + 3.0) / 2.0 - 1.0).abs() < 0.02, "eta {eta}: E[d^2] {sq}");
            }
        }
    }

    #[test]
    fn polynomial_mutation_near_a_bound_stays_inside_and_leans_away() {
        let mut rng = ChaCha8Rng::seed_from_u64(44);
        let b = bounds();
        for start in [b.hi, b.hi - 1.0, b.lo, b.lo + 0.5] {
            let mut genes = vec![start; 50_000];
            polynomial_mutation(&mut genes, b, 1.0, 20.0, &mut rng);
            assert!(genes.iter().all(|g| (b.lo..=b.hi).contains(g)), "start {start}");
            // Half the draws would step outwards; cut at the bound, they pile up
            // close to it, so the mean moves inwards.
            let mean = genes.iter().map(|&g| g as f64).sum::<f64>() / genes.len() as f64;
            assert!((mean - start as f64) * (start as f64).signum() < -100.0, "start {start}: mean {mean}");
        }
        // Genes outside the box (none should be) are brought into it.
        let mut outside = vec![2.0 * BOX as f32; 10];
        polynomial_mutation(&mut outside, b, 1.0, 20.0, &mut rng);
        assert!(outside.iter().all(|g| (b.lo..=b.hi).contains(g)));
    }

    #[test]
    fn polynomial_mutation_touches_about_gene_prob_of_the_genes() {
        let mut rng = ChaCha8Rng::seed_from_u64(45);
        let mut genes = vec![0.0f32; 100_000];
        let touched = polynomial_mutation(&mut genes, bounds(), 0.1, 20.0, &mut rng);
        // Binomial(100,000, 0.1): standard deviation 95.
        assert!((touched as i64 - 10_000).abs() < 500, "{touched}");
        assert_eq!(genes.iter().filter(|&&g| g != 0.0).count(), touched);
    }

    #[test]
    fn sbx_spreads_about_the_parents_mean() {
        let mut rng = ChaCha8Rng::seed_from_u64(46);
        let b = bounds();
        let eta = 15.0;
        let (p1, p2) = (-50.0f32, 50.0f32);
        let n = 100_000;
        let mut a = vec![p1; n];
        let mut c = vec![p2; n];
        assert!(simulated_binary_crossover(&mut a, &mut c, b, 1.0, eta, &mut rng));
        let crossed: Vec<(f64, f64)> =
            a.iter().zip(&c).filter(|(x, z)| **x != p1 || **z != p2).map(|(&x, &z)| (x as f64, z as f64)).collect();
        // Half the genes cross.
        let share = crossed.len() as f64 / n as f64;
        assert!((share - 0.5).abs() < 0.01, "{share}");
        // Far from the bounds the children keep the parents' mean...
        assert!(crossed.iter().all(|(x, z)| (x + z).abs() < 1e-3), "mean moved");
        // ...half of them contract (beta < 1), the contracting ones with
        // E[beta] = (eta+1)/(eta+2), and the roles swap half the time.
        let beta: Vec<f64> = crossed.iter().map(|(x, z)| (z - x).abs() / 100.0).collect();
        let inner: Vec<f64> = beta.iter().copied().filter(|&x| x <= 1.0).collect();
        let inner_share = inner.len() as f64 / beta.len() as f64;
        assert!((inner_share - 0.5).abs() < 0.01, "{inner_share}");
        let inner_mean = inner.iter().sum::<f64>() / inner.len() as f64;
        assert!((inner_mean - (eta + 1.0) / (eta + 2.0)).abs() < 0.003, "{inner_mean}");
        let swapped = crossed.iter().filter(|(x, z)| x > z).count() as f64 / crossed.len() as f64;
        assert!((swapped - 0.5).abs() < 0.01, "{swapped}");
    }

    #[test]
    fn sbx_near_a_bound_follows_the_cut_distribution() {
        // Parents 0 and 2 with the lower bound 1 below: b1 = 1 + 2 (0 - (-1)) / 2 = 2.
        // The lower child contracts (c1 >= y1, beta_q <= 1) exactly when
        // u <= 1/alpha, alpha = 2 - 2^-(eta+1); beyond, beta_q reaches at most b1,
        // which puts c1 on the bound.
        let mut rng = ChaCha8Rng::seed_from_u64(48);
        let b = Bounds { lo: -1.0, hi: 10_000.0 };
        for eta in [1.0, 4.0] {
            let n = 100_000;
            let (mut x, mut z) = (vec![0.0f32; n], vec![2.0f32; n]);
            simulated_binary_crossover(&mut x, &mut z, b, 1.0, eta, &mut rng);
            let crossed: Vec<(f32, f32)> =
                x.iter().zip(&z).filter(|(p, q)| **p != 0.0 || **q != 2.0).map(|(p, q)| (p.min(*q), p.max(*q))).collect();
            assert!(crossed.iter().all(|&(c1, _)| c1 >= b.lo));
            let share = |f: &dyn Fn(&(f32, f32)) -> bool| crossed.iter().filter(|c| f(c)).count() as f64 / crossed.len() as f64;
            let alpha = 2.0 - 2.0f64.powf(-(eta + 1.0));
            let contracted = share(&|&(c1, _)| c1 >= 0.0);
            assert!((contracted - 1.0 / alpha).abs() < 0.01, "eta {eta}: {contracted} vs {}", 1.0 / alpha);
            // The upper child has the far bound: b2 ~ 10^4, alpha ~ 2, half contract.
            let upper = share(&|&(_, c2)| c2 <= 2.0);
            assert!((upper - 0.5).abs() < 0.01, "eta {eta}: upper {upper}");
        }
    }

    #[test]
    fn sbx_stays_in_bounds_and_skips_when_it_should() {
        let mut rng = ChaCha8Rng::seed_from_u64(47);
        let b = bounds();
        let mut a = vec![b.hi; 10_000];
        let mut c = vec![b.lo; 10_000];
        a[..100].fill(b.hi - 1.0);
        simulated_binary_crossover(&mut a, &mut c, b, 1.0, 2.0, &mut rng);
        assert!(a.iter().chain(&c).all(|g| (b.lo..=b.hi).contains(g)));

        // Probability 0: untouched; equal parents: untouched.
        let (mut x, mut z) = (vec![1.0f32; 100], vec![2.0f32; 100]);
        assert!(!simulated_binary_crossover(&mut x, &mut z, b, 0.0, 15.0, &mut rng));
        assert_eq!((x.as_slice(), z.as_slice()), (&[1.0f32; 100][..], &[2.0f32; 100][..]));
        let (mut x, mut z) = (vec![3.0f32; 100], vec![3.0f32; 100]);
        assert!(simulated_binary_crossover(&mut x, &mut z, b, 1.0, 15.0, &mut rng));
        assert!(x.iter().chain(&z).all(|&g| g == 3.0));
    }
}
