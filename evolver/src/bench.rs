//! `evolver bench`: novelty queries and archive inserts at archive sizes a long run
//! reaches (1000 generations x 60 episodes = 60,000 BCs for NS-RL).
//!
//! The budget: one generation's 60 novelty queries must take well under
//! [`QUERY_LIMIT_MS`], so that scoring never matters next to the episodes themselves.
//! Each query result is also checked against a brute-force scan, whose time is
//! reported beside the index's (the two alternate which goes first). Times are the
//! spread (min, median, max) over the repetitions.

use std::hint::black_box;
use std::time::Instant;

use anyhow::ensure;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use shared::bench::{run_round, Spread};
use shared::config::NoveltyConfig;
use crate::novelty::{Archive, ArchiveEntry, Bc, Origin};

/// Time allowed for one generation's novelty queries.
pub const QUERY_LIMIT_MS: f64 = 10.0;

/// How the random BCs are spread.
#[derive(Clone, Copy, Debug, PartialEq, Eq, clap::ValueEnum, Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Layout {
    /// Uniform over the side x side square.
    Uniform,
    /// Tight blobs (std 0.5) around a few centres in the square, as when most
    /// policies end near the start or in a few corridor dead ends.
    Clustered,
}

/// Blob centres and spread of [`Layout::Clustered`].
const CLUSTERS: usize = 5;
const CLUSTER_STD: f64 = 0.5;

#[derive(Clone, Debug)]
pub struct BenchSettings {
    pub archive_size: usize,
    pub layout: Layout,
    /// Queries per timed batch (a generation: 50 individuals + 10 improved).
    pub queries: usize,
    /// Timed batches; their spread is reported.
    pub repetitions: usize,
    /// Generations of `queries` points inserted in the insert benchmark.
    pub insert_generations: usize,
    /// Side of the square BCs fall in (a 5x5 maze of 8-unit cells is 40 across).
    pub side: f64,
    pub seed: u64,
}

#[derive(Debug, Serialize)]
pub struct QueryBench {
    pub bench: &'static str,
    pub layout: Layout,
    pub archive_size: usize,
    pub queries: usize,
    pub repetitions: usize,
    /// Time of one batch of `queries` novelty queries, over the repetitions.
    pub ms: Spread,
    /// The budget the figure is held against (a fixed number, not a measurement).
    pub limit_ms: f64,
    /// ms / limit_ms.
    pub ratio: Spread,
    /// Time of the same batch by scanning every archive point.
    pub brute_force_ms: Spread,
    /// Archive points in the scanned tail rather than the k-d tree during the queries.
    pub unindexed: usize,
}

#[derive(Debug, Serialize)]
pub struct InsertBench {
    pub bench: &'static str,
    pub layout: Layout,
    /// Archive size before the first timed insert.
    pub archive_size: usize,
    /// Points per insert (one generation).
    pub points: usize,
    pub generations: usize,
    /// Time of one insert; the slowest is one that rebuilds the k-d tree.
    pub ms: Spread,
    /// Mean over all inserts, rebuilds included.
    pub mean_ms: f64,
    pub rebuilds: usize,
}

/// Builds an archive of `archive_size` points, inserted a generation at a time as a
/// run would, and times novelty queries against it.
pub fn queries(s: &BenchSettings) -> anyhow::Result<QueryBench> {
    ensure!(s.queries >= 1 && s.repetitions >= 1, "queries and repetitions must be at least 1");
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let sampler = Sampler::new(s.layout, s.side, &mut rng);
    let config = NoveltyConfig::default();
    let points: Vec<Bc> = (0..s.archive_size).map(|_| sampler.sample(&mut rng)).collect();
    let mut archive = Archive::new(&config)?;
    for (g, chunk) in points.chunks(s.queries).enumerate() {
        let batch: Vec<(Bc, Origin)> = chunk.iter().map(|&bc| (bc, Origin::GaChild)).collect();
        archive.add_all(g as u32, &batch)?;
    }

    let mut index_ms = Vec::with_capacity(s.repetitions);
    let mut brute_ms = Vec::with_capacity(s.repetitions);
    for repetition in 0..s.repetitions {
        let batch: Vec<Bc> = (0..s.queries).map(|_| sampler.sample(&mut rng)).collect();
        let ((fast, fast_ms), (slow, slow_ms)) = run_round(
            repetition,
            &mut (),
            |_| {
                let start = Instant::now();
                let fast = black_box(archive.novelty_batch(black_box(&batch)));
                anyhow::Ok((fast, elapsed_ms(start)))
            },
            |_| {
                let start = Instant::now();
                let slow: Vec<f64> = black_box(batch.iter().map(|&q| brute_force_novelty(&points, q, config.k)).collect());
                Ok((slow, elapsed_ms(start)))
            },
        )?;
        index_ms.push(fast_ms);
        brute_ms.push(slow_ms);
        for (f, b) in fast.iter().zip(&slow) {
            ensure!((f - b).abs() <= 1e-9 * b.max(1.0), "index gave novelty {f}, brute force {b}");
        }
    }
    let ms = Spread::of(&index_ms);
    Ok(QueryBench {
        bench: "novelty-queries",
        layout: s.layout,
        archive_size: s.archive_size,
        queries: s.queries,
        repetitions: s.repetitions,
        ms: ms.map(round),
        limit_ms: QUERY_LIMIT_MS,
        ratio: ms.map(|ms| round(ms / QUERY_LIMIT_MS)),
        brute_force_ms: Spread::of(&brute_ms).map(round),
        unindexed: archive.unindexed_len(),
    })
}

/// Times `insert_generations` inserts of one generation each into an archive that
/// starts at `archive_size` points.
pub fn inserts(s: &BenchSettings) -> anyhow::Result<InsertBench> {
    ensure!(s.queries >= 1 && s.insert_generations >= 1, "queries and generations must be at least 1");
    let mut rng = ChaCha8Rng::seed_from_u64(s.seed);
    let sampler = Sampler::new(s.layout, s.side, &mut rng);
    let entries = (0..s.archive_size)
        .map(|i| {
            let generation = (i / s.queries) as u32;
            ArchiveEntry { bc: sampler.sample(&mut rng), generation, origin: Origin::GaChild }
        })
        .collect();
    let mut archive = Archive::from_entries(&NoveltyConfig::default(), entries)?;

    let first_generation = s.archive_size.div_ceil(s.queries) as u32;
    let mut times = Vec::with_capacity(s.insert_generations);
    let mut rebuilds = 0;
    for g in 0..s.insert_generations {
        let batch: Vec<(Bc, Origin)> = (0..s.queries).map(|_| (sampler.sample(&mut rng), Origin::GaChild)).collect();
        let tail_before = archive.unindexed_len();
        let start = Instant::now();
        archive.add_all(first_generation + g as u32, black_box(&batch))?;
        times.push(elapsed_ms(start));
        rebuilds += (archive.unindexed_len() < tail_before) as usize;
    }
    let mean_ms = times.iter().sum::<f64>() / times.len() as f64;
    Ok(InsertBench {
        bench: "archive-insert",
        layout: s.layout,
        archive_size: s.archive_size,
        points: s.queries,
        generations: s.insert_generations,
        ms: Spread::of(&times).map(round),
        mean_ms: round(mean_ms),
        rebuilds,
    })
}

struct Sampler {
    layout: Layout,
    side: f64,
    centres: Vec<Bc>,
    blob: Normal<f64>,
}

impl Sampler {
    fn new(layout: Layout, side: f64, rng: &mut ChaCha8Rng) -> Sampler {
        let centres = (0..CLUSTERS).map(|_| [rng.gen_range(0.0..side), rng.gen_range(0.0..side)]).collect();
        Sampler { layout, side, centres, blob: Normal::new(0.0, CLUSTER_STD).expect("valid std") }
    }

    fn sample(&self, rng: &mut ChaCha8Rng) -> Bc {
        match self.layout {
            Layout::Uniform => [rng.gen_range(0.0..self.side), rng.gen_range(0.0..self.side)],
            Layout::Clustered => {
                let c = self.centres[rng.gen_range(0..self.centres.len())];
                [c[0] + self.blob.sample(rng), c[1] + self.blob.sample(rng)]
            }
        }
    }
}

/// The authors' formula, with a partial sort: every distance, mean of the K smallest.
fn brute_force_novelty(points: &[Bc], q: Bc, k: usize) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let mut d: Vec<f64> = points.iter().map(|p| ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2)).sqrt()).collect();
    let n = k.min(d.len());
    d.select_nth_unstable_by(n - 1, f64::total_cmp);
    d[..n].iter().sum::<f64>() / n as f64
}

/// Reported times to 0.1 us: finer digits are timer noise and only clutter the line.
fn round(x: f64) -> f64 {
    (x * 1e4).round() / 1e4
}

fn elapsed_ms(start: Instant) -> f64 {
    start.elapsed().as_secs_f64() * 1e3
}

#[cfg(test)]
mod tests {
    use super::*;

    fn settings(layout: Layout) -> BenchSettings {
        BenchSettings {
            archive_size: 5_000,
            layout,
            queries: 60,
            repetitions: 3,
            insert_generations: 100,
            side: 40.0,
            seed: 1,
        }
    }

    #[test]
    fn benches_run_and_report_consistent_numbers() {
        for layout in [Layout::Uniform, Layout::Clustered] {
            let q = queries(&settings(layout)).unwrap();
            assert_eq!((q.archive_size, q.queries, q.limit_ms), (5_000, 60, QUERY_LIMIT_MS));
            assert!(q.ms.median > 0.0 && q.brute_force_ms.median > 0.0, "{q:?}");
            // What was timed is the index a run queries: most points in the k-d tree,
            // a short tail scanned (every answer was checked against brute force).
            assert!(q.unindexed < q.archive_size / 4, "{q:?}");
            let i = inserts(&settings(layout)).unwrap();
            // 100 x 60 points onto 5,000 indexed ones must cross the rebuild threshold.
            assert!(i.rebuilds >= 1 && i.ms.max >= i.ms.median, "{i:?}");
        }
    }
}
