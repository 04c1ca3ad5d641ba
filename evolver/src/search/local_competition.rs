//! Local competition, NS-LC's second objective (docs/reference.md#baselines), in
//! both readings of [`Competition`]; larger is better in both, as NSGA-II
//! ([`super::nsga2`]) maximises.
//!
//! Neighbours come from the archive's own K-nearest query ([`Archive::nearest`]),
//! whose ties at the K-th distance go by BC, so a score never depends on how the
//! archive's index was built (a resumed run scores as the uninterrupted one).
//!
//! Fitness is minus the final distance to the goal. It is computed from the BC,
//! not stored with it: the BC is the final torso (x, y), so an archive point's
//! fitness is `-|bc - goal|` and archive entries need no new field. On Ant-Fall,
//! whose success is judged in 3-D, this is the planar distance; the authors' code
//! measures its "LC" from the archived (x, y) alone too.

use shared::config::Competition;

use crate::novelty::{Archive, Bc, Neighbour};

/// Lehman & Stanley's fitness: minus the planar distance from `bc` to `goal`.
/// Summed as `EnvSpec::goal_distance` sums it, so a planar env's success and
/// fitness agree to the last bit.
pub fn fitness(bc: Bc, goal: [f64; 2]) -> f64 {
    let (dx, dy) = (bc[0] - goal[0], bc[1] - goal[1]);
    -(dx * dx + dy * dy).sqrt()
}

/// The configured local competition of each of `scored`. `unarchived` are the
/// current population's points not yet in the archive (see [`paper`]); the
/// authors' reading looks at the archive only.
pub fn scores(
    competition: &Competition,
    archive: &Archive,
    unarchived: &[Bc],
    scored: &[Bc],
    goal: [f64; 2],
) -> anyhow::Result<Vec<f64>> {
    match *competition {
        Competition::Paper { k } => Ok(paper(archive, unarchived, scored, goal, k)?.into_iter().map(f64::from).collect()),
        Competition::AuthorsCode { k, goal_radius } => Ok(authors_code(archive, scored, goal, k, goal_radius)),
    }
}

/// Lehman & Stanley 2011: for each of `scored`, how many of its `k` nearest
/// neighbours have strictly lower [`fitness`]. The neighbours are drawn from the
/// archive and the current population together, `archive` ∪ `unarchived`, with
/// the point itself left out: each scored point must be in that pool (a parent in
/// the archive since it was evaluated, an offspring among `unarchived` until its
/// generation joins), and one copy of it is removed from its own neighbours.
/// Copies of one BC have one fitness, so which copy goes makes no difference.
/// Fewer than `k` other points in the pool: the count is over all of them.
pub fn paper(archive: &Archive, unarchived: &[Bc], scored: &[Bc], goal: [f64; 2], k: usize) -> anyhow::Result<Vec<u32>> {
    scored
        .iter()
        .map(|&q| {
            // k + 1 from the archive: one of them may be q itself.
            let mut near = archive.nearest(q, k + 1);
            near.extend(unarchived.iter().map(|&p| Neighbour::new(q, p)));
            near.sort_by(Neighbour::nearest_first);
            // Copies of q are at distance 0, so one is among the first k + 1.
            let own = near.iter().take(k + 1).position(|n| n.bc == q).ok_or_else(|| {
                anyhow::anyhow!("scored point {q:?} is neither in the archive nor among the unarchived points")
            })?;
            near.remove(own);
            near.truncate(k);
            let own_fitness = fitness(q, goal);
            Ok(near.iter().filter(|n| fitness(n.bc, goal) < own_fitness).count() as u32)
        })
        .collect()
}

/// The authors' `ns_lc.py` (`cal_novelty_v2`): of the `k` archive points nearest
/// to each of `scored`, the share farther than `goal_radius` from the goal, over
/// `k` (its `np.sum(distance_to_goal > 0.1) / 15.0`), which the code minimises;
/// returned as `1 - share`, maximised (why that is the same search:
/// [`Competition::AuthorsCode`]). Scored, as novelty is, against the archive as it
/// stood before the generation joins it. An empty archive gives 1 (the code's 0).
pub fn authors_code(archive: &Archive, scored: &[Bc], goal: [f64; 2], k: usize, goal_radius: f64) -> Vec<f64> {
    assert!(k >= 1, "a share of k = 0 neighbours is no score");
    scored
        .iter()
        .map(|&q| {
            let far = archive.nearest(q, k).iter().filter(|n| -fitness(n.bc, goal) > goal_radius).count();
            1.0 - far as f64 / k as f64
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::novelty::Origin;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use shared::config::NoveltyConfig;

    const GOAL: [f64; 2] = [0.0, 16.0];

    fn archive_of(points: &[Bc]) -> Archive {
        let mut a = Archive::new(&NoveltyConfig { k: 15 }).unwrap();
        for (g, c) in points.chunks(50).enumerate() {
            let batch: Vec<(Bc, Origin)> = c.iter().map(|&bc| (bc, Origin::GaChild)).collect();
            a.add_all(g as u32, &batch).unwrap();
        }
        a
    }

    /// Random points: uniform over the maze, plus exact repeats and points on a
    /// lattice around the goal (equal distances, equal fitness).
    fn points(rng: &mut ChaCha8Rng, n: usize) -> Vec<Bc> {
        let mut p: Vec<Bc> = Vec::with_capacity(n);
        while p.len() < n {
            let bc = match rng.gen_range(0..4) {
                0 if !p.is_empty() => p[rng.gen_range(0..p.len())],
                1 => [GOAL[0] + rng.gen_range(-3..=3) as f64, GOAL[1] + rng.gen_range(-3..=3) as f64],
                2 => [GOAL[0] + rng.gen_range(-0.2..0.2), GOAL[1] + rng.gen_range(-0.2..0.2)],
                _ => [rng.gen_range(-4.0..20.0), rng.gen_range(-4.0..20.0)],
            };
            p.push(bc);
        }
        p
    }

    /// O(n^2) by the definition: every other position of the pool, sorted by
    /// distance (ties by BC), the first k, counted by fitness.
    fn brute_force_paper(pool: &[Bc], own: usize, k: usize) -> u32 {
        let q = pool[own];
        let mut others: Vec<Neighbour> =
            pool.iter().enumerate().filter(|&(i, _)| i != own).map(|(_, &p)| Neighbour::new(q, p)).collect();
        others.sort_by(Neighbour::nearest_first);
        let own_dist = ((q[0] - GOAL[0]).powi(2) + (q[1] - GOAL[1]).powi(2)).sqrt();
        others
            .iter()
            .take(k)
            .filter(|n| ((n.bc[0] - GOAL[0]).powi(2) + (n.bc[1] - GOAL[1]).powi(2)).sqrt() > own_dist)
            .count() as u32
    }

    /// Ties at the k-th distance go by BC, as the archive's query breaks them (the
    /// code's `argsort` breaks them arbitrarily).
    fn brute_force_authors(archived: &[Bc], q: Bc, k: usize, radius: f64) -> f64 {
        let mut d: Vec<(f64, f64, f64)> =
            archived.iter().map(|&p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2), p[0], p[1])).collect();
        d.sort_by(|a, b| a.partial_cmp(b).unwrap());
        let d: Vec<(f64, Bc)> = d.into_iter().map(|(d2, x, y)| (d2, [x, y])).collect();
        let far = d.iter().take(k).filter(|(_, p)| ((p[0] - GOAL[0]).powi(2) + (p[1] - GOAL[1]).powi(2)).sqrt() > radius).count();
        1.0 - far as f64 / k as f64
    }

    #[test]
    fn paper_lc_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(51);
        for (archived_n, unarchived_n) in [(0, 1), (0, 30), (1, 0), (10, 5), (200, 0), (200, 50), (3_000, 100)] {
            let pool = points(&mut rng, archived_n + unarchived_n);
            let (archived, unarchived) = pool.split_at(archived_n);
            let archive = archive_of(archived);
            // Score parents (archived) and offspring (unarchived) alike.
            let picks: Vec<usize> = (0..40.min(pool.len())).map(|_| rng.gen_range(0..pool.len())).collect();
            let scored: Vec<Bc> = picks.iter().map(|&i| pool[i]).collect();
            for k in [1, 5, 15, 40] {
                let got = paper(&archive, unarchived, &scored, GOAL, k).unwrap();
                let want: Vec<u32> = picks.iter().map(|&i| brute_force_paper(&pool, i, k)).collect();
                assert_eq!(got, want, "archived {archived_n}, unarchived {unarchived_n}, k {k}");
                let as_scores = scores(&Competition::Paper { k }, &archive, unarchived, &scored, GOAL).unwrap();
                assert_eq!(as_scores, want.iter().map(|&c| c as f64).collect::<Vec<_>>());
            }
        }
    }

    #[test]
    fn authors_lc_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(52);
        for n in [0, 1, 14, 15, 16, 300, 3_000] {
            let archived = points(&mut rng, n);
            let archive = archive_of(&archived);
            let scored = points(&mut rng, 40);
            for (k, radius) in [(15, 0.1), (15, 1.0), (15, 3.0), (1, 2.0), (40, 0.1)] {
                let got = authors_code(&archive, &scored, GOAL, k, radius);
                let want: Vec<f64> = scored.iter().map(|&q| brute_force_authors(&archived, q, k, radius)).collect();
                assert_eq!(got, want, "n {n}, k {k}, radius {radius}");
                let competition = Competition::AuthorsCode { k, goal_radius: radius };
                assert_eq!(scores(&competition, &archive, &[], &scored, GOAL).unwrap(), want);
            }
        }
    }

    #[test]
    fn hand_worked_neighbourhoods() {
        // Goal (0, 16). The archive: A (0, 10) fitness -6, B (0, 12) -4, C (0, 20) -4,
        // D (5, 16) -5; an offspring E (0, 14) -2, not yet archived.
        let archive = archive_of(&[[0.0, 10.0], [0.0, 12.0], [0.0, 20.0], [5.0, 16.0]]);
        let e = [0.0, 14.0];
        // E's two nearest: B (2 away), A (4; D is sqrt(29) = 5.39, C 6). Both are
        // less fit (-4, -6 < -2): 2.
        assert_eq!(paper(&archive, &[e], &[e], GOAL, 2).unwrap(), vec![2]);
        // B (a parent, archived) has A and E both 2 away; the tie goes by BC,
        // (0, 10) before (0, 14), so its one nearest is A, less fit (-6 < -4): 1.
        // E instead would have given 0. Its own archive entry is left out.
        assert_eq!(paper(&archive, &[e], &[[0.0, 12.0]], GOAL, 1).unwrap(), vec![1]);
        assert_eq!(paper(&archive, &[e], &[[0.0, 12.0]], GOAL, 2).unwrap(), vec![1]);
        // C's equal-fitness neighbour B does not count: only strictly worse ones.
        assert_eq!(paper(&archive, &[], &[[0.0, 20.0]], GOAL, 3).unwrap(), vec![2]);
        // Everyone else, k past the pool: A is the least fit, nobody below it.
        assert_eq!(paper(&archive, &[e], &[[0.0, 10.0]], GOAL, 100).unwrap(), vec![0]);
        // A point in neither the archive nor the offspring is refused.
        let err = paper(&archive, &[], &[e], GOAL, 2).unwrap_err().to_string();
        assert!(err.contains("neither in the archive"), "{err}");

        // Authors' reading, radius 4.5: within it are B (4), C (4); A (6) and D (5)
        // are beyond. E's 2 nearest archive points: B, A: one far of 2 -> 1 - 1/2.
        assert_eq!(authors_code(&archive, &[e], GOAL, 2, 4.5), vec![0.5]);
        // k past the archive: all four, two far, over k = 8 as the code's / 15.0.
        assert_eq!(authors_code(&archive, &[e], GOAL, 8, 4.5), vec![1.0 - 2.0 / 8.0]);
        // An empty archive: nothing far, 1 (the code's lc = 0).
        let empty = archive_of(&[]);
        assert_eq!(authors_code(&empty, &[e], GOAL, 15, 0.1), vec![1.0]);
        assert_eq!(paper(&empty, &[e], &[e], GOAL, 15).unwrap(), vec![0]);
    }

    #[test]
    fn fitness_is_minus_the_planar_goal_distance() {
        assert_eq!(fitness([3.0, 20.0], GOAL), -5.0);
        assert_eq!(fitness(GOAL, GOAL), 0.0);
        // The same as the env's own goal distance on a planar env.
        let spec = shared::env::EnvName::AntMaze.spec();
        assert_eq!(fitness([1.0, 2.0], spec.goal), -spec.goal_distance([1.0, 2.0, 0.5]));
    }
}
