//! `sim-pool scene`: a run's recordings as a Foxglove scene, an MCAP file in
//! Foxglove's published schemas (protobuf, registered in the file) that the app
//! opens with no extension.
//!
//! | topic | schema | what |
//! |---|---|---|
//! | [`MAZE_TOPIC`] | `foxglove.SceneUpdate` | one message: every geom of the env's model outside the ant (floor, walls, platforms, movable blocks locked to their bodies' frames), the chasm, the goal and its success region |
//! | [`ANT_TOPIC`] | `foxglove.SceneUpdate` | one message: the ant's geoms, each locked to its body's frame |
//! | [`PATHS_TOPIC`] | `foxglove.SceneUpdate` | one message per generation: each episode's torso path as a line strip, coloured by origin (population / improved by RL), its job in the entity's metadata |
//! | [`TRANSFORMS_TOPIC`] | `foxglove.FrameTransforms` | each generation's best episode (closest to the goal): every body's pose in `world` at each step, MuJoCo's forward kinematics of the recorded qpos |
//! | [`GENERATIONS_TOPIC`] | the recording's `nsrl.GenerationSummary.v2` (JSON) | the metrics.jsonl lines, for Plot panels |
//!
//! Playback time ([`slot_start`]): generation g's slot starts at g x [`GENERATION_SECONDS`]
//! s; its paths and summary are logged there, and its best episode plays in real
//! time from there, step t at t x 0.1 s (the env's control period), so the ant stands
//! at its last pose for the rest of the slot. Paths live for one slot. Messages are
//! written in log-time order.
//!
//! Episodes are the ones the run counted (`shared::run_episodes`): a run directory's
//! recordings are read oldest first as one run.

pub mod geometry;
pub mod kinematics;
pub mod preview;

use std::collections::{BTreeMap, BTreeSet, HashSet};
use std::fs::File;
use std::io::{BufWriter, Seek, Write};
use std::path::{Path, PathBuf};

use anyhow::Context;
use foxglove::messages::{line_primitive, Duration, FrameTransform, FrameTransforms, LinePrimitive, Point3, SceneEntity, SceneUpdate, Timestamp};
use foxglove::Encode;
use serde::Serialize;
use shared::cli::{bad_input, OrBadInput};
use shared::config::Algo;
use shared::env::{EnvName, EnvSpec, FRAME_SKIP, PHYSICS_TIMESTEP};
use shared::recording::{self, Channel, Entry, RecordedSummary, Recording, RunInfo};
use shared::run_episodes::{self, RunEpisode};
use shared::slab::{env_from_code, JobKind, TrajectorySlab};
use shared::validate;

use geometry::{color, key_value, quaternion, vec3, WORLD_FRAME};
use kinematics::{Kinematics, Pose};

pub const MAZE_TOPIC: &str = "/maze";
pub const ANT_TOPIC: &str = "/ant";
pub const PATHS_TOPIC: &str = "/paths";
pub const TRANSFORMS_TOPIC: &str = "/tf";
/// The generation summaries keep the recording's topic, schema and bytes.
pub const GENERATIONS_TOPIC: &str = recording::SUMMARY_TOPIC;
/// Metadata record: the run and the time mapping, for tools reading the file.
pub const SCENE_METADATA: &str = "nsrl.scene";

/// Playback seconds per generation: an episode (500 steps of 0.1 s) and a pause.
pub const GENERATION_SECONDS: u64 = 60;
const NANOS_PER_SECOND: u64 = 1_000_000_000;
/// Playback time of one env step of a best episode: the env's control period.
pub const STEP_NANOS: u64 = (FRAME_SKIP as f64 * PHYSICS_TIMESTEP * NANOS_PER_SECOND as f64 + 0.5) as u64;
// A best episode ends inside its generation's slot.
const _: () = assert!(shared::env::EPISODE_STEPS as u64 * STEP_NANOS < GENERATION_SECONDS * NANOS_PER_SECOND);

/// Path colours by origin (the same as `replay --report`'s figures).
pub const POPULATION_RGBA: [f64; 4] = [40.0 / 255.0, 100.0 / 255.0, 200.0 / 255.0, 0.8];
pub const IMPROVED_RGBA: [f64; 4] = [210.0 / 255.0, 40.0 / 255.0, 40.0 / 255.0, 0.9];
/// Path thickness in screen pixels; the generation's best episode's is drawn thicker.
const PATH_PIXELS: f64 = 1.5;
const BEST_PATH_PIXELS: f64 = 4.0;
/// Chunk compression (Foxglove reads lz4 and zstd; zstd makes the smaller file).
const COMPRESSION: mcap::Compression = mcap::Compression::Zstd;

/// Start of generation g's slot, in nanoseconds of playback time.
pub fn slot_start(generation: u32) -> u64 {
    generation as u64 * GENERATION_SECONDS * NANOS_PER_SECOND
}

fn timestamp(nanos: u64) -> Timestamp {
    let sec = u32::try_from(nanos / NANOS_PER_SECOND).unwrap_or(u32::MAX);
    Timestamp::new(sec, (nanos % NANOS_PER_SECOND) as u32)
}

/// The recording files behind each argument: a run directory stands for all its
/// recordings, oldest first (a resumed run has one per start).
pub fn recording_files(args: &[PathBuf]) -> anyhow::Result<Vec<PathBuf>> {
    let mut files = Vec::new();
    for path in args {
        if path.is_dir() {
            let found = recording::run_recordings(path).with_context(|| format!("cannot list {}", path.display())).or_bad_input()?;
            if found.is_empty() {
                return Err(bad_input(format!("{} holds no recording (recording*.mcap)", path.display())));
            }
            files.extend(found);
        } else if path.is_file() {
            files.push(path.clone());
        } else {
            return Err(bad_input(format!("no recording or run directory at {}", path.display())));
        }
    }
    Ok(files)
}

/// One episode of the search as the first pass keeps it: where it is, and its torso path.
struct PathEpisode {
    /// Which recording, and which slab of it (counting every slab, in file order).
    recording: usize,
    ordinal: usize,
    job_id: u64,
    policy_id: u64,
    episode_seed: u64,
    generation: u32,
    kind: JobKind,
    goal_distance: f32,
    success: bool,
    torso: Vec<[f32; 3]>,
}

impl RunEpisode for PathEpisode {
    fn job_id(&self) -> u64 {
        self.job_id
    }
    fn generation(&self) -> u32 {
        self.generation
    }
}

/// What the export wrote; printed as one JSON line.
#[derive(Debug, Default, Serialize)]
pub struct ExportSummary {
    pub out: String,
    pub recordings: Vec<String>,
    pub env: String,
    /// Generations with a slot in the scene (episodes or a summary).
    pub generations: usize,
    /// Paths: one per episode the run counted.
    pub episodes: usize,
    pub population_paths: usize,
    pub improved_paths: usize,
    /// Episodes past the last summary (a stopped run's generation in progress): left out.
    pub unfinished_episodes: u64,
    /// Slabs that failed their check (shared::validate): left out.
    pub invalid_slabs: u64,
    pub summaries: usize,
    /// Best episodes shown as the whole ant, one per generation with episodes.
    pub best_episodes: usize,
    /// Best episodes run again for the blocks' poses, and the largest difference of
    /// their observations from the recorded ones.
    pub resimulated: usize,
    pub resim_max_obs_diff: f32,
    /// Re-simulations past kinematics::RESIM_TOLERANCE: their blocks' poses are left out.
    pub resim_mismatches: usize,
    pub bytes: u64,
}

/// A run's recordings, read: the counted episodes, each generation's summary.
struct Run {
    recs: Vec<Recording>,
    info: Option<RunInfo>,
    spec: EnvSpec,
    episodes: Vec<PathEpisode>,
    summaries: BTreeMap<u32, RecordedSummary>,
    unfinished: u64,
    invalid: u64,
}

/// Reads every recording once for the episodes' paths and the summaries.
fn read_run(files: &[PathBuf]) -> anyhow::Result<Run> {
    let recs = files.iter().map(|f| Recording::open(f).or_bad_input()).collect::<anyhow::Result<Vec<_>>>()?;
    let mut first: Option<(RunInfo, &str)> = None;
    for rec in &recs {
        match (&first, rec.run_info()) {
            (None, Some(b)) => first = Some((b, rec.path())),
            (Some((a, path)), Some(b)) if a.run_id != b.run_id => {
                return Err(bad_input(format!("{path} is of run {}, {} of run {}: one run's recordings at a time", a.run_id, rec.path(), b.run_id)));
            }
            _ => {}
        }
    }
    let info = first.map(|(info, _)| info);
    let mut env: Option<EnvName> = info.as_ref().and_then(|i| i.env.parse().ok());
    let mut per_recording = Vec::with_capacity(recs.len());
    let mut summaries = BTreeMap::new();
    let mut invalid = 0;
    for (r, rec) in recs.iter().enumerate() {
        let mut episodes = Vec::new();
        let mut ordinal = 0;
        for entry in rec.entries() {
            match entry.or_bad_input()? {
                Entry::Slab(s) => {
                    ordinal += 1;
                    let h = &s.slab.header;
                    let Some(kind) = run_episodes::search_kind(h.job_kind) else { continue };
                    if let Err(why) = validate::slab(&s.slab) {
                        tracing::warn!("scene: {}: slab of job {} left out: {why}", rec.path(), h.job_id);
                        invalid += 1;
                        continue;
                    }
                    let slab_env = env_from_code(h.env);
                    match env {
                        None => env = slab_env,
                        Some(e) if slab_env != Some(e) => {
                            return Err(bad_input(format!("{}: job {} ran on env code {}, the run is {e}", rec.path(), h.job_id, h.env)));
                        }
                        Some(_) => {}
                    }
                    let torso = s.slab.obs[..=s.slab.transitions()].iter().map(|o| [o[0], o[1], o[2]]).collect();
                    episodes.push(PathEpisode {
                        recording: r,
                        ordinal: ordinal - 1,
                        job_id: h.job_id,
                        policy_id: h.policy_id,
                        episode_seed: h.episode_seed,
                        generation: h.generation,
                        kind,
                        goal_distance: h.goal_distance,
                        success: h.success != 0,
                        torso,
                    });
                }
                // A generation a resumed run ran again has its summary in two recordings: the later counts.
                Entry::Summary(s) => {
                    summaries.insert(s.generation, s);
                }
                Entry::Population(_) => {}
            }
        }
        per_recording.push(episodes);
    }
    let Some(env) = env else {
        return Err(bad_input(format!("{}: no slab of the search and no run metadata: nothing says which maze this is", files[0].display())));
    };
    // The run's own spec where its config is attached (it may set another success threshold).
    let spec = info.as_ref().and_then(RunInfo::config).and_then(Result::ok).map_or_else(|| env.spec(), |cfg| cfg.run.env_spec());
    let counted = run_episodes::counted(per_recording, summaries.keys().next_back().copied());
    Ok(Run { recs, info, spec, episodes: counted.episodes, summaries, unfinished: counted.unfinished, invalid })
}

/// Each generation's episode closest to the goal (the first of equals): index into `episodes`.
fn best_of_generations(episodes: &[PathEpisode]) -> BTreeMap<u32, usize> {
    let mut best: BTreeMap<u32, usize> = BTreeMap::new();
    for (i, e) in episodes.iter().enumerate() {
        let slot = best.entry(e.generation).or_insert(i);
        if e.goal_distance < episodes[*slot].goal_distance {
            *slot = i;
        }
    }
    best
}

/// Reads the best episodes' whole slabs: a second pass over the recordings that hold one.
fn read_best_slabs(run: &Run, best: &BTreeMap<u32, usize>) -> anyhow::Result<BTreeMap<u32, Box<TrajectorySlab>>> {
    let wanted: HashSet<(usize, usize)> = best.values().map(|&i| (run.episodes[i].recording, run.episodes[i].ordinal)).collect();
    let mut by_place: BTreeMap<(usize, usize), Box<TrajectorySlab>> = BTreeMap::new();
    for (r, rec) in run.recs.iter().enumerate() {
        if !wanted.iter().any(|&(wr, _)| wr == r) {
            continue;
        }
        for (ordinal, s) in rec.slabs().enumerate() {
            let s = s.or_bad_input()?;
            if wanted.contains(&(r, ordinal)) {
                by_place.insert((r, ordinal), s.slab);
            }
        }
    }
    best.iter()
        .map(|(&g, &i)| {
            let e = &run.episodes[i];
            let slab = by_place.remove(&(e.recording, e.ordinal)).with_context(|| format!("{}: slab of job {} went missing on a second read", run.recs[e.recording].path(), e.job_id))?;
            Ok((g, slab))
        })
        .collect()
}

/// Channels of the scene file, each with its schema registered once.
struct SceneWriter<W: Write + Seek> {
    mcap: mcap::Writer<W>,
    channels: BTreeMap<&'static str, u16>,
    sequence: u32,
}

impl<W: Write + Seek> SceneWriter<W> {
    fn add_channel<T: Encode>(&mut self, topic: &'static str) -> anyhow::Result<()> {
        let schema = T::get_schema().context("a Foxglove schema")?;
        let id = self.mcap.add_schema(&schema.name, &schema.encoding, &schema.data)?;
        let channel = self.mcap.add_channel(id, topic, &T::get_message_encoding(), &BTreeMap::new())?;
        self.channels.insert(topic, channel);
        Ok(())
    }

    fn write_bytes(&mut self, topic: &'static str, log_time: u64, data: &[u8]) -> anyhow::Result<()> {
        let channel_id = self.channels[topic];
        let header = mcap::records::MessageHeader { channel_id, sequence: self.sequence, log_time, publish_time: log_time };
        self.sequence = self.sequence.wrapping_add(1);
        self.mcap.write_to_known_channel(&header, data)?;
        Ok(())
    }

    fn write<T: Encode>(&mut self, topic: &'static str, log_time: u64, message: &T) -> anyhow::Result<()>
    where
        T::Error: Send + Sync + 'static,
    {
        let mut buf = Vec::with_capacity(message.encoded_len().unwrap_or(0));
        message.encode(&mut buf)?;
        self.write_bytes(topic, log_time, &buf)
    }
}

/// One episode's torso path, as an entity that lives for its generation's slot.
fn path_entity(e: &PathEpisode, best: bool, at: Timestamp) -> SceneEntity {
    let rgba = if e.kind == JobKind::Improved { IMPROVED_RGBA } else { POPULATION_RGBA };
    let points = e.torso.iter().map(|p| Point3 { x: p[0] as f64, y: p[1] as f64, z: p[2] as f64 }).collect();
    let line = LinePrimitive {
        r#type: line_primitive::Type::LineStrip as i32,
        thickness: if best { BEST_PATH_PIXELS } else { PATH_PIXELS },
        scale_invariant: true,
        points,
        color: Some(color(rgba)),
        ..LinePrimitive::default()
    };
    let metadata = vec![
        key_value("generation", e.generation),
        key_value("job_id", e.job_id),
        key_value("policy_id", e.policy_id),
        key_value("episode_seed", e.episode_seed),
        key_value("origin", e.kind.name()),
        key_value("goal_distance", e.goal_distance),
        key_value("success", e.success),
        key_value("best", best),
    ];
    SceneEntity {
        timestamp: Some(at),
        frame_id: WORLD_FRAME.into(),
        id: format!("g{}/job{}", e.generation, e.job_id),
        lifetime: Some(Duration::new(GENERATION_SECONDS as i32, 0)),
        lines: vec![line],
        metadata,
        ..SceneEntity::default()
    }
}

fn transforms(names: &[String], poses: &[Pose], keep: &[bool], at: Timestamp) -> FrameTransforms {
    let transforms = names
        .iter()
        .zip(poses)
        .zip(keep)
        .filter(|(_, &k)| k)
        .map(|((name, p), _)| FrameTransform {
            timestamp: Some(at),
            parent_frame_id: WORLD_FRAME.into(),
            child_frame_id: name.clone(),
            translation: Some(vec3(p.pos)),
            rotation: Some(quaternion(p.quat)),
        })
        .collect();
    FrameTransforms { transforms }
}

/// Writes the scene of `files` (one run's recordings, oldest first) to `out`.
pub fn export(files: &[PathBuf], out: &Path) -> anyhow::Result<ExportSummary> {
    let dir = out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(Path::new("."));
    if !dir.is_dir() {
        return Err(bad_input(format!("--out {}: no directory {}", out.display(), dir.display())));
    }
    if out.is_dir() {
        return Err(bad_input(format!("--out {} is a directory", out.display())));
    }
    let run = read_run(files)?;
    let file = File::create(out).with_context(|| format!("--out {}: cannot create it", out.display())).or_bad_input()?;
    let written = write_scene(&run, BufWriter::new(file));
    let mut summary = match written {
        Ok(summary) => summary,
        Err(e) => {
            // No half-written scene is left behind.
            let _ = std::fs::remove_file(out);
            return Err(e);
        }
    };
    summary.out = out.display().to_string();
    summary.recordings = files.iter().map(|f| f.display().to_string()).collect();
    summary.bytes = std::fs::metadata(out).map(|m| m.len()).unwrap_or(0);
    Ok(summary)
}

fn write_scene<W: Write + Seek>(run: &Run, w: W) -> anyhow::Result<ExportSummary> {
    let best = best_of_generations(&run.episodes);
    let best_slabs = read_best_slabs(run, &best)?;
    let mut k = Kinematics::new(run.spec.clone())?;
    let names = k.body_names();
    let all_bodies = vec![true; names.len()];
    let ant_bodies = k.ant_bodies();

    // On the writing thread: mcap's default starts a compression worker per core.
    let opts = mcap::WriteOptions::new().compression(Some(COMPRESSION)).compression_threads(0);
    let mut out = SceneWriter { mcap: opts.create(w)?, channels: BTreeMap::new(), sequence: 0 };
    let mut metadata = BTreeMap::from([
        ("env".to_string(), run.spec.name.to_string()),
        ("generation_seconds".to_string(), GENERATION_SECONDS.to_string()),
        ("step_nanos".to_string(), STEP_NANOS.to_string()),
    ]);
    if let Some(info) = &run.info {
        metadata.extend([("run_id".to_string(), info.run_id.clone()), ("algo".to_string(), info.algo.clone()), ("seed".to_string(), info.seed.to_string())]);
    }
    out.mcap.write_metadata(&mcap::records::Metadata { name: SCENE_METADATA.into(), metadata })?;
    out.add_channel::<SceneUpdate>(MAZE_TOPIC)?;
    out.add_channel::<SceneUpdate>(ANT_TOPIC)?;
    out.add_channel::<SceneUpdate>(PATHS_TOPIC)?;
    out.add_channel::<FrameTransforms>(TRANSFORMS_TOPIC)?;
    // The summaries' JSON schema as the recorder wrote it, for the run's method.
    let algo: Option<Algo> = run.info.as_ref().and_then(|i| i.algo.parse().ok());
    let summary_format = Channel::Generations.format();
    let summary_schema = match algo {
        Some(algo) => {
            let data = serde_json::to_vec(&Channel::Generations.schema(algo))?;
            out.mcap.add_schema(summary_format.schema_name, summary_format.schema_encoding, &data)?
        }
        // Schemaless JSON: Foxglove plots it all the same.
        None => 0,
    };
    let summary_channel = out.mcap.add_channel(summary_schema, GENERATIONS_TOPIC, summary_format.message_encoding, &BTreeMap::new())?;
    out.channels.insert(GENERATIONS_TOPIC, summary_channel);

    let start = timestamp(0);
    let scene = geometry::static_scene(k.model(), &run.spec, start)?;
    out.write(MAZE_TOPIC, 0, &scene.maze)?;
    out.write(ANT_TOPIC, 0, &scene.ant)?;
    // Every body has a pose from the start, even where generation 0 shows no episode.
    if !best_slabs.contains_key(&0) {
        out.write(TRANSFORMS_TOPIC, 0, &transforms(&names, &k.rest_poses(), &all_bodies, start))?;
    }

    let mut summary = ExportSummary { env: run.spec.name.to_string(), summaries: run.summaries.len(), unfinished_episodes: run.unfinished, invalid_slabs: run.invalid, ..ExportSummary::default() };
    let mut by_generation: BTreeMap<u32, Vec<usize>> = BTreeMap::new();
    for (i, e) in run.episodes.iter().enumerate() {
        by_generation.entry(e.generation).or_default().push(i);
    }
    let generations: BTreeSet<u32> = by_generation.keys().chain(run.summaries.keys()).copied().collect();
    summary.generations = generations.len();
    for g in generations {
        let t0 = slot_start(g);
        if let Some(s) = run.summaries.get(&g) {
            out.write_bytes(GENERATIONS_TOPIC, t0, s.line.as_bytes())?;
        }
        let Some(members) = by_generation.get(&g) else { continue };
        let best_index = best.get(&g).copied();
        let update = SceneUpdate {
            deletions: Vec::new(),
            entities: members.iter().map(|&i| path_entity(&run.episodes[i], Some(i) == best_index, timestamp(t0))).collect(),
        };
        for &i in members {
            match run.episodes[i].kind {
                JobKind::Improved => summary.improved_paths += 1,
                _ => summary.population_paths += 1,
            }
        }
        summary.episodes += members.len();
        out.write(PATHS_TOPIC, t0, &update)?;

        let Some(slab) = best_slabs.get(&g) else { continue };
        summary.best_episodes += 1;
        let (extra, keep) = if k.has_unobserved_qpos() {
            let resim = k.resimulate(slab);
            summary.resimulated += 1;
            summary.resim_max_obs_diff = summary.resim_max_obs_diff.max(resim.max_obs_diff);
            if resim.matches_recording() {
                (Some(resim.extra_qpos), &all_bodies)
            } else {
                summary.resim_mismatches += 1;
                tracing::warn!(
                    "scene: generation {g}, job {}: running it again differs from the recording by {} (more than {}): its blocks' poses are left out",
                    slab.header.job_id,
                    resim.max_obs_diff,
                    kinematics::RESIM_TOLERANCE
                );
                (None, &ant_bodies)
            }
        } else {
            (None, &all_bodies)
        };
        for (t, obs) in slab.obs[..=slab.transitions()].iter().enumerate() {
            let at = t0 + t as u64 * STEP_NANOS;
            let poses = k.poses(obs, extra.as_ref().map(|q| q[t].as_slice()));
            out.write(TRANSFORMS_TOPIC, at, &transforms(&names, &poses, keep, timestamp(at)))?;
        }
    }
    out.mcap.finish()?;
    let mut w = out.mcap.into_inner();
    w.flush()?;
    Ok(summary)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::env::{episode_rng, AntEnv};
    use foxglove::Decode;
    use shared::env::EPISODE_STEPS;
    use shared::policy::Policy;
    use shared::recording::{RecordingWriter, WriterOptions};
    use shared::slab::env_code;

    /// One Ant-Maze episode of a random policy, as a sim records it.
    fn episode() -> Box<TrajectorySlab> {
        let mut env = AntEnv::new(EnvName::AntMaze.spec()).unwrap();
        let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
        let policy = Policy::random(&mut episode_rng(1, 7));
        env.run_episode(1, &mut |o, a| policy.act(o, a), &mut slab.obs, &mut slab.act);
        slab.header.env = env_code(EnvName::AntMaze);
        slab.header.steps = EPISODE_STEPS as u32;
        slab
    }

    /// (job id, generation, kind, goal distance) of each slab; the summaries' generations.
    fn write_recording(path: &Path, template: &TrajectorySlab, slabs: &[(u64, u32, JobKind, f32)], summaries: &[u32]) {
        write_run_recording(path, RUN_ID, template, slabs, summaries)
    }

    const RUN_ID: &str = "0000abcd";

    fn write_run_recording(path: &Path, run_id: &str, template: &TrajectorySlab, slabs: &[(u64, u32, JobKind, f32)], summaries: &[u32]) {
        let info = RunInfo { run_id: run_id.into(), env: "ant-maze".into(), algo: "ns-rl".into(), preset: "paper".into(), seed: 1, generations: 3, config_toml: None };
        let mut w = RecordingWriter::create(path, &info, WriterOptions::default()).unwrap();
        for &(job_id, generation, kind, goal_distance) in slabs {
            let mut s = Box::new(*template);
            s.header.job_id = job_id;
            s.header.generation = generation;
            s.header.job_kind = kind as u32;
            s.header.goal_distance = goal_distance;
            w.write_slab(&s, 1).unwrap();
        }
        for &g in summaries {
            w.write_summary(&format!(r#"{{"generation":{g},"episodes":{},"best_goal_distance":1.5}}"#, 4 * (g + 1)), 1).unwrap();
        }
        w.finish().unwrap();
    }

    /// Every message of a scene file: (topic, log time, bytes).
    fn messages(path: &Path) -> Vec<(String, u64, Vec<u8>)> {
        let bytes = std::fs::read(path).unwrap();
        mcap::MessageStream::new(&bytes).unwrap().map(|m| m.unwrap()).map(|m| (m.channel.topic.clone(), m.log_time, m.data.into_owned())).collect()
    }

    #[test]
    fn a_resumed_run_s_scene_has_each_counted_episode_once_and_each_generation_s_best_ant() {
        use JobKind::{Improved, Population};
        let dir = tempfile::tempdir().unwrap();
        let template = episode();
        // Stopped in generation 1 (job 2 re-issued and recorded twice), resumed there;
        // the resumed run stopped again in generation 2, before its summary.
        write_recording(&dir.path().join("recording.mcap"), &template, &[(0, 0, Population, 9.0), (1, 0, Improved, 4.0), (2, 0, Population, 7.0), (2, 0, Population, 7.0), (3, 1, Population, 1.0)], &[0]);
        write_recording(&dir.path().join("recording-1.mcap"), &template, &[(3, 1, Population, 6.0), (4, 1, Improved, 5.0), (5, 2, Population, 2.0)], &[1]);
        let out = dir.path().join("scene.mcap");
        let files = recording_files(&[dir.path().to_path_buf()]).unwrap();
        let summary = export(&files, &out).unwrap();
        assert_eq!((summary.episodes, summary.population_paths, summary.improved_paths), (5, 3, 2), "{summary:?}");
        assert_eq!((summary.unfinished_episodes, summary.summaries, summary.generations, summary.best_episodes), (1, 2, 2, 2), "{summary:?}");
        assert_eq!(summary.resimulated, 0, "Ant-Maze has nothing the observations lack");

        let msgs = messages(&out);
        let on = |topic: &str| msgs.iter().filter(|(t, _, _)| t == topic).collect::<Vec<_>>();
        assert_eq!((on(MAZE_TOPIC).len(), on(ANT_TOPIC).len()), (1, 1));
        let mut best = Vec::new();
        let mut jobs = Vec::new();
        for (_, t, data) in on(PATHS_TOPIC) {
            for e in SceneUpdate::decode(data.as_slice()).unwrap().entities {
                let kv = |k: &str| e.metadata.iter().find(|m| m.key == k).unwrap().value.clone();
                assert_eq!(*t, slot_start(kv("generation").parse().unwrap()));
                assert_eq!(e.lines[0].points.len(), EPISODE_STEPS + 1);
                assert_eq!(e.lines[0].points[7], Point3 { x: template.obs[7][0] as f64, y: template.obs[7][1] as f64, z: template.obs[7][2] as f64 });
                let rgba = if kv("origin") == "improved" { IMPROVED_RGBA } else { POPULATION_RGBA };
                assert_eq!(e.lines[0].color, Some(color(rgba)));
                jobs.push(kv("job_id"));
                if kv("best") == "true" {
                    best.push(kv("job_id"));
                }
            }
        }
        // Generation 1 from the resumed recording: job 3 at 6.0, not the first run's 1.0.
        assert_eq!(jobs, ["0", "1", "2", "3", "4"]);
        assert_eq!(best, ["1", "4"]);
        // The best episodes' steps in real time from their slots' starts: no rest pose needed.
        let tf = on(TRANSFORMS_TOPIC);
        assert_eq!(tf.len(), 2 * (EPISODE_STEPS + 1));
        assert_eq!((tf[1].1, tf[EPISODE_STEPS + 1].1), (STEP_NANOS, slot_start(1)));
        let last = FrameTransforms::decode(tf[tf.len() - 1].2.as_slice()).unwrap();
        let torso = last.transforms.iter().find(|f| f.child_frame_id == crate::mjcf::TORSO_BODY).unwrap();
        let o = template.obs[EPISODE_STEPS];
        assert_eq!(torso.translation, Some(vec3([o[0] as f64, o[1] as f64, o[2] as f64])));
        let summaries = on(GENERATIONS_TOPIC);
        assert_eq!(summaries.iter().map(|(_, t, _)| *t).collect::<Vec<_>>(), [0, slot_start(1)]);

        let png = dir.path().join("preview.png");
        let drawn = preview::draw(&out, &png).unwrap();
        assert_eq!((drawn.paths, drawn.generation_time_s), (2, GENERATION_SECONDS as f64));
        assert_eq!(drawn.ant_at_time_s, Some((slot_start(1) + EPISODE_STEPS as u64 * STEP_NANOS) as f64 / 1e9));
        assert!(std::fs::read(&png).unwrap().starts_with(b"\x89PNG"));
    }

    #[test]
    fn what_is_not_a_run_is_refused_as_bad_input() {
        let dir = tempfile::tempdir().unwrap();
        let empty = recording_files(&[dir.path().to_path_buf()]).unwrap_err();
        assert!(shared::cli::is_bad_input(&empty) && empty.to_string().contains("holds no recording"), "{empty}");
        let missing = recording_files(&[dir.path().join("nope")]).unwrap_err();
        assert!(shared::cli::is_bad_input(&missing), "{missing}");
        let rec = dir.path().join("recording.mcap");
        write_recording(&rec, &episode(), &[(0, 0, JobKind::Population, 1.0)], &[0]);
        for out in [dir.path().join("no/such/dir/scene.mcap"), dir.path().to_path_buf()] {
            let e = export(std::slice::from_ref(&rec), &out).unwrap_err();
            assert!(shared::cli::is_bad_input(&e), "{e}");
        }
        // Another run's recording beside it.
        let other = dir.path().join("other.mcap");
        write_run_recording(&other, "0000beef", &episode(), &[(0, 0, JobKind::Population, 1.0)], &[0]);
        let e = export(&[rec, other], &dir.path().join("scene.mcap")).unwrap_err();
        assert!(shared::cli::is_bad_input(&e) && e.to_string().contains("one run's recordings at a time"), "{e}");
        assert!(!dir.path().join("scene.mcap").exists(), "nothing is written for bad input");
    }
}
