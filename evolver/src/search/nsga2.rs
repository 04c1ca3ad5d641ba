//! NSGA-II's selection (Deb, Pratap, Agarwal & Meyarivan 2002, "A fast and elitist
//! multiobjective genetic algorithm: NSGA-II", IEEE TEC 6(2)), for NS-LC
//! (docs/reference.md#baselines). Every objective is maximised here (the paper
//! minimises; nothing else changes).
//!
//! One generation, as the paper's main loop (§III-C) reads:
//!
//! ```text
//! R = P ∪ Q                                   // parents and their offspring, scored
//! (survivors, ranking) = select_survivors(R)  // fronts whole, the split one by crowding
//! Q' = offspring of ranking.tournament(rng)   // binary crowded tournaments over P'
//! ```
//!
//! Generation 0 has no offspring yet: its tournaments use [`Ranking::of`] the
//! initial population. Every choice is a function of the objectives and the
//! caller's RNG; ties go by index, so no result depends on a sort algorithm.

use std::cmp::Ordering;

use rand::Rng;

/// Whether `a` dominates `b` (§II): no worse in any objective and better in one.
pub fn dominates<const M: usize>(a: &[f64; M], b: &[f64; M]) -> bool {
    a.iter().zip(b).all(|(x, y)| x >= y) && a.iter().zip(b).any(|(x, y)| x > y)
}

/// §III-A's fast non-dominated sort: the fronts F1, F2, ... as indices into
/// `points`, each ascending. F1 is the points no other dominates; F(r+1) those
/// dominated only by points of F1..Fr. Equal points never dominate each other,
/// so duplicates share a front. O(M N^2).
pub fn non_dominated_fronts<const M: usize>(points: &[[f64; M]]) -> Vec<Vec<usize>> {
    let n = points.len();
    // S_p: the points p dominates; n_p: how many dominate p.
    let mut dominated_by: Vec<Vec<usize>> = vec![Vec::new(); n];
    let mut domination_count = vec![0usize; n];
    for p in 0..n {
        for q in p + 1..n {
            if dominates(&points[p], &points[q]) {
                dominated_by[p].push(q);
                domination_count[q] += 1;
            } else if dominates(&points[q], &points[p]) {
                dominated_by[q].push(p);
                domination_count[p] += 1;
            }
        }
    }
    let mut fronts = Vec::new();
    let mut current: Vec<usize> = (0..n).filter(|&p| domination_count[p] == 0).collect();
    while !current.is_empty() {
        let mut next = Vec::new();
        for &p in &current {
            for &q in &dominated_by[p] {
                domination_count[q] -= 1;
                if domination_count[q] == 0 {
                    next.push(q);
                }
            }
        }
        next.sort_unstable();
        fronts.push(current);
        current = next;
    }
    fronts
}

/// §III-B's crowding-distance assignment over one front, aligned with `front`.
/// Per objective, the front is sorted (ties by index); its two ends get infinity
/// and every other point adds the gap between its neighbours, normalised by the
/// objective's range over the front. An objective constant over the front says
/// nothing about spread: it adds nothing, ends included (the paper divides by
/// that range, leaving 0/0). A front of one or two points is all ends: infinity.
/// Duplicates of one point sit next to each other in the sort, so they get
/// different distances by index, as the paper's procedure gives them.
pub fn crowding_distances<const M: usize>(points: &[[f64; M]], front: &[usize]) -> Vec<f64> {
    let len = front.len();
    if len <= 2 {
        return vec![f64::INFINITY; len];
    }
    let mut distance = vec![0.0; len];
    // Positions in `front`, sorted by one objective.
    let mut order: Vec<usize> = (0..len).collect();
    // One objective's values over the front at a time.
    for value in (0..M).map(|m| front.iter().map(|&i| points[i][m]).collect::<Vec<f64>>()) {
        order.sort_by(|&a, &b| value[a].total_cmp(&value[b]).then(front[a].cmp(&front[b])));
        let (first, last) = (order[0], order[len - 1]);
        let range = value[last] - value[first];
        if range <= 0.0 {
            continue;
        }
        distance[first] = f64::INFINITY;
        distance[last] = f64::INFINITY;
        for w in order.windows(3) {
            distance[w[1]] += (value[w[2]] - value[w[0]]) / range;
        }
    }
    distance
}

/// Every individual's non-domination rank (0 for F1) and crowding distance within
/// its front: what the crowded-comparison operator reads.
#[derive(Clone, Debug, PartialEq)]
pub struct Ranking {
    pub rank: Vec<usize>,
    pub crowding: Vec<f64>,
}

impl Ranking {
    /// Sorts `points` into fronts and measures crowding in each. Objectives must be
    /// finite: NaN is neither better nor worse than anything and breaks dominance.
    pub fn of<const M: usize>(points: &[[f64; M]]) -> anyhow::Result<Ranking> {
        if let Some(i) = points.iter().position(|p| p.iter().any(|v| !v.is_finite())) {
            anyhow::bail!("objectives of individual {i} are {:?}, not all finite", points[i]);
        }
        let mut ranking = Ranking { rank: vec![0; points.len()], crowding: vec![0.0; points.len()] };
        for (r, front) in non_dominated_fronts(points).iter().enumerate() {
            for (&i, d) in front.iter().zip(crowding_distances(points, front)) {
                ranking.rank[i] = r;
                ranking.crowding[i] = d;
            }
        }
        Ok(ranking)
    }

    pub fn len(&self) -> usize {
        self.rank.len()
    }

    pub fn is_empty(&self) -> bool {
        self.rank.is_empty()
    }

    /// §III-C's crowded-comparison operator: `Less` when `a` is better, i.e. of a
    /// lower rank, or of the same rank and less crowded (larger distance).
    pub fn crowded_cmp(&self, a: usize, b: usize) -> Ordering {
        self.rank[a].cmp(&self.rank[b]).then(self.crowding[b].total_cmp(&self.crowding[a]))
    }

    /// Every index, best first by [`Ranking::crowded_cmp`], ties by index.
    pub fn crowded_order(&self) -> Vec<usize> {
        let mut order: Vec<usize> = (0..self.len()).collect();
        order.sort_by(|&a, &b| self.crowded_cmp(a, b).then(a.cmp(&b)));
        order
    }

    /// The ranking of `indices`, in their order.
    pub fn subset(&self, indices: &[usize]) -> Ranking {
        Ranking {
            rank: indices.iter().map(|&i| self.rank[i]).collect(),
            crowding: indices.iter().map(|&i| self.crowding[i]).collect(),
        }
    }

    /// A binary tournament (§III-C: "binary tournament selection ... based on the
    /// crowded-comparison operator"): two indices drawn uniformly with replacement,
    /// the better one wins. A full tie (same rank and distance) goes to the second
    /// draw, as [`crate::ga::tournament`] breaks its ties.
    pub fn tournament<R: Rng>(&self, rng: &mut R) -> usize {
        assert!(!self.is_empty(), "a tournament needs individuals");
        let first = rng.gen_range(0..self.len());
        let second = rng.gen_range(0..self.len());
        match self.crowded_cmp(first, second) {
            Ordering::Less => first,
            _ => second,
        }
    }
}

/// §III-C's elitist survivor selection: the `n` best of `points` (parents and
/// offspring together) in crowded order. Whole fronts first, while they fit; then
/// the front that does not fit, by crowding distance descending, ties by index.
/// Returns the survivors' indices, best first, and their ranks and distances as
/// measured over all of `points`: the next generation's tournaments use those
/// (the paper does not re-rank the survivors). `n` larger than `points` keeps all.
pub fn select_survivors<const M: usize>(points: &[[f64; M]], n: usize) -> anyhow::Result<(Vec<usize>, Ranking)> {
    let ranking = Ranking::of(points)?;
    let mut survivors = ranking.crowded_order();
    survivors.truncate(n);
    let kept = ranking.subset(&survivors);
    Ok((survivors, kept))
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    const INF: f64 = f64::INFINITY;

    /// The hand-worked example (both objectives maximised):
    ///
    /// ```text
    ///  index:   0      1      2      3      4      5      6      7      8
    ///  point: (1,5)  (2,4)  (3,3)  (2,2)  (1,1)  (3,3)  (0,5)  (4,1)  (1,4)
    /// ```
    ///
    /// F1 = {0, 1, 2, 5, 7}: nothing is >= them everywhere and > somewhere; 2 and 5
    /// are equal, so neither dominates the other. Without F1, F2 = {3, 6, 8}: 3 is
    /// dominated by 1 and 2, 6 by 0, 8 by 0 and 1, but none of them by each other.
    /// F3 = {4}, dominated by 3.
    ///
    /// Crowding in F1. Objective 1 sorted (ties by index): 0:1, 1:2, 2:3, 5:3, 7:4,
    /// range 3: ends 0, 7 infinite; 1 gets (3-1)/3, 2 gets (3-2)/3, 5 gets (4-3)/3.
    /// Objective 2 sorted: 7:1, 2:3, 5:3, 1:4, 0:5, range 4: ends 7, 0; 2 gets
    /// (3-1)/4, 5 gets (4-3)/4, 1 gets (5-3)/4. Totals: 1 = 2/3 + 1/2 = 7/6,
    /// 2 = 1/3 + 1/2 = 5/6, 5 = 1/3 + 1/4 = 7/12 (the duplicates differ by index).
    /// F2, objective 1: 6:0, 8:1, 3:2, range 2, 8 gets 2/2; objective 2: 3:2, 8:4,
    /// 6:5, range 3, 8 gets 3/3; so 3, 6 infinite, 8 = 2. F3 alone: infinite.
    fn worked_example() -> Vec<[f64; 2]> {
        vec![[1., 5.], [2., 4.], [3., 3.], [2., 2.], [1., 1.], [3., 3.], [0., 5.], [4., 1.], [1., 4.]]
    }

    fn assert_close(got: &[f64], want: &[f64]) {
        assert_eq!(got.len(), want.len(), "{got:?} vs {want:?}");
        for (g, w) in got.iter().zip(want) {
            assert!(g == w || (g - w).abs() < 1e-12, "{got:?} vs {want:?}");
        }
    }

    #[test]
    fn worked_example_fronts_and_crowding() {
        let p = worked_example();
        let fronts = non_dominated_fronts(&p);
        assert_eq!(fronts, vec![vec![0, 1, 2, 5, 7], vec![3, 6, 8], vec![4]]);
        assert_close(&crowding_distances(&p, &fronts[0]), &[INF, 7. / 6., 5. / 6., 7. / 12., INF]);
        assert_close(&crowding_distances(&p, &fronts[1]), &[INF, INF, 2.0]);
        assert_close(&crowding_distances(&p, &fronts[2]), &[INF]);

        let r = Ranking::of(&p).unwrap();
        assert_eq!(r.rank, vec![0, 0, 0, 1, 2, 0, 1, 0, 1]);
        assert_close(&r.crowding, &[INF, 7. / 6., 5. / 6., INF, INF, 7. / 12., INF, INF, 2.0]);
    }

    #[test]
    fn worked_example_survivors() {
        let p = worked_example();
        // Best first: F1 by distance (0 and 7 both infinite: index order), then F2's
        // infinite 3 and 6 by index, then 8, then F3.
        let full = [0, 7, 1, 2, 5, 3, 6, 8, 4];
        for n in 0..=p.len() + 2 {
            let (survivors, kept) = select_survivors(&p, n).unwrap();
            assert_eq!(survivors, full[..n.min(p.len())], "n = {n}");
            let all = Ranking::of(&p).unwrap();
            assert_eq!(kept, all.subset(&survivors));
        }
        // Six survivors: F1 whole, then the one of F2 that crowding prefers.
        let (six, kept) = select_survivors(&p, 6).unwrap();
        assert_eq!(six, vec![0, 7, 1, 2, 5, 3]);
        assert_eq!(kept.rank, vec![0, 0, 0, 0, 0, 1]);
    }

    #[test]
    fn dominance_is_strict_and_maximising() {
        assert!(dominates(&[2.0, 1.0], &[1.0, 1.0]));
        assert!(!dominates(&[1.0, 1.0], &[2.0, 1.0]));
        assert!(!dominates(&[1.0, 1.0], &[1.0, 1.0]));
        assert!(!dominates(&[2.0, 0.0], &[1.0, 1.0]) && !dominates(&[1.0, 1.0], &[2.0, 0.0]));
        assert!(dominates(&[0.0, 0.0, 1.0], &[0.0, 0.0, -1.0]));
    }

    #[test]
    fn ties_duplicates_and_constant_objectives() {
        // All equal: one front; every objective constant, so no ends and no gaps.
        let same = vec![[1.0, 2.0]; 5];
        assert_eq!(non_dominated_fronts(&same), vec![vec![0, 1, 2, 3, 4]]);
        assert_eq!(crowding_distances(&same, &[0, 1, 2, 3, 4]), vec![0.0; 5]);
        // Two equal points: both ends.
        assert_eq!(crowding_distances(&same, &[3, 1]), vec![INF, INF]);
        assert!(crowding_distances(&same, &[]).is_empty());
        assert!(non_dominated_fronts::<2>(&[]).is_empty());

        // Objective 0 constant over a three-objective front: it adds nothing, the
        // other two give the middle point 2/2 + 2/2 (with the paper's rule the ends
        // of objective 0's sort, 0 and 2, would be infinite and the middle 0/0).
        let flat = vec![[0.0, 1.0, 3.0], [0.0, 2.0, 2.0], [0.0, 3.0, 1.0]];
        assert_eq!(non_dominated_fronts(&flat), vec![vec![0, 1, 2]]);
        assert_close(&crowding_distances(&flat, &[0, 1, 2]), &[INF, 2.0, INF]);

        // Generation 0 of NS-LC: every objective 0, so the survivors are index order.
        let zero = vec![[0.0, 0.0]; 6];
        assert_eq!(select_survivors(&zero, 3).unwrap().0, vec![0, 1, 2]);

        assert!(Ranking::of(&[[0.0, f64::NAN]]).unwrap_err().to_string().contains("individual 0"));
        assert!(select_survivors(&[[1.0, 1.0], [f64::INFINITY, 0.0]], 1).is_err());
    }

    /// Points on a small integer grid: many ties and duplicates.
    fn grid_points(rng: &mut ChaCha8Rng, n: usize) -> Vec<[f64; 3]> {
        (0..n).map(|_| [rng.gen_range(0..4) as f64, rng.gen_range(0..4) as f64, rng.gen_range(0..3) as f64]).collect()
    }

    #[test]
    fn fronts_are_the_non_domination_layers() {
        let mut rng = ChaCha8Rng::seed_from_u64(31);
        for n in [1, 2, 5, 30, 100] {
            for _ in 0..20 {
                let p = grid_points(&mut rng, n);
                let fronts = non_dominated_fronts(&p);
                let mut rank = vec![usize::MAX; n];
                for (r, f) in fronts.iter().enumerate() {
                    assert!(!f.is_empty() && f.windows(2).all(|w| w[0] < w[1]), "{f:?}");
                    for &i in f {
                        assert_eq!(rank[i], usize::MAX, "{i} in two fronts");
                        rank[i] = r;
                    }
                }
                assert!(rank.iter().all(|&r| r != usize::MAX), "a point in no front");
                for i in 0..n {
                    for j in 0..n {
                        // Nothing is dominated by a point of its own or a later front...
                        if dominates(&p[j], &p[i]) {
                            assert!(rank[j] < rank[i], "{j} {:?} dominates {i} {:?}", p[j], p[i]);
                        }
                    }
                    // ...and each point past F1 is dominated by one of the front before.
                    if rank[i] > 0 {
                        assert!(fronts[rank[i] - 1].iter().any(|&j| dominates(&p[j], &p[i])), "{i} has no dominator");
                    }
                }
            }
        }
    }

    #[test]
    fn crowding_matches_a_direct_reading_of_the_definition() {
        // For each objective, a point's neighbours in the (value, index) order are
        // the nearest values on either side, found here by scanning the front.
        let mut rng = ChaCha8Rng::seed_from_u64(32);
        for _ in 0..200 {
            let n = rng.gen_range(3..40);
            let p = grid_points(&mut rng, n);
            for front in non_dominated_fronts(&p) {
                let got = crowding_distances(&p, &front);
                if front.len() <= 2 {
                    assert!(got.iter().all(|d| d.is_infinite()));
                    continue;
                }
                let key = |m: usize, i: usize| (p[front[i]][m], front[i]);
                let mut want = vec![0.0; front.len()];
                for m in 0..3 {
                    let lo = (0..front.len()).map(|i| key(m, i)).min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))).unwrap();
                    let hi = (0..front.len()).map(|i| key(m, i)).max_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1))).unwrap();
                    if hi.0 == lo.0 {
                        continue;
                    }
                    for (i, want) in want.iter_mut().enumerate() {
                        let k = key(m, i);
                        if k == lo || k == hi {
                            *want = INF;
                            continue;
                        }
                        let below = (0..front.len()).map(|j| key(m, j)).filter(|&o| o < k).max_by(|a, b| a.partial_cmp(b).unwrap()).unwrap();
                        let above = (0..front.len()).map(|j| key(m, j)).filter(|&o| o > k).min_by(|a, b| a.partial_cmp(b).unwrap()).unwrap();
                        *want += (above.0 - below.0) / (hi.0 - lo.0);
                    }
                }
                assert_close(&got, &want);
            }
        }
    }

    #[test]
    fn survivors_take_whole_fronts_then_the_least_crowded() {
        let mut rng = ChaCha8Rng::seed_from_u64(33);
        for _ in 0..100 {
            let p = grid_points(&mut rng, 100);
            let n = rng.gen_range(1..=100);
            let (survivors, kept) = select_survivors(&p, n).unwrap();
            assert_eq!(survivors.len(), n);
            let all = Ranking::of(&p).unwrap();
            let split = all.rank[*survivors.last().unwrap()];
            for i in 0..p.len() {
                let inside = survivors.contains(&i);
                if all.rank[i] < split {
                    assert!(inside, "{i} of an earlier front left out");
                } else if all.rank[i] > split {
                    assert!(!inside, "{i} of a later front kept");
                } else if !inside {
                    // Nobody of the split front who was kept is more crowded than one left out.
                    for &s in survivors.iter().filter(|&&s| all.rank[s] == split) {
                        assert!(all.crowding[s] >= all.crowding[i], "kept {s} over {i}");
                        assert!(all.crowding[s] > all.crowding[i] || s < i, "tie {s}, {i} not by index");
                    }
                }
            }
            assert_eq!(kept, all.subset(&survivors));
            assert!(survivors.windows(2).all(|w| all.crowded_cmp(w[0], w[1]) != Ordering::Greater));
        }
    }

    #[test]
    fn tournaments_prefer_lower_rank_then_less_crowding() {
        // Ten individuals in a strict crowded order: position 0 best. With two
        // draws with replacement, position r wins with ((n-r)^2 - (n-r-1)^2) / n^2.
        let ranking = Ranking {
            rank: vec![2, 0, 1, 0, 3, 1, 0, 2, 1, 0],
            crowding: vec![1.0, INF, 5.0, 0.5, 0.0, 0.25, 2.0, 0.1, INF, 0.0],
        };
        let order = ranking.crowded_order();
        assert_eq!(order, vec![1, 6, 3, 9, 8, 2, 5, 0, 7, 4]);
        let n = order.len();
        let mut rng = ChaCha8Rng::seed_from_u64(34);
        let draws = 200_000;
        let mut wins = vec![0u32; n];
        for _ in 0..draws {
            wins[ranking.tournament(&mut rng)] += 1;
        }
        for (pos, &i) in order.iter().enumerate() {
            let want = (((n - pos) * (n - pos) - (n - pos - 1) * (n - pos - 1)) as f64) / (n * n) as f64;
            let got = wins[i] as f64 / draws as f64;
            // 0.006 is over five standard errors at this many draws.
            assert!((got - want).abs() < 0.006, "position {pos} (index {i}): {got} vs {want}");
        }

        // Rank beats crowding: a rank-0 point at distance 0 beats a rank-1 one at infinity.
        let two = Ranking { rank: vec![1, 0], crowding: vec![INF, 0.0] };
        assert_eq!(two.crowded_cmp(1, 0), Ordering::Less);
        // A full tie goes to the second draw.
        let tied = Ranking { rank: vec![0; 4], crowding: vec![1.0; 4] };
        for seed in 0..20 {
            let mut a = ChaCha8Rng::seed_from_u64(seed);
            let mut b = a.clone();
            let _first = b.gen_range(0..4usize);
            let second = b.gen_range(0..4usize);
            assert_eq!(tied.tournament(&mut a), second);
        }
    }
}
