//! The novelty archive (docs/reference.md#novelty).
//!
//! A behaviour characteristic (BC) is the torso's final (x, y) after the 500-step
//! episode, kept as `[f64; 2]`: MuJoCo computes positions in f64, and distance sums
//! over long runs lose nothing this way (an f32 observation converts exactly).
//!
//! novelty(bc) = mean Euclidean distance to the K nearest archive BCs; with fewer
//! than K points in the archive, the mean over all of them; with none, 0.
//!
//! Order of operations, as in the authors' code: a generation is scored against the
//! archive as it stood before that generation ([`Archive::novelty_batch`]), and only
//! then are its BCs added ([`Archive::add_all`]). A query therefore never counts itself,
//! which is why generation 0 has novelty 0 everywhere. A query does not skip archive
//! points equal to it either: an elite whose re-evaluation repeats an earlier BC finds
//! that earlier entry at distance 0, as the code's plain distance sort does. NS-RL's
//! improved policies are scored and added one at a time (`search::ns_rl::score_improved`:
//! the generation's population first, then [`Archive::novelty`] and
//! [`Archive::add`]), each seeing the ones before it, again as in the code.
//!
//! Index: a static k-d tree over most of the archive plus an unindexed tail of the
//! newest points, scanned directly. The tree is rebuilt when the tail outgrows a
//! fraction of it, so inserting a generation is cheap and rebuilds are amortised.
//!
//! [`Archive::nearest`] gives the K nearest points themselves (NS-LC's local
//! competition reads their BCs); novelty is the mean of their distances.

use std::cmp::Ordering;

use shared::config::{NoveltyConfig, NoveltyDistance};

pub use shared::run_dir::{ArchiveEntry, Bc, Origin};

/// Points per k-d tree leaf: small enough to prune well, large enough that the
/// tree's node overhead stays below the distance computations.
const LEAF_SIZE: usize = 16;
/// The tail is rebuilt into the tree once it holds more than this many points, or
/// more than 1 / TAIL_FRACTION of the indexed ones, whichever is larger. Scanning a
/// tail that size costs a small share of a tree query; rebuilding that rarely makes
/// an insert amortised O(log n).
const MIN_TAIL: usize = 512;
const TAIL_FRACTION: usize = 16;

/// Every BC ever added, in join order, with a spatial index for K-nearest queries.
#[derive(Clone, Debug)]
pub struct Archive {
    k: usize,
    entries: Vec<ArchiveEntry>,
    /// Indexes entries[..tree.len()]; entries after that are the tail.
    tree: KdTree,
}

impl Archive {
    pub fn new(config: &NoveltyConfig) -> anyhow::Result<Archive> {
        config.validate()?;
        Ok(Archive { k: config.k, entries: Vec::new(), tree: KdTree::build(Vec::new()) })
    }

    /// An archive holding `entries` in the given order (e.g. read back from a run log).
    pub fn from_entries(config: &NoveltyConfig, entries: Vec<ArchiveEntry>) -> anyhow::Result<Archive> {
        let mut archive = Archive::new(config)?;
        for e in &entries {
            check_bc(e.bc)?;
        }
        archive.entries = entries;
        archive.rebuild();
        Ok(archive)
    }

    pub fn k(&self) -> usize {
        self.k
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// All points in join order.
    pub fn entries(&self) -> &[ArchiveEntry] {
        &self.entries
    }

    /// Points not yet in the k-d tree (scanned directly by each query); for benchmarks.
    pub fn unindexed_len(&self) -> usize {
        self.entries.len() - self.tree.len()
    }

    /// Mean distance from `bc` to its K nearest archive points (all of them when the
    /// archive has fewer than K; 0 when it is empty). NaN for a non-finite `bc`.
    pub fn novelty(&self, bc: Bc) -> f64 {
        self.novelty_with(bc, NoveltyDistance::Euclidean)
    }

    /// [`Archive::novelty`] with the mean taken over `distance`: the K nearest are the
    /// same points either way (squaring keeps the order); NS-ES's `authors-code`
    /// averages their squared distances (docs/reference.md#baselines).
    pub fn novelty_with(&self, bc: Bc, distance: NoveltyDistance) -> f64 {
        if self.entries.is_empty() {
            return 0.0;
        }
        let nearest = self.nearest(bc, self.k);
        match distance {
            NoveltyDistance::Euclidean => mean_distance(&nearest),
            NoveltyDistance::Squared => mean_squared_distance(&nearest),
        }
    }

    /// The `k` archive points nearest to `bc` in [`Neighbour::nearest_first`] order
    /// (all of them when the archive has fewer; none for a non-finite `bc`). Which
    /// points they are depends only on the archive's contents, never on how the index
    /// was built: ties at the k-th distance go by BC.
    pub fn nearest(&self, bc: Bc, k: usize) -> Vec<Neighbour> {
        if k == 0 {
            return Vec::new();
        }
        let mut nearest = Nearest::new(k);
        self.tree.search(bc, &mut nearest);
        for e in &self.entries[self.tree.len()..] {
            nearest.offer(Neighbour::new(bc, e.bc));
        }
        nearest.found
    }

    /// Novelty of each BC against the archive as it is now (none of `bcs` counts).
    pub fn novelty_batch(&self, bcs: &[Bc]) -> Vec<f64> {
        bcs.iter().map(|&bc| self.novelty(bc)).collect()
    }

    pub fn add(&mut self, bc: Bc, generation: u32, origin: Origin) -> anyhow::Result<()> {
        self.add_all(generation, &[(bc, origin)])
    }

    /// Appends a generation's points in the order given. Nothing is added unless every
    /// BC is finite: a NaN position (a simulation that blew up) would poison every
    /// later distance.
    pub fn add_all(&mut self, generation: u32, points: &[(Bc, Origin)]) -> anyhow::Result<()> {
        for &(bc, _) in points {
            check_bc(bc)?;
        }
        self.entries.extend(points.iter().map(|&(bc, origin)| ArchiveEntry { bc, generation, origin }));
        let indexed = self.tree.len();
        if self.entries.len() - indexed > MIN_TAIL.max(indexed / TAIL_FRACTION) {
            self.rebuild();
        }
        Ok(())
    }

    fn rebuild(&mut self) {
        self.tree = KdTree::build(self.entries.iter().map(|e| e.bc).collect());
    }
}

fn check_bc(bc: Bc) -> anyhow::Result<()> {
    anyhow::ensure!(bc.iter().all(|v| v.is_finite()), "behaviour characteristic must be finite, got {bc:?}");
    Ok(())
}

fn dist2(a: Bc, b: Bc) -> f64 {
    let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
    dx * dx + dy * dy
}

/// A point near a query: its BC and its squared distance to the query.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Neighbour {
    pub dist2: f64,
    pub bc: Bc,
}

impl Neighbour {
    pub fn new(query: Bc, bc: Bc) -> Neighbour {
        Neighbour { dist2: dist2(query, bc), bc }
    }

    /// Nearest first; equal distances by BC (x, then y). A total order on distinct
    /// points, so the K nearest are one set whatever order they were met in; points
    /// that tie on both are the same position, interchangeable to every caller.
    pub fn nearest_first(&self, other: &Neighbour) -> Ordering {
        self.dist2
            .total_cmp(&other.dist2)
            .then(self.bc[0].total_cmp(&other.bc[0]))
            .then(self.bc[1].total_cmp(&other.bc[1]))
    }
}

/// Mean Euclidean distance of `neighbours` (NaN for none). Taken in the order given:
/// in [`Neighbour::nearest_first`] order the sum's rounding does not depend on the
/// order the index visited them, so a resumed run, whose index is built differently,
/// scores exactly as the uninterrupted one.
pub fn mean_distance(neighbours: &[Neighbour]) -> f64 {
    neighbours.iter().map(|n| n.dist2.sqrt()).sum::<f64>() / neighbours.len() as f64
}

/// As [`mean_distance`], of the squared distances (NS-ES's `authors-code`).
pub fn mean_squared_distance(neighbours: &[Neighbour]) -> f64 {
    neighbours.iter().map(|n| n.dist2).sum::<f64>() / neighbours.len() as f64
}

/// The K nearest points seen so far, in [`Neighbour::nearest_first`] order.
struct Nearest {
    k: usize,
    found: Vec<Neighbour>,
}

impl Nearest {
    fn new(k: usize) -> Nearest {
        Nearest { k, found: Vec::with_capacity(k + 1) }
    }

    /// Squared distance beyond which no candidate can enter (one at exactly this
    /// distance still can, on the BC tie-break).
    fn bound(&self) -> f64 {
        match self.k.checked_sub(1).and_then(|last| self.found.get(last)) {
            Some(kth) => kth.dist2,
            None => f64::INFINITY,
        }
    }

    fn offer(&mut self, candidate: Neighbour) {
        // A point at an infinite or NaN distance (a non-finite query) is no neighbour.
        if !candidate.dist2.is_finite() || candidate.dist2 > self.bound() {
            return;
        }
        // K is small (15): a sorted insert beats a heap here.
        let at = self.found.partition_point(|x| x.nearest_first(&candidate) != Ordering::Greater);
        if at < self.k {
            self.found.insert(at, candidate);
            self.found.truncate(self.k);
        }
    }
}

/// A k-d tree over a fixed point set, nodes in preorder (a split's left child is the
/// next node). Splits are by count at the median of the wider axis, so even many
/// identical points split into balanced halves.
#[derive(Clone, Debug)]
struct KdTree {
    points: Vec<Bc>,
    nodes: Vec<Node>,
}

#[derive(Clone, Copy, Debug)]
enum Node {
    Leaf { start: usize, end: usize },
    /// Points on the left have `p[axis] <= value`, on the right `p[axis] >= value`.
    Split { axis: usize, value: f64, right: usize },
}

impl KdTree {
    fn build(mut points: Vec<Bc>) -> KdTree {
        let mut nodes = Vec::with_capacity(2 * points.len() / LEAF_SIZE + 1);
        build_node(&mut points, 0, &mut nodes);
        KdTree { points, nodes }
    }

    fn len(&self) -> usize {
        self.points.len()
    }

    fn search(&self, q: Bc, nearest: &mut Nearest) {
        self.visit(0, q, nearest);
    }

    fn visit(&self, id: usize, q: Bc, nearest: &mut Nearest) {
        match self.nodes[id] {
            Node::Leaf { start, end } => {
                for &p in &self.points[start..end] {
                    nearest.offer(Neighbour::new(q, p));
                }
            }
            Node::Split { axis, value, right } => {
                let diff = q[axis] - value;
                let (near, far) = if diff < 0.0 { (id + 1, right) } else { (right, id + 1) };
                self.visit(near, q, nearest);
                // Every point beyond the split plane is at least |diff| away; one at
                // exactly the bound may still win its tie.
                if diff * diff <= nearest.bound() {
                    self.visit(far, q, nearest);
                }
            }
        }
    }
}

fn build_node(points: &mut [Bc], offset: usize, nodes: &mut Vec<Node>) {
    let id = nodes.len();
    if points.len() <= LEAF_SIZE {
        nodes.push(Node::Leaf { start: offset, end: offset + points.len() });
        return;
    }
    let axis = widest_axis(points);
    let mid = points.len() / 2;
    points.select_nth_unstable_by(mid, |a, b| a[axis].total_cmp(&b[axis]));
    let value = points[mid][axis];
    nodes.push(Node::Split { axis, value, right: 0 });
    let (left, right) = points.split_at_mut(mid);
    build_node(left, offset, nodes);
    let right_id = nodes.len();
    build_node(right, offset + mid, nodes);
    nodes[id] = Node::Split { axis, value, right: right_id };
}

fn widest_axis(points: &[Bc]) -> usize {
    let mut lo = [f64::INFINITY; 2];
    let mut hi = [f64::NEG_INFINITY; 2];
    for p in points {
        for a in 0..2 {
            lo[a] = lo[a].min(p[a]);
            hi[a] = hi[a].max(p[a]);
        }
    }
    if hi[0] - lo[0] >= hi[1] - lo[1] {
        0
    } else {
        1
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;
    use rand_distr::{Distribution, Normal};

    fn archive(k: usize) -> Archive {
        Archive::new(&NoveltyConfig { k }).unwrap()
    }

    /// The authors' formula: sort all distances, mean of the first K.
    fn brute_force(points: &[Bc], q: Bc, k: usize) -> f64 {
        if points.is_empty() {
            return 0.0;
        }
        let mut d: Vec<f64> = points.iter().map(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()).collect();
        d.sort_by(f64::total_cmp);
        let n = k.min(d.len());
        d[..n].iter().sum::<f64>() / n as f64
    }

    fn uniform(rng: &mut ChaCha8Rng, n: usize) -> Vec<Bc> {
        (0..n).map(|_| [rng.gen_range(-8.0..32.0), rng.gen_range(-8.0..32.0)]).collect()
    }

    /// A few tight Gaussian blobs: most points very close together, as when most
    /// policies barely leave the start.
    fn clustered(rng: &mut ChaCha8Rng, n: usize) -> Vec<Bc> {
        let centres = uniform(rng, 4);
        let noise = Normal::new(0.0, 0.05).unwrap();
        (0..n)
            .map(|_| {
                let c = centres[rng.gen_range(0..centres.len())];
                [c[0] + noise.sample(rng), c[1] + noise.sample(rng)]
            })
            .collect()
    }

    /// Points drawn from a handful of exact values: many exact duplicates and ties.
    fn duplicates(rng: &mut ChaCha8Rng, n: usize) -> Vec<Bc> {
        let values = [[0.0, 0.0], [1.0, 0.0], [0.0, 1.0], [3.0, 4.0], [-2.5, 7.0]];
        (0..n).map(|_| values[rng.gen_range(0..values.len())]).collect()
    }

    /// An integer lattice: equal distances everywhere.
    fn lattice(n: usize) -> Vec<Bc> {
        let side = (n as f64).sqrt().ceil() as usize;
        (0..n).map(|i| [(i % side) as f64, (i / side) as f64]).collect()
    }

    fn check_against_brute_force(points: &[Bc], queries: &[Bc], k: usize, chunk: usize) {
        let mut a = archive(k);
        for (g, c) in points.chunks(chunk.max(1)).enumerate() {
            let batch: Vec<(Bc, Origin)> = c.iter().map(|&bc| (bc, Origin::GaChild)).collect();
            a.add_all(g as u32, &batch).unwrap();
        }
        assert_eq!(a.len(), points.len());
        for (&q, got) in queries.iter().zip(a.novelty_batch(queries)) {
            let want = brute_force(points, q, k);
            assert!((got - want).abs() <= 1e-9 * want.max(1.0), "n={} k={k} q={q:?}: {got} vs {want}", points.len());
        }
    }

    #[test]
    fn novelty_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(11);
        for n in [0, 1, 2, 7, 14, 15, 16, 17, 100, 600, 3_000, 20_000] {
            for layout in 0..4 {
                let points = match layout {
                    0 => uniform(&mut rng, n),
                    1 => clustered(&mut rng, n),
                    2 => duplicates(&mut rng, n),
                    _ => lattice(n),
                };
                // Random queries, queries far outside, and queries exactly on archive points.
                let mut queries = uniform(&mut rng, 20);
                queries.extend(clustered(&mut rng, 10));
                queries.push([1e4, -1e4]);
                queries.extend(points.iter().take(10).copied());
                // Chunks of 60 (a generation), 1 (NS-RL's one-at-a-time adds) and everything at once.
                for chunk in [60, 1, n] {
                    check_against_brute_force(&points, &queries, 15, chunk);
                }
            }
        }
    }

    /// The K nearest by sorting every point in [`Neighbour::nearest_first`] order.
    fn brute_force_nearest(points: &[Bc], q: Bc, k: usize) -> Vec<Neighbour> {
        let mut all: Vec<Neighbour> = points.iter().map(|&p| Neighbour::new(q, p)).collect();
        all.sort_by(Neighbour::nearest_first);
        all.truncate(k);
        all
    }

    #[test]
    fn nearest_points_match_brute_force_whatever_the_index() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        for n in [0, 1, 14, 15, 16, 600, 5_000] {
            // Duplicates and the lattice tie at the k-th distance all the time: the
            // tie-break must pick the same points as the sort, tree or tail.
            for points in [uniform(&mut rng, n), duplicates(&mut rng, n), lattice(n)] {
                let mut queries = uniform(&mut rng, 10);
                queries.extend(points.iter().take(10).copied());
                queries.extend([[0.5, 0.5], [1.0, 1.0], [2.0, 2.0]]);
                let whole = Archive::from_entries(
                    &NoveltyConfig { k: 15 },
                    points.iter().map(|&bc| ArchiveEntry { bc, generation: 0, origin: Origin::Initial }).collect(),
                )
                .unwrap();
                let mut grown = archive(15);
                for c in points.chunks(60) {
                    let batch: Vec<(Bc, Origin)> = c.iter().map(|&bc| (bc, Origin::GaChild)).collect();
                    grown.add_all(1, &batch).unwrap();
                }
                for &q in &queries {
                    for k in [1, 15, 16, 40] {
                        let want = brute_force_nearest(&points, q, k);
                        assert_eq!(whole.nearest(q, k), want, "n={n} k={k} q={q:?}");
                        assert_eq!(grown.nearest(q, k), want, "n={n} k={k} q={q:?}");
                    }
                }
            }
        }
    }

    #[test]
    fn nearest_of_nothing() {
        let mut a = archive(15);
        assert!(a.nearest([0.0, 0.0], 15).is_empty());
        a.add([3.0, 4.0], 0, Origin::Initial).unwrap();
        assert_eq!(a.nearest([0.0, 0.0], 15), vec![Neighbour { dist2: 25.0, bc: [3.0, 4.0] }]);
        assert!(a.nearest([0.0, 0.0], 0).is_empty());
        assert!(a.nearest([f64::NAN, 0.0], 15).is_empty());
        assert!(a.novelty([f64::INFINITY, 0.0]).is_nan());
    }

    /// The authors' ns_es.py: sort all squared distances, mean of the first K.
    fn brute_force_squared(points: &[Bc], q: Bc, k: usize) -> f64 {
        if points.is_empty() {
            return 0.0;
        }
        let mut d: Vec<f64> = points.iter().map(|p| (p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).collect();
        d.sort_by(f64::total_cmp);
        let n = k.min(d.len());
        d[..n].iter().sum::<f64>() / n as f64
    }

    #[test]
    fn squared_novelty_matches_brute_force() {
        let mut rng = ChaCha8Rng::seed_from_u64(14);
        for n in [0, 1, 14, 15, 16, 600, 3_000] {
            for layout in 0..3 {
                let points = match layout {
                    0 => uniform(&mut rng, n),
                    1 => clustered(&mut rng, n),
                    _ => duplicates(&mut rng, n),
                };
                let mut a = archive(15);
                for (g, c) in points.chunks(100).enumerate() {
                    a.add_all(g as u32, &c.iter().map(|&bc| (bc, Origin::EsPerturbation)).collect::<Vec<_>>()).unwrap();
                }
                let mut queries = uniform(&mut rng, 20);
                queries.extend(points.iter().take(5).copied());
                for q in queries {
                    let (got, want) = (a.novelty_with(q, NoveltyDistance::Squared), brute_force_squared(&points, q, 15));
                    assert!((got - want).abs() <= 1e-9 * want.max(1.0), "n={n} q={q:?}: {got} vs {want}");
                    assert_eq!(a.novelty_with(q, NoveltyDistance::Euclidean), a.novelty(q));
                }
            }
        }
        // By hand: points at distance 3 and 4 with K = 2: (9 + 16) / 2, not (3 + 4) / 2.
        let mut a = archive(2);
        a.add_all(0, &[([3.0, 0.0], Origin::Initial), ([0.0, 4.0], Origin::Initial), ([10.0, 10.0], Origin::Initial)]).unwrap();
        assert_eq!(a.novelty_with([0.0, 0.0], NoveltyDistance::Squared), 12.5);
        assert_eq!(a.novelty([0.0, 0.0]), 3.5);
    }

    #[test]
    fn other_k_and_small_archives() {
        let mut rng = ChaCha8Rng::seed_from_u64(12);
        for k in [1, 2, 5, 40] {
            for n in [1, k - 1, k, k + 1, 1_000] {
                let points = uniform(&mut rng, n);
                check_against_brute_force(&points, &uniform(&mut rng, 30), k, 60);
            }
        }
    }

    #[test]
    fn empty_archive_and_self_counting() {
        let mut a = archive(15);
        assert_eq!(a.novelty([3.0, 4.0]), 0.0);
        // Scored before it is added, a point does not count itself...
        a.add([0.0, 0.0], 0, Origin::Initial).unwrap();
        assert_eq!(a.novelty([3.0, 4.0]), 5.0);
        // ...but once added it does: a repeat of an archived BC sees distance 0.
        a.add([3.0, 4.0], 0, Origin::Initial).unwrap();
        assert_eq!(a.novelty([3.0, 4.0]), 2.5);
        // Fewer than K points: the mean over all of them.
        assert_eq!(a.novelty([0.0, 4.0]), (4.0 + 3.0) / 2.0);
    }

    #[test]
    fn join_order_and_metadata_survive_rebuilds() {
        let mut rng = ChaCha8Rng::seed_from_u64(13);
        let origins = [Origin::Initial, Origin::GaChild, Origin::Elite, Origin::RlImproved];
        let mut a = archive(15);
        let mut want = Vec::new();
        for g in 0..300u32 {
            let batch: Vec<(Bc, Origin)> =
                uniform(&mut rng, 60).into_iter().map(|bc| (bc, origins[rng.gen_range(0..origins.len())])).collect();
            a.add_all(g, &batch).unwrap();
            want.extend(batch.iter().map(|&(bc, origin)| ArchiveEntry { bc, generation: g, origin }));
            if g % 10 == 0 {
                let bc = uniform(&mut rng, 1)[0];
                a.add(bc, g, Origin::RlImproved).unwrap();
                want.push(ArchiveEntry { bc, generation: g, origin: Origin::RlImproved });
            }
        }
        // 18,030 points: the tree has been rebuilt many times by now.
        assert!(a.unindexed_len() < a.len() / 4, "{} of {} unindexed", a.unindexed_len(), a.len());
        assert_eq!(a.entries(), &want[..]);

        let copy = Archive::from_entries(&NoveltyConfig { k: 15 }, want.clone()).unwrap();
        assert_eq!(copy.entries(), &want[..]);
        assert_eq!(copy.unindexed_len(), 0);
        let q = uniform(&mut rng, 50);
        assert_eq!(copy.novelty_batch(&q), a.novelty_batch(&q));
    }

    #[test]
    fn non_finite_bcs_are_rejected_whole() {
        let mut a = archive(15);
        let err = a.add_all(0, &[([1.0, 1.0], Origin::Initial), ([f64::NAN, 0.0], Origin::Initial)]).unwrap_err();
        assert!(err.to_string().contains("finite"), "{err}");
        assert!(a.is_empty());
        assert!(a.add([f64::INFINITY, 0.0], 0, Origin::Initial).is_err());
        let entry = ArchiveEntry { bc: [0.0, f64::NAN], generation: 0, origin: Origin::Initial };
        assert!(Archive::from_entries(&NoveltyConfig { k: 15 }, vec![entry]).is_err());
        assert!(Archive::new(&NoveltyConfig { k: 0 }).is_err());
    }

    #[test]
    fn entries_serialise_with_readable_origins() {
        let e = ArchiveEntry { bc: [1.5, -2.0], generation: 7, origin: Origin::RlImproved };
        let text = serde_json::to_string(&e).unwrap();
        assert_eq!(text, r#"{"bc":[1.5,-2.0],"generation":7,"origin":"rl-improved"}"#);
        assert_eq!(serde_json::from_str::<ArchiveEntry>(&text).unwrap(), e);
    }
}
