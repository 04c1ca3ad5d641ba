//! Checkpoints: everything the generation loop needs to continue as if it had never
//! stopped (population, archive, RNG position, counters). Written every
//! `run.checkpoint_every` generations and when the run is interrupted (generation 0
//! included), durably and atomically, the one before kept as `checkpoint.prev.json`:
//! a resume whose newest checkpoint is unreadable goes on from the previous one.
//!
//! JSON has no infinities or NaN (serde_json writes them as `null`, which then does
//! not load: a run interrupted before any goal distance was seen had `+inf`), so every
//! float of a checkpoint is written as a number when finite and as "inf", "-inf" or
//! "nan" when not.

use std::fmt;
use std::path::{Path, PathBuf};

use anyhow::Context;
use rand_chacha::ChaCha8Rng;
use serde::{de, Deserialize, Deserializer, Serialize, Serializer};
use shared::cli::OrBadInput;
use shared::policy::Policy;

use crate::novelty::{ArchiveEntry, Origin};

pub const CHECKPOINT_FILE: &str = "checkpoint.json";
/// The checkpoint before the newest, for a resume whose newest is unreadable.
pub const PREVIOUS_CHECKPOINT_FILE: &str = "checkpoint.prev.json";
/// Where an unreadable newest checkpoint is moved when a resume falls back on the
/// previous one: kept for a look, out of the way of the next save.
pub const UNREADABLE_CHECKPOINT_FILE: &str = "checkpoint.unreadable.json";

/// Names of the non-finite floats in a checkpoint.
const INFINITY: &str = "inf";
const NEG_INFINITY: &str = "-inf";
const NAN: &str = "nan";

/// A float that survives JSON whatever its value: finite ones as numbers (bit for
/// bit, with serde_json's float_roundtrip), the others by name.
macro_rules! json_float {
    ($name:ident, $float:ty, $serialize:ident) => {
        #[derive(Clone, Copy, Debug)]
        struct $name($float);

        impl PartialEq for $name {
            /// Bit equality, so NaN equals itself and a round trip can be checked exactly.
            fn eq(&self, other: &Self) -> bool {
                self.0.to_bits() == other.0.to_bits() || (self.0.is_nan() && other.0.is_nan())
            }
        }

        impl Serialize for $name {
            fn serialize<S: Serializer>(&self, s: S) -> Result<S::Ok, S::Error> {
                match self.0 {
                    v if v.is_finite() => s.$serialize(v),
                    v if v.is_nan() => s.serialize_str(NAN),
                    v if v > 0.0 => s.serialize_str(INFINITY),
                    _ => s.serialize_str(NEG_INFINITY),
                }
            }
        }

        impl<'de> Deserialize<'de> for $name {
            fn deserialize<D: Deserializer<'de>>(d: D) -> Result<Self, D::Error> {
                d.deserialize_any(FloatVisitor).map(|v| $name(v as $float))
            }
        }
    };
}

json_float!(JsonF64, f64, serialize_f64);
json_float!(JsonF32, f32, serialize_f32);

struct FloatVisitor;

impl de::Visitor<'_> for FloatVisitor {
    type Value = f64;

    fn expecting(&self, f: &mut fmt::Formatter) -> fmt::Result {
        write!(f, "a number or one of \"{INFINITY}\", \"{NEG_INFINITY}\", \"{NAN}\"")
    }

    fn visit_f64<E: de::Error>(self, v: f64) -> Result<f64, E> {
        Ok(v)
    }

    fn visit_u64<E: de::Error>(self, v: u64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_i64<E: de::Error>(self, v: i64) -> Result<f64, E> {
        Ok(v as f64)
    }

    fn visit_str<E: de::Error>(self, v: &str) -> Result<f64, E> {
        match v {
            INFINITY => Ok(f64::INFINITY),
            NEG_INFINITY => Ok(f64::NEG_INFINITY),
            NAN => Ok(f64::NAN),
            _ => Err(E::invalid_value(de::Unexpected::Str(v), &self)),
        }
    }
}

/// `#[serde(with)]` for an f64 field.
mod any_f64 {
    use super::*;

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        JsonF64(*v).serialize(s)
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        JsonF64::deserialize(d).map(|v| v.0)
    }
}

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
    params: Vec<JsonF32>,
}

/// The loop's state between two generations.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Checkpoint {
    /// The next generation to run.
    pub generation: u32,
    population: Vec<SavedIndividual>,
    #[serde(with = "saved_archive")]
    pub archive: Vec<ArchiveEntry>,
    pub rng: RngState,
    pub next_policy_id: u64,
    pub next_sim_job: u64,
    pub next_learn_job: u64,
    pub episodes: u64,
    pub env_steps: u64,
    /// `+inf` until a goal distance is seen.
    #[serde(with = "any_f64")]
    pub best_goal_distance: f64,
    pub reached: bool,
    /// Wall time of the run before this checkpoint.
    #[serde(with = "any_f64")]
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
            population: population.iter().map(|i| SavedIndividual { id: i.id, origin: i.origin, params: i.policy.params().iter().map(|&p| JsonF32(p)).collect() }).collect(),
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
            .map(|s| Ok(Individual { policy: Policy::from_params(s.params.iter().map(|p| p.0).collect())?, origin: s.origin, id: s.id }))
            .collect()
    }

    fn path(run_dir: &Path) -> PathBuf {
        run_dir.join(CHECKPOINT_FILE)
    }

    /// Whether the run has checkpointed: it has run and can only be resumed.
    pub fn exists(run_dir: &Path) -> bool {
        Checkpoint::path(run_dir).exists() || run_dir.join(PREVIOUS_CHECKPOINT_FILE).exists()
    }

    /// Writes the checkpoint durably and atomically; the one it replaces becomes the previous.
    pub fn save(&self, run_dir: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_vec(self).context("serialise checkpoint")?;
        shared::atomic_file::write_keeping_previous(&Checkpoint::path(run_dir), &text, &run_dir.join(PREVIOUS_CHECKPOINT_FILE))
    }

    fn read(path: &Path) -> anyhow::Result<Checkpoint> {
        let bytes = std::fs::read(path).with_context(|| format!("cannot read {} (the run has no checkpoint to resume from)", path.display()))?;
        serde_json::from_slice(&bytes).with_context(|| format!("{} is corrupt", path.display()))
    }

    /// The newest checkpoint or, when it is unreadable, the previous one (with a
    /// one-line warning); whether the previous one it is.
    fn load_either(run_dir: &Path) -> anyhow::Result<(Checkpoint, bool)> {
        let newest = match Checkpoint::read(&Checkpoint::path(run_dir)) {
            Ok(c) => return Ok((c, false)),
            Err(e) => e,
        };
        let previous_path = run_dir.join(PREVIOUS_CHECKPOINT_FILE);
        // Neither readable: the run directory given cannot be resumed (bad input).
        if !previous_path.exists() {
            return Err(newest).or_bad_input();
        }
        let previous = Checkpoint::read(&previous_path).with_context(|| format!("{newest:#}; and the previous checkpoint is unreadable too")).or_bad_input()?;
        eprintln!("warning: {newest:#}; going on from {} (generation {})", previous_path.display(), previous.generation);
        Ok((previous, true))
    }

    /// The checkpoint a resume goes on from: the newest, else the previous one.
    pub fn load(run_dir: &Path) -> anyhow::Result<Checkpoint> {
        Checkpoint::load_either(run_dir).map(|(c, _)| c)
    }

    /// [`Checkpoint::load`] for the run's owner (the evolver, holding the run's lock):
    /// when it falls back on the previous checkpoint, the unreadable newest is moved
    /// aside and the previous one put in its place, so the next save keeps a good
    /// previous and every reader of the run directory sees the checkpoint the run
    /// goes on from.
    pub fn load_to_resume(run_dir: &Path) -> anyhow::Result<Checkpoint> {
        let (checkpoint, fell_back) = Checkpoint::load_either(run_dir)?;
        if fell_back {
            let newest = Checkpoint::path(run_dir);
            if newest.exists() {
                let aside = run_dir.join(UNREADABLE_CHECKPOINT_FILE);
                std::fs::rename(&newest, &aside).with_context(|| format!("cannot move {} aside to {}", newest.display(), aside.display()))?;
            }
            let bytes = std::fs::read(run_dir.join(PREVIOUS_CHECKPOINT_FILE)).context("cannot read the previous checkpoint again")?;
            shared::atomic_file::write(&newest, &bytes)?;
        }
        Ok(checkpoint)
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

    fn tiny_checkpoint(generation: u32, best_goal_distance: f64, wall_s: f64, bc: [f64; 2], population: &[Individual]) -> Checkpoint {
        let rng = ChaCha8Rng::seed_from_u64(u64::from(generation));
        let archive = vec![ArchiveEntry { bc, generation: 0, origin: Origin::Initial }];
        Checkpoint::new(generation, population, &archive, &rng, 3, 8, 0, 8, 4_000, best_goal_distance, false, wall_s, 1)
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
        let population = vec![Individual { policy: Policy::from_params(params.clone()).unwrap(), origin: Origin::Initial, id: 0 }];
        let c = tiny_checkpoint(0, f64::INFINITY, f64::NAN, [f64::NEG_INFINITY, f64::NAN], &population);
        c.save(dir.path()).unwrap();
        let text = std::fs::read_to_string(dir.path().join(CHECKPOINT_FILE)).unwrap();
        assert!(!text.contains("null"), "a float reached JSON as null");
        let back = Checkpoint::load(dir.path()).unwrap();
        assert_eq!(back.best_goal_distance, f64::INFINITY);
        assert!(back.wall_s.is_nan());
        assert_eq!(back.archive[0].bc[0], f64::NEG_INFINITY);
        assert!(back.archive[0].bc[1].is_nan());
        let back_params = back.population().unwrap()[0].policy.params().to_vec();
        assert!(back_params.iter().zip(&params).all(|(a, b)| a.to_bits() == b.to_bits() || (a.is_nan() && b.is_nan())));
        // Finite values stay plain numbers, bit for bit.
        let finite = tiny_checkpoint(1, 3.25, 0.1, [1.0 / 3.0, -7.5], &population);
        let json: serde_json::Value = serde_json::to_value(&finite).unwrap();
        assert_eq!(json["best_goal_distance"], serde_json::json!(3.25));
        assert_eq!(json["archive"][0]["bc"][0].as_f64().unwrap().to_bits(), (1.0f64 / 3.0).to_bits());
        // A name that is no float is refused, not read as something.
        let bad = serde_json::to_string(&finite).unwrap().replace("\"wall_s\":0.1", "\"wall_s\":\"lots\"");
        assert!(serde_json::from_str::<Checkpoint>(&bad).is_err());
    }

    #[test]
    fn a_truncated_newest_checkpoint_falls_back_on_the_previous() {
        let dir = tempfile::tempdir().unwrap();
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let population = vec![Individual { policy: Policy::random(&mut rng), origin: Origin::Initial, id: 0 }];
        tiny_checkpoint(1, 9.0, 1.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        tiny_checkpoint(2, 8.0, 2.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        let newest = dir.path().join(CHECKPOINT_FILE);
        let bytes = std::fs::read(&newest).unwrap();
        std::fs::write(&newest, &bytes[..bytes.len() / 2]).unwrap();
        assert_eq!(Checkpoint::load(dir.path()).unwrap().generation, 1, "a reader takes the previous");
        assert_eq!(std::fs::read(&newest).unwrap().len(), bytes.len() / 2, "a plain reader changes nothing");
        // The owner puts the previous in place and keeps the unreadable one aside.
        assert_eq!(Checkpoint::load_to_resume(dir.path()).unwrap().generation, 1);
        assert_eq!(Checkpoint::read(&newest).unwrap().generation, 1);
        assert_eq!(std::fs::read(dir.path().join(UNREADABLE_CHECKPOINT_FILE)).unwrap().len(), bytes.len() / 2);
        // The next save keeps a readable previous.
        tiny_checkpoint(2, 8.0, 2.0, [0.0, 1.0], &population).save(dir.path()).unwrap();
        assert_eq!(Checkpoint::read(&dir.path().join(PREVIOUS_CHECKPOINT_FILE)).unwrap().generation, 1);
        // Both unreadable: an error naming both, no guess.
        std::fs::write(&newest, b"{").unwrap();
        std::fs::write(dir.path().join(PREVIOUS_CHECKPOINT_FILE), b"").unwrap();
        let err = format!("{:#}", Checkpoint::load(dir.path()).unwrap_err());
        assert!(err.contains(CHECKPOINT_FILE) && err.contains("previous"), "{err}");
        assert!(Checkpoint::exists(dir.path()));
    }
}
