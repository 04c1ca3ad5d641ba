//! What every benchmark shares: each measures a figure and the limit it is held
//! against in the same run, in rounds whose order alternates, and reports the spread
//! of the rounds (min, median, max) for both sides and for their ratio, so the noise
//! of a shared machine is visible beside the figure.

use std::time::Duration;

use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::policy::Policy;

/// One side of a benchmark: what is measured, or the limit it is held against.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Side {
    Figure,
    Limit,
}

/// Even rounds (or pairs) run the figure first, odd ones the limit first, so warm
/// caches, clock ramps and a neighbour's bursts do not always favour one side.
pub fn first_side(round: usize) -> Side {
    if round.is_multiple_of(2) {
        Side::Figure
    } else {
        Side::Limit
    }
}

/// Runs both sides of round `round` in its order ([`first_side`]); returns
/// (figure, limit). `state` is what both sides work on (an env, a model).
pub fn run_round<S, A, B, E>(
    round: usize,
    state: &mut S,
    figure: impl FnOnce(&mut S) -> Result<A, E>,
    limit: impl FnOnce(&mut S) -> Result<B, E>,
) -> Result<(A, B), E> {
    match first_side(round) {
        Side::Figure => {
            let f = figure(state)?;
            Ok((f, limit(state)?))
        }
        Side::Limit => {
            let l = limit(state)?;
            Ok((figure(state)?, l))
        }
    }
}

/// The spread of what the rounds measured.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    pub min: f64,
    /// An even count's median is the mean of its middle two.
    pub median: f64,
    pub max: f64,
}

impl Spread {
    /// The spread of `values` (at least one).
    pub fn of(values: &[f64]) -> Spread {
        assert!(!values.is_empty(), "a spread needs at least one value");
        let mut sorted = values.to_vec();
        sorted.sort_by(f64::total_cmp);
        let n = sorted.len();
        Spread { min: sorted[0], median: (sorted[(n - 1) / 2] + sorted[n / 2]) / 2.0, max: sorted[n - 1] }
    }

    /// Each value through `f`, which must keep their order (a unit, a rounding).
    pub fn map(self, f: impl Fn(f64) -> f64) -> Spread {
        Spread { min: f(self.min), median: f(self.median), max: f(self.max) }
    }
}

/// Each round's rate on both sides, in the same unit.
#[derive(Clone, Debug, Default)]
pub struct Rounds {
    figure: Vec<f64>,
    limit: Vec<f64>,
}

impl Rounds {
    pub fn push(&mut self, figure_rate: f64, limit_rate: f64) {
        self.figure.push(figure_rate);
        self.limit.push(limit_rate);
    }

    pub fn len(&self) -> usize {
        self.figure.len()
    }

    pub fn is_empty(&self) -> bool {
        self.figure.is_empty()
    }

    pub fn figure(&self) -> Spread {
        Spread::of(&self.figure)
    }

    pub fn limit(&self) -> Spread {
        Spread::of(&self.limit)
    }

    /// The spread of each round's figure / limit (not the ratio of the spreads).
    pub fn ratio(&self) -> Spread {
        let ratios: Vec<f64> = self.figure.iter().zip(&self.limit).map(|(f, l)| f / l).collect();
        Spread::of(&ratios)
    }
}

/// A round made of pairs (one run of each side, the order alternating pair by pair):
/// the time each side took so far.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PairedRound {
    pub figure: Duration,
    pub limit: Duration,
    pub pairs: usize,
}

impl PairedRound {
    /// Which side the next pair runs first.
    pub fn next_first(&self) -> Side {
        first_side(self.pairs)
    }

    pub fn add(&mut self, figure: Duration, limit: Duration) {
        self.figure += figure;
        self.limit += limit;
        self.pairs += 1;
    }

    /// Done once both sides together took `budget`, and each order ran at least once.
    pub fn is_full(&self, budget: Duration) -> bool {
        self.pairs >= 2 && self.figure + self.limit >= budget
    }

    /// Both sides' rates when each pair does `units` of work on each side.
    pub fn rates(&self, units: f64) -> (f64, f64) {
        let work = units * self.pairs as f64;
        (work / self.figure.as_secs_f64(), work / self.limit.as_secs_f64())
    }
}

/// Random policies in the pipeline benchmark's episodes.
pub const BENCH_POLICIES: usize = 16;

/// The pipeline benchmark's episodes, the same with IPC and without: job `i` runs
/// policy `i % BENCH_POLICIES` from episode seed `seed + i`.
pub struct BenchJobs {
    seed: u64,
    policies: Vec<Policy>,
}

/// One of [`BenchJobs`]' episodes.
pub struct BenchJob<'a> {
    pub policy_index: usize,
    pub policy: &'a Policy,
    pub episode_seed: u64,
}

impl BenchJobs {
    pub fn new(seed: u64) -> BenchJobs {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        BenchJobs { seed, policies: (0..BENCH_POLICIES).map(|_| Policy::random(&mut rng)).collect() }
    }

    pub fn job(&self, i: u64) -> BenchJob<'_> {
        let policy_index = (i % BENCH_POLICIES as u64) as usize;
        // Episode RNGs are seeded through seed_from_u64, which spreads neighbouring seeds apart.
        BenchJob { policy_index, policy: &self.policies[policy_index], episode_seed: self.seed.wrapping_add(i) }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spread_of_odd_and_even_counts() {
        assert_eq!(Spread::of(&[3.0, 1.0, 2.0]), Spread { min: 1.0, median: 2.0, max: 3.0 });
        assert_eq!(Spread::of(&[4.0, 1.0, 3.0, 2.0]), Spread { min: 1.0, median: 2.5, max: 4.0 });
        assert_eq!(Spread::of(&[5.0]), Spread { min: 5.0, median: 5.0, max: 5.0 });
        assert_eq!(Spread::of(&[1.0, 3.0]).map(|x| x * 5.0), Spread { min: 5.0, median: 10.0, max: 15.0 });
    }

    #[test]
    #[should_panic(expected = "at least one")]
    fn spread_of_nothing_is_a_bug() {
        Spread::of(&[]);
    }

    #[test]
    fn the_ratio_spread_is_taken_round_by_round() {
        let mut r = Rounds::default();
        // Figure and limit both fast in round 0, both slow in round 1: the ratio is steady.
        r.push(10.0, 20.0);
        r.push(1.0, 2.0);
        r.push(3.0, 4.0);
        assert_eq!(r.len(), 3);
        assert_eq!(r.figure(), Spread { min: 1.0, median: 3.0, max: 10.0 });
        assert_eq!(r.limit(), Spread { min: 2.0, median: 4.0, max: 20.0 });
        assert_eq!(r.ratio(), Spread { min: 0.5, median: 0.5, max: 0.75 });
    }

    #[test]
    fn rounds_alternate_which_side_goes_first() {
        let order = |round| {
            let mut ran = Vec::new();
            let (f, l) = run_round(
                round,
                &mut ran,
                |ran: &mut Vec<Side>| {
                    ran.push(Side::Figure);
                    Ok::<_, ()>("figure")
                },
                |ran: &mut Vec<Side>| {
                    ran.push(Side::Limit);
                    Ok("limit")
                },
            )
            .unwrap();
            assert_eq!((f, l), ("figure", "limit"), "results come back as (figure, limit) whatever the order");
            ran
        };
        assert_eq!(order(0), [Side::Figure, Side::Limit]);
        assert_eq!(order(1), [Side::Limit, Side::Figure]);
        assert_eq!(order(2), [Side::Figure, Side::Limit]);
        let failed: Result<((), ()), &str> = run_round(1, &mut (), |_| Ok(()), |_| Err("limit failed"));
        assert_eq!(failed, Err("limit failed"));
    }

    #[test]
    fn a_paired_round_runs_both_orders_and_its_budget() {
        let ms = Duration::from_millis;
        let mut round = PairedRound::default();
        assert_eq!(round.next_first(), Side::Figure);
        round.add(ms(400), ms(700));
        assert!(!round.is_full(ms(1000)), "one pair has run only one order");
        assert_eq!(round.next_first(), Side::Limit);
        round.add(ms(100), ms(300));
        assert!(round.is_full(ms(1000)));
        assert!(!round.is_full(ms(1501)));
        let (figure, limit) = round.rates(500.0);
        assert_eq!((figure, limit), (1000.0 / 0.5, 1000.0 / 1.0));
    }

    #[test]
    fn bench_jobs_are_a_function_of_seed_and_index() {
        let (a, b) = (BenchJobs::new(7), BenchJobs::new(7));
        for i in [0, 1, 15, 16, 1000] {
            let (ja, jb) = (a.job(i), b.job(i));
            assert_eq!((ja.policy_index, ja.episode_seed), (jb.policy_index, jb.episode_seed));
            assert_eq!(ja.policy.params(), jb.policy.params());
        }
        assert_eq!(a.job(17).policy_index, 1);
        assert_ne!(a.job(0).policy.params(), a.job(1).policy.params());
        assert_ne!(a.job(0).episode_seed, a.job(16).episode_seed, "same policy, another episode");
        assert_ne!(BenchJobs::new(8).job(0).policy.params(), a.job(0).policy.params());
    }
}
