//! Checkpoints: everything the generation loop needs to continue as if it had never
//! stopped: the common part (counters, archive, RNG position) and the search
//! method's own state (its population, meta-population, optimiser moments...),
//! flattened into one JSON object. Written every
//! `run.checkpoint_every` generations and when the run is interrupted (generation 0
//! included), durably and atomically, the one before kept as `checkpoint.prev.json`:
//! a resume whose newest checkpoint is unreadable goes on from the previous one.
//!
//! Every float is kept with shared::json_float: a run interrupted before any goal
//! distance was seen has `+inf`, which plain JSON cannot hold.

use std::path::Path;

use anyhow::Context;
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Deserializer, Serialize, Serializer};
use shared::json_float::{JsonF32, JsonF64};
use shared::policy::Policy;
pub use shared::run_dir::{checkpoint_path, LoadedCheckpoint, Progress, CHECKPOINT_FILE, PREVIOUS_CHECKPOINT_FILE, UNREADABLE_CHECKPOINT_FILE};

use crate::novelty::{ArchiveEntry, Origin};

/// An archive point as a checkpoint holds it (the same fields as [`ArchiveEntry`]).
#[derive(Serialize, Deserialize)]
struct SavedEntry {
    bc: [JsonF64; 2],
    generation: u32,
    origin: Origin,
}

/// `#[serde(with)]` for the archive: its BCs as [`JsonF64`].
mod saved_archive {
    use super::*;

    pub fn serialize<S: Serializer>(entries: &[ArchiveEntry], s: S) -> Result<S::Ok, S::Error> {
        s.collect_seq(entries.iter().map(|e| SavedEntry { bc: e.bc.map(JsonF64), generation: e.generation, origin: e.origin }))
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Vec<ArchiveEntry>, D::Error> {
        let saved = Vec::<SavedEntry>::deserialize(d)?;
        Ok(saved.into_iter().map(|e| ArchiveEntry { bc: e.bc.map(|v| v.0), generation: e.generation, origin: e.origin }).collect())
    }
}

/// A member of the population: its genes and where it came from.
#[derive(Clone, Debug, PartialEq)]
pub struct Individual {
    pub policy: Policy,
    pub origin: Origin,
    /// Unique within the run; sims echo it in their slabs.
    pub id: u64,
    /// Its parent's selection score, where `ga.lineage_weight` > 0 and it has a parent
    /// (docs/reference.md#lineage-score); None: selected by its own novelty.
    pub lineage_score: Option<f64>,
    /// RL improvements in its line of descent, back to the initial policy: a GA
    /// child has its parent's count, an improved policy its original's plus one
    /// (the `rl_descended` and `closest_rl_improvements` metrics).
    pub rl_improvements: u32,
}

impl Individual {
    /// A member with no parent line yet (an initial policy, an ES or LC member).
    pub fn new(policy: Policy, origin: Origin, id: u64) -> Individual {
        Individual { policy, origin, id, lineage_score: None, rl_improvements: 0 }
    }

    /// An RL-improved policy continues its original's line: the original's lineage
    /// score is its parent's (docs/reference.md#lineage-score), and the line has one
    /// improvement more.
    pub fn continue_line_of(&mut self, original: &Individual) {
        self.lineage_score = original.lineage_score;
        self.rl_improvements = original.rl_improvements + 1;
    }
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

/// A population member as a checkpoint holds it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SavedIndividual {
    id: u64,
    origin: Origin,
    params: Vec<JsonF32>,
    /// Absent where None: checkpoints without lineage scores stay as they were.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    lineage_score: Option<f64>,
    /// Absent where 0: the checkpoints of lines the learners never touched stay as they were.
    #[serde(default, skip_serializing_if = "is_zero")]
    rl_improvements: u32,
}

fn is_zero(count: &u32) -> bool {
    *count == 0
}

impl SavedIndividual {
    pub fn of(i: &Individual) -> SavedIndividual {
        SavedIndividual { id: i.id, origin: i.origin, params: i.policy.params().iter().map(|&p| JsonF32(p)).collect(), lineage_score: i.lineage_score, rl_improvements: i.rl_improvements }
    }

    pub fn restore(&self) -> anyhow::Result<Individual> {
        let policy = Policy::from_params(self.params.iter().map(|p| p.0).collect())?;
        Ok(Individual { policy, origin: self.origin, id: self.id, lineage_score: self.lineage_score, rl_improvements: self.rl_improvements })
    }

    pub fn all(population: &[Individual]) -> Vec<SavedIndividual> {
        population.iter().map(SavedIndividual::of).collect()
    }

    pub fn restore_all(saved: &[SavedIndividual]) -> anyhow::Result<Vec<Individual>> {
        saved.iter().map(SavedIndividual::restore).collect()
    }
}

/// The loop's state between two generations: the common part, then the method's
/// own (`S`), in one JSON object.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint<S> {
    #[serde(flatten)]
    pub progress: Progress,
    #[serde(with = "saved_archive")]
    pub archive: Vec<ArchiveEntry>,
    pub rng: RngState,
    #[serde(flatten)]
    pub method: S,
}

impl<S: Serialize> Checkpoint<S> {
    pub fn new(progress: Progress, archive: &[ArchiveEntry], rng: &ChaCha8Rng, method: S) -> Checkpoint<S> {
        Checkpoint { progress, archive: archive.to_vec(), rng: RngState::of(rng), method }
    }

    /// Writes the checkpoint durably and atomically; the one it replaces becomes the previous.
    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_vec(self).context("serialise checkpoint")?;
        shared::atomic_file::write_keeping_previous(&checkpoint_path(run_dir), &text, &run_dir.join(PREVIOUS_CHECKPOINT_FILE))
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

    /// A method's own state, as a GA population is kept.
    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct Population {
        population: Vec<SavedIndividual>,
    }

    fn progress(generation: u32, best_goal_distance: f64, wall_s: f64) -> Progress {
        Progress {
            generation,
            next_policy_id: 9,
            next_sim_job: 200,
            next_learn_job: 40,
            episodes: 200,
            env_steps: 100_000,
            best_goal_distance,
            reached: false,
            wall_s,
            metrics_lines: generation as usize,
            archive_rows: 1,
            utilisation: shared::run_dir::Utilisation { sim_busy_s: 3.0, sim_attached_s: 4.0, learner_busy_s: 1.0, learner_attached_s: 8.0 },
        }
    }

    fn load(dir: &Path) -> Checkpoint<Population> {
        LoadedCheckpoint::load(dir).unwrap().typed().unwrap()
    }

    #[test]
    fn checkpoint_round_trips_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut population: Vec<Individual> = (0..3).map(|i| Individual::new(Policy::random(&mut rng), Origin::GaChild, i)).collect();
        population[1].rl_improvements = 4;
        let archive = vec![ArchiveEntry { bc: [0.1, -2.5], generation: 0, origin: Origin::Initial }];
        let c = Checkpoint::new(progress(4, 3.5, 12.0), &archive, &rng, Population { population: SavedIndividual::all(&population) });
        c.save(dir.path()).unwrap();
        let loaded = LoadedCheckpoint::load(dir.path()).unwrap();
        assert_eq!(loaded.progress, c.progress);
        let back: Checkpoint<Population> = loaded.typed().unwrap();
        assert_eq!(back, c);
        assert_eq!(SavedIndividual::restore_all(&back.method.population).unwrap(), population);
        // The method's part sits beside the common one, as one object; a count of 0
        // is left out, so checkpoints of lines without improvements are as before.
        assert!(loaded.json.get("population").is_some() && loaded.json.get("generation").is_some());
        let counts: Vec<Option<u64>> = loaded.json["population"].as_array().unwrap().iter().map(|i| i.get("rl_improvements").and_then(|v| v.as_u64())).collect();
        assert_eq!(counts, [None, Some(4), None]);
        std::fs::write(dir.path().join(CHECKPOINT_FILE), b"{").unwrap();
        assert!(LoadedCheckpoint::load(dir.path()).unwrap_err().to_string().contains("corrupt"));
    }

    fn tiny_checkpoint(generation: u32, best_goal_distance: f64, wall_s: f64, bc: [f64; 2], population: &[Individual]) -> Checkpoint<Population> {
        let rng = ChaCha8Rng::seed_from_u64(u64::from(generation));
        let archive = vec![ArchiveEntry { bc, generation: 0, origin: Origin::Initial }];
        Checkpoint::new(progress(generation, best_goal_distance, wall_s), &archive, &rng, Population { population: SavedIndividual::all(population) })
    }

    #[test]
    fn non_finite_floats_round_trip() {
        // Generation 0 interrupted: no goal distance seen yet, so +inf (once `null`, unloadable).
        let dir = tempfile::tempdir().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut params = Policy::random(&mut rng).params().to_vec();
        params[0] = f32::NAN;
        params[1] = f32::INFINITY;
        params[2] = f32::NEG_INFINITY;
        let population = vec![Individual::new(Policy::from_params(params.clone()).unwrap(), Origin::Initial, 0)];
        let c = tiny_checkpoint(0, f64::INFINITY, f64::NAN, [f64::NEG_INFINITY, f64::NAN], &population);
        c.save(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(CHECKPOINT_FILE)).unwrap();
        assert!(!text.contains("null"), "a float reached JSON as null");
        let back = load(dir.path());
        assert_eq!(back.progress.best_goal_distance, f64::INFINITY);
        assert!(back.progress.wall_s.is_nan());
        assert_eq!(back.archive[0].bc[0], f64::NEG_INFINITY);
        assert!(back.archive[0].bc[1].is_nan());
        let back_params = SavedIndividual::restore_all(&back.method.population).unwrap()[0].policy.params().to_vec();
        assert!(back_params.iter().zip(&params).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));
        // Finite values stay plain numbers, bit for bit.
        let finite = tiny_checkpoint(1, 3.25, 0.1, [1.0 / 3.0, -7.5], &population);
        let json: serde_json::Value = serde_json::to_value(&finite).unwrap();
        assert_eq!(json["best_goal_distance"], serde_json::json!(3.25));
        assert_eq!(json["archive"][0]["bc"][0].as_f64().unwrap().to_bits(), (1.0f64 / 3.0).to_bits());
        // A name that is no float is refused, not read as something.
        let bad = serde_json::to_string(&finite).unwrap().replace("\"wall_s\":0.1", "\"wall_s\":\"lots\"");
        assert!(serde_json::from_str::<Checkpoint<Population>>(&bad).is_err());
    }

    #[test]
    fn a_truncated_newest_checkpoint_falls_back_on_the_previous() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let population = vec![Individual::new(Policy::random(&mut rng), Origin::Initial, 0)];
        tiny_checkpoint(1, 9.0, 1.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        tiny_checkpoint(2, 8.0, 2.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        let newest = dir.path().join(CHECKPOINT_FILE);
        let bytes = std::fs::read(&newest).unwrap();
        std::fs::write(&newest, &bytes[..bytes.len() / 2]).unwrap();
        assert_eq!(LoadedCheckpoint::load(dir.path()).unwrap().progress.generation, 1, "a reader takes the previous");
        assert_eq!(std::fs::read(&newest).unwrap().len(), bytes.len() / 2, "a plain reader changes nothing");
        // The owner puts the previous in place and keeps the unreadable one aside.
        assert_eq!(LoadedCheckpoint::load_to_resume(dir.path()).unwrap().progress.generation, 1);
        assert_eq!(LoadedCheckpoint::read(&newest).unwrap().progress.generation, 1);
        assert_eq!(std::fs::read(dir.path().join(UNREADABLE_CHECKPOINT_FILE)).unwrap().len(), bytes.len() / 2);
        // The next save keeps a readable previous.
        tiny_checkpoint(2, 8.0, 2.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        assert_eq!(LoadedCheckpoint::read(&dir.path().join(PREVIOUS_CHECKPOINT_FILE)).unwrap().progress.generation, 1);
        // Both unreadable: an error naming both, no guess.
        std::fs::write(&newest, b"{").unwrap();
        std::fs::write(dir.path().join(PREVIOUS_CHECKPOINT_FILE), b"").unwrap();
        let err = format!("{:#}", LoadedCheckpoint::load(dir.path()).unwrap_err());
        assert!(err.contains(CHECKPOINT_FILE) && err.contains("previous"), "{err}");
        assert!(LoadedCheckpoint::exists(dir.path()));
    }
}
