//! Checkpoints: everything the generation loop needs to continue as if it had never
//! stopped (population, archive, RNG position, counters). Written atomically
//! (temp file + rename) every `run.checkpoint_every` generations and when the run
//! is interrupted between generations.

use std::path::{Path, PathBuf};

use anyhow::Context;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};
use shared::policy::Policy;

use crate::novelty::{ArchiveEntry, Origin};

pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// A member of the population: its genes and where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Individual {
    pub policy: Policy,
    pub origin: Origin,
    /// Unique within the run; sims echo it in their slabs.
    pub id: u64,
}

/// The RNG as (seed, stream, word position): enough to rebuild it exactly.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RngState {
    pub seed: [u8; 32],
    pub stream: u64,
    /// u128 as a string: JSON numbers cannot hold it.
    pub word_pos: String,
}

impl RngState {
    pub fn of(rng: &ChaCha8Rng) -> RngState {
        RngState { seed: rng.get_seed(), stream: rng.get_stream(), word_pos: rng.get_word_pos().to_string() }
    }

    pub fn restore(&self) -> anyhow::Result<ChaCha8Rng> {
        use rand::SeedableRng;
        let mut rng = ChaCha8Rng::from_seed(self.seed);
        rng.set_stream(self.stream);
        rng.set_word_pos(self.word_pos.parse().context("bad RNG word position")?);
        Ok(rng)
    }
}

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
struct SavedIndividual {
    id: u64,
    origin: Origin,
    params: Vec<f32>,
}

/// The loop's state between two generations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The next generation to run.
    pub generation: u32,
    population: Vec<SavedIndividual>,
    pub archive: Vec<ArchiveEntry>,
    pub rng: RngState,
    pub next_policy_id: u64,
    pub next_sim_job: u64,
    pub next_learn_job: u64,
    pub episodes: u64,
    pub env_steps: u64,
    pub best_goal_distance: f64,
    pub reached: bool,
    /// Wall time of the run before this checkpoint.
    pub wall_s: f64,
    /// Lines of metrics.jsonl and rows of archive.csv that belong to the generations before `generation`.
    pub metrics_lines: usize,
    pub archive_rows: usize,
}

impl Checkpoint {
    #[allow(clippy::too_many_arguments)]
    pub fn new(
        generation: u32,
        population: &[Individual],
        archive: &[ArchiveEntry],
        rng: &ChaCha8Rng,
        next_policy_id: u64,
        next_sim_job: u64,
        next_learn_job: u64,
        episodes: u64,
        env_steps: u64,
        best_goal_distance: f64,
        reached: bool,
        wall_s: f64,
        archive_rows: usize,
    ) -> Checkpoint {
        Checkpoint {
            generation,
            population: population.iter().map(|i| SavedIndividual { id: i.id, origin: i.origin, params: i.policy.params().to_vec() }).collect(),
            archive: archive.to_vec(),
            rng: RngState::of(rng),
            next_policy_id,
            next_sim_job,
            next_learn_job,
            episodes,
            env_steps,
            best_goal_distance,
            reached,
            wall_s,
            metrics_lines: generation as usize,
            archive_rows,
        }
    }

    pub fn population(&self) -> anyhow::Result<Vec<Individual>> {
        self.population
            .iter()
            .map(|s| Ok(Individual { policy: Policy::from_params(s.params.clone())?, origin: s.origin, id: s.id }))
            .collect()
    }

    fn path(run_dir: &Path) -> PathBuf {
        run_dir.join(CHECKPOINT_FILE)
    }

    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let path = Checkpoint::path(run_dir);
        let tmp = path.with_extension("json.tmp");
        let text = serde_json::to_vec(self).context("serialise checkpoint")?;
        std::fs::write(&tmp, text).with_context(|| format!("cannot write {}", tmp.display()))?;
        std::fs::rename(&tmp, &path).with_context(|| format!("cannot move {} into place", tmp.display()))
    }

    pub fn load(run_dir: &Path) -> anyhow::Result<Checkpoint> {
        let path = Checkpoint::path(run_dir);
        let bytes = std::fs::read(&path).with_context(|| format!("cannot read {} (the run has no checkpoint to resume from)", path.display()))?;
        serde_json::from_slice(&bytes).with_context(|| format!("{} is corrupt", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    #[test]
    fn rng_resumes_where_it_stopped() {
        let mut rng = ChaCha8Rng::seed_from_u64(42);
        let _: Vec<u32> = (0..17).map(|_| rng.gen()).collect();
        let mut copy = RngState::of(&rng).restore().unwrap();
        let a: Vec<u64> = (0..10).map(|_| rng.gen()).collect();
        let b: Vec<u64> = (0..10).map(|_| copy.gen()).collect();
        assert_eq!(a, b);
    }

    #[test]
    fn floats_survive_json_bit_for_bit() {
        // serde_json's default float parser is not correctly rounded; the
        // float_roundtrip feature is what makes resumed runs exact.
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        let values: Vec<f64> = (0..10_000).map(|_| rng.gen::<f64>() * 40.0 - 20.0).collect();
        let back: Vec<f64> = serde_json::from_str(&serde_json::to_string(&values).unwrap()).unwrap();
        assert!(values.iter().zip(&back).all(|(a, b)| a.to_bits() == b.to_bits()));
    }

    #[test]
    fn checkpoint_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let population: Vec<Individual> = (0..3).map(|i| Individual { policy: Policy::random(&mut rng), origin: Origin::GaChild, id: i }).collect();
        let archive = vec![ArchiveEntry { bc: [0.1, -2.5], generation: 0, origin: Origin::Initial }];
        let c = Checkpoint::new(4, &population, &archive, &rng, 9, 200, 40, 200, 100_000, 3.5, false, 12.0, 1);
        c.save(dir.path()).unwrap();
        let back = Checkpoint::load(dir.path()).unwrap();
        assert_eq!(back, c);
        assert_eq!(back.population().unwrap(), population);
        std::fs::write(dir.path().join(CHECKPOINT_FILE), b"{").unwrap();
        assert!(Checkpoint::load(dir.path()).unwrap_err().to_string().contains("corrupt"));
    }
}
