//! `replay`: what can be done with a recording (format: `shared::recording`).
//!
//! - `replay RECORDING --check`: how much of the file is readable (a killed
//!   recorder's file reads up to its last finished chunk).
//! - `replay RECORDING|RUN_DIR --report [--out DIR]`: a summary (episodes, generations,
//!   best goal distance, first success; each job's episode once, a resumed run's
//!   recordings read as one, a stopped run's unfinished generation left out, all as
//!   metrics.jsonl counts) and the paper's figures as PNGs: the archive's BCs
//!   over the maze at 20/40/60/80/100% of the run's generations (Figs. 6-8), and the
//!   k improved policies' mean novelty before and after improvement (Fig. 4).
//! - `replay RECORDING --export DIR`: the messages as plain files for tools without
//!   an MCAP reader: slabs.bin (the slabs back to back, exactly as in shared memory;
//!   slabs.layout.json says where each field is, e.g. for numpy), summaries.jsonl
//!   (the metrics.jsonl lines), populations.bin with populations.layout.json.
//! - `replay RECORDING --republish --run-dir DIR [--pace recorded|max]`: publishes the
//!   recorded episodes into a live run's slab topic as that run's `Replayed` slabs:
//!   the live run's id, job kind `Replayed`, this tool's own stream id
//!   (`slab::replay_stream_id`) numbered 0, 1, 2, ...; every other byte as recorded.
//!   The run's learners take them into their replay, its recorder records them, and
//!   its evolver counts them (`replayed_slabs` in metrics.jsonl) but never takes
//!   them for results of its jobs.
//!
//! Training a learner from a recording is `learn-offline` in the learner crate
//! (launch/replay.sh --to-learner runs it).
//!
//! The figures are drawn by `recorder::figures`.
//!
//! Exit codes: 2 for bad input (flags, a recording that is missing or damaged, a run
//! directory that is not one or whose run cannot take the recording), 1 for a failure
//! while running (writing the outputs, the live run's transport).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{ArgGroup, Parser, ValueEnum};
use recorder::figures::{draw_archive, draw_k_novelty, generations_at_share, ArchivePoint, ARCHIVE_SHARES_PCT};
use iceoryx2::port::update_connections::UpdateConnections;
use serde::Serialize;
use shared::cli::{bad_input, OrBadInput};
use shared::config::{Algo, RunConfig};
use shared::env::EnvName;
use shared::messages::{Heartbeat, Role};
use shared::recording::{self, Channel, Entry, PopulationRecordHeader, Recording, RunInfo};
use shared::run_dir::{AnyGenerationMetrics, RlMetrics};
use shared::run_episodes::{self, RunEpisode};
use shared::services::{send, send_in_place, wake, Endpoint, Wake};
use shared::slab::{env_from_code, replay_stream_id, JobKind, TrajectorySlab};
use shared::transport;

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
enum Pace {
    /// Sleep between slabs as long as the recorder waited between them.
    Recorded,
    /// As fast as possible (consumers that cannot keep up lose the oldest slabs).
    Max,
}

#[derive(Parser, Debug)]
#[command(name = "replay", version, about = "Reads an nsrl recording: check it, report on it, or publish its slabs into a live run")]
#[command(group(ArgGroup::new("mode").required(true).args(["check", "report", "export", "republish"])))]
struct Cli {
    /// The recording (RUN_DIR/recording.mcap); for --report also a run directory,
    /// whose recordings (one per start of a resumed run) are read as one.
    recording: PathBuf,
    /// Say how much of the file is readable and how much at its end is lost.
    #[arg(long)]
    check: bool,
    /// Print a summary and write the figures as PNGs.
    #[arg(long)]
    report: bool,
    /// --report: where the PNGs and report.json go (default: a `report` folder beside the recording).
    #[arg(long, value_name = "DIR", requires = "report")]
    out: Option<PathBuf>,
    /// Write the messages as plain files into DIR (slabs.bin, summaries.jsonl, populations.bin and their layouts).
    #[arg(long, value_name = "DIR")]
    export: Option<PathBuf>,
    /// Publish the recorded slabs into the live run of --run-dir.
    #[arg(long, requires = "run_dir")]
    republish: bool,
    /// --republish: the run directory of the live run to join.
    #[arg(long, value_name = "DIR")]
    run_dir: Option<PathBuf>,
    /// --republish: pace of publishing.
    #[arg(long, value_enum, default_value_t = Pace::Recorded)]
    pace: Pace,
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("replay") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = if cli.check {
        check(&cli.recording)
    } else if let Some(dir) = &cli.export {
        export(&cli.recording, dir)
    } else if cli.report {
        let beside = if cli.recording.is_dir() { cli.recording.as_path() } else { cli.recording.parent().unwrap_or(Path::new(".")) };
        let out = cli.out.clone().unwrap_or_else(|| beside.join("report"));
        report(&cli.recording, &out)
    } else {
        republish(&cli.recording, cli.run_dir.as_deref().expect("clap requires --run-dir"), cli.pace)
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}

/// Opens a recording: what is wrong with it is bad input.
fn open(path: &Path) -> anyhow::Result<Recording> {
    let rec = Recording::open(path).or_bad_input()?;
    if !rec.is_complete() {
        tracing::warn!("replay: {} was not closed (its recorder was killed?): reading it up to its last finished chunk", path.display());
    }
    Ok(rec)
}

fn check(path: &Path) -> anyhow::Result<()> {
    let rec = Recording::open(path).or_bad_input()?;
    let report = rec.check().or_bad_input()?;
    eprintln!("{report}");
    println!("{}", serde_json::to_string(&report)?);
    Ok(())
}

// ---------------------------------------------------------------------------------
// --export
// ---------------------------------------------------------------------------------

fn export(path: &Path, dir: &Path) -> anyhow::Result<()> {
    use std::io::Write;
    let rec = open(path)?;
    let algo: Algo = rec.run_info().map(|i| i.algo).unwrap_or_default().parse().map_err(|e: String| bad_input(format!("{}: {e}", path.display())))?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    let create = |name: &str| -> anyhow::Result<BufWriter<File>> {
        let p = dir.join(name);
        Ok(BufWriter::new(File::create(&p).with_context(|| format!("cannot create {}", p.display()))?))
    };
    let (mut slabs, mut summaries, mut populations) = (create("slabs.bin")?, create("summaries.jsonl")?, create("populations.bin")?);
    let mut counts = (0u64, 0u64, 0u64);
    for entry in rec.entries() {
        match entry.or_bad_input()? {
            Entry::Slab(s) => {
                slabs.write_all(s.slab.as_bytes())?;
                counts.0 += 1;
            }
            Entry::Summary(s) => {
                summaries.write_all(s.line.as_bytes())?;
                summaries.write_all(b"\n")?;
                counts.1 += 1;
            }
            Entry::Population(p) => {
                let header = PopulationRecordHeader { run_id: p.run_id, generation: p.generation, count: p.members.len() as u32 };
                populations.write_all(bytemuck::bytes_of(&header))?;
                populations.write_all(bytemuck::cast_slice(&p.members))?;
                counts.2 += 1;
            }
        }
    }
    for mut w in [slabs, summaries, populations] {
        w.flush()?;
    }
    // What reading found the file's Pod layouts to be: this build's (they must match to be read).
    for (name, channel) in [("slabs.layout.json", Channel::Slabs), ("populations.layout.json", Channel::Population), ("summaries.schema.json", Channel::Generations)] {
        let p = dir.join(name);
        std::fs::write(&p, serde_json::to_string_pretty(&channel.schema(algo))? + "\n").with_context(|| format!("cannot write {}", p.display()))?;
    }
    let line = serde_json::json!({ "exported": dir.display().to_string(), "slabs": counts.0, "summaries": counts.1, "populations": counts.2 });
    println!("{line}");
    Ok(())
}

// ---------------------------------------------------------------------------------
// --republish
// ---------------------------------------------------------------------------------

fn republish(path: &Path, run_dir: &Path, pace: Pace) -> anyhow::Result<()> {
    let rec = open(path)?;
    let cfg = RunConfig::load(run_dir).or_bad_input()?;
    if let Some(info) = rec.run_info() {
        // The run's learners already hold its own episodes (live or from their warm-up).
        if info.run_id == cfg.run.run_id {
            return Err(bad_input(format!(
                "{} is a recording of run {}, the very run in {}: its learners already have these episodes, replaying them would count each twice",
                path.display(),
                info.run_id,
                run_dir.display()
            )));
        }
        // Experience of another maze would teach the run's critic the wrong walls.
        if !info.env.is_empty() && info.env != cfg.run.env.as_str() {
            return Err(bad_input(format!(
                "{} is a recording of {}, the run in {} is {}: replay a recording of the same env",
                path.display(),
                info.env,
                run_dir.display(),
                cfg.run.env.as_str()
            )));
        }
    }
    let iox = transport::load_iceoryx_config(run_dir)?;
    let node = transport::create_node(iox, "replay")?;
    let ep = Endpoint::new(node, cfg.transport.clone());
    let slabs = ep.publisher::<TrajectorySlab>()?;
    let heartbeats = ep.publisher::<Heartbeat>()?;
    let consumers = [Wake::Evolver, Wake::Learners, Wake::Recorder].into_iter().map(|w| ep.notifier(w)).collect::<anyhow::Result<Vec<_>>>()?;
    let run_id = cfg.run.run_id()?.0;
    let mut beat = Heartbeat { run_id, role: Role::Tool as u32, worker_id: std::process::id(), pid: std::process::id(), ..Heartbeat::default() };
    let heartbeat = ep.cfg.heartbeat();
    let mut last_beat = Instant::now();
    send(&heartbeats, &beat)?;
    // A subscriber connects to a new publisher at its next receive(); samples sent
    // before that can be lost. Wake everyone and give them two heartbeats to do so.
    consumers.iter().for_each(wake);
    std::thread::sleep(2 * heartbeat);
    slabs.update_connections().map_err(|e| anyhow::anyhow!("update connections: {e:?}"))?;

    let start = Instant::now();
    let mut first_log_time = None;
    let stream = replay_stream_id(std::process::id());
    let mut sent = 0u64;
    for entry in rec.entries() {
        let Entry::Slab(recorded) = entry.or_bad_input()? else { continue };
        if ep.node.wait(Duration::ZERO).is_err() {
            tracing::info!("replay: interrupted after {sent} slabs");
            break;
        }
        if pace == Pace::Recorded {
            let t0 = *first_log_time.get_or_insert(recorded.log_time);
            let due = start + Duration::from_nanos(recorded.log_time.saturating_sub(t0));
            if let Some(wait) = due.checked_duration_since(Instant::now()) {
                std::thread::sleep(wait);
            }
        }
        if JobKind::from_u32(recorded.slab.header.job_kind) == Some(JobKind::Bench) {
            continue;
        }
        send_in_place(&slabs, |slab: &mut TrajectorySlab| {
            *slab = *recorded.slab;
            let h = &mut slab.header;
            h.run_id = run_id;
            h.job_kind = JobKind::Replayed as u32;
            h.sim_id = stream;
            h.sequence = sent;
        })?;
        sent += 1;
        consumers.iter().for_each(wake);
        if last_beat.elapsed() >= heartbeat {
            beat.sequence += 1;
            beat.jobs_done = sent;
            send(&heartbeats, &beat)?;
            last_beat = Instant::now();
        }
    }
    // Samples not yet taken go with their publisher: give the consumers time to take them.
    consumers.iter().for_each(wake);
    std::thread::sleep(3 * heartbeat);
    beat.sequence += 1;
    beat.jobs_done = sent;
    beat.leaving = 1;
    send(&heartbeats, &beat)?;
    tracing::info!("replay: published {sent} slabs into run {} in {:.2} s", cfg.run.run_id, start.elapsed().as_secs_f64());
    println!("{}", serde_json::json!({ "republished": sent, "run_id": cfg.run.run_id, "seconds": start.elapsed().as_secs_f64() }));
    Ok(())
}

// ---------------------------------------------------------------------------------
// --report: what the recording holds
// ---------------------------------------------------------------------------------

/// A slab's place in the run, for the summary.
#[derive(Clone, Copy, Debug, Serialize)]
struct Episode {
    /// 1-based position among the search's episodes in the recording.
    episode: u64,
    generation: u32,
    policy_id: u64,
    kind: &'static str,
    goal_distance: f32,
    bc: [f32; 2],
}

#[derive(Default)]
struct Contents {
    info: Option<RunInfo>,
    env: Option<EnvName>,
    points: Vec<ArchivePoint>,
    population_episodes: u64,
    improved_episodes: u64,
    other_slabs: u64,
    /// Episodes of generations past the last summary: a stopped (or still running)
    /// run's generation in progress, which metrics.jsonl does not count either.
    unfinished_episodes: u64,
    best: Option<Episode>,
    first_success: Option<Episode>,
    /// generation -> (k_novelty_before, k_novelty_after), null where the summary has null.
    k_novelty: BTreeMap<u32, (Option<f64>, Option<f64>)>,
    summaries: u64,
    last_summary_episodes: Option<u64>,
    populations: u64,
    max_generation: Option<u32>,
}

/// One episode of the search as recorded.
struct SearchEpisode {
    job_id: u64,
    point: ArchivePoint,
    episode: Episode,
    success: bool,
}

impl RunEpisode for SearchEpisode {
    fn job_id(&self) -> u64 {
        self.job_id
    }
    fn generation(&self) -> u32 {
        self.point.generation
    }
}

/// Reads a run's recordings in order, each job's episode once, as the evolver
/// counted them (`shared::run_episodes`).
fn read_contents(recs: &[Recording]) -> anyhow::Result<Contents> {
    let mut c = Contents { info: recs.first().and_then(Recording::run_info), ..Contents::default() };
    c.env = c.info.as_ref().and_then(|i| i.env.parse::<EnvName>().ok());
    let mut per_recording = Vec::with_capacity(recs.len());
    for rec in recs {
        let mut search = Vec::new();
        read_into(rec, &mut c, &mut search)?;
        per_recording.push(search);
    }
    // A generation a resumed run ran again has its summary in two recordings: the later counts.
    c.summaries = c.k_novelty.len() as u64;
    let counted = run_episodes::counted(per_recording, c.k_novelty.keys().next_back().copied());
    c.unfinished_episodes = counted.unfinished;
    for (n, SearchEpisode { point, episode: mut ep, success, .. }) in counted.episodes.into_iter().enumerate() {
        ep.episode = n as u64 + 1;
        if point.improved {
            c.improved_episodes += 1;
        } else {
            c.population_episodes += 1;
        }
        c.max_generation = c.max_generation.max(Some(ep.generation));
        if c.best.is_none_or(|b| ep.goal_distance < b.goal_distance) {
            c.best = Some(ep);
        }
        if success && c.first_success.is_none() {
            c.first_success = Some(ep);
        }
        c.points.push(point);
    }
    Ok(c)
}

fn read_into(rec: &Recording, c: &mut Contents, search: &mut Vec<SearchEpisode>) -> anyhow::Result<()> {
    for entry in rec.entries() {
        match entry.or_bad_input()? {
            Entry::Slab(s) => {
                let h = s.slab.header;
                let Some(kind) = run_episodes::search_kind(h.job_kind) else {
                    c.other_slabs += 1;
                    continue;
                };
                if c.env.is_none() {
                    c.env = env_from_code(h.env);
                }
                let improved = kind == JobKind::Improved;
                let point = ArchivePoint { xy: [h.final_bc[0] as f64, h.final_bc[1] as f64], generation: h.generation, improved };
                let ep = Episode {
                    episode: 0,
                    generation: h.generation,
                    policy_id: h.policy_id,
                    kind: kind.name(),
                    goal_distance: h.goal_distance,
                    bc: h.final_bc,
                };
                search.push(SearchEpisode { job_id: h.job_id, point, episode: ep, success: h.success != 0 });
            }
            Entry::Summary(s) => {
                c.max_generation = c.max_generation.max(Some(s.generation));
                // Read through the run directory's contract; a line of another method
                // (or an older format without these fields) has no k novelty.
                let line = AnyGenerationMetrics::parse(s.line.as_bytes()).ok();
                let rl = line.as_ref().and_then(|m| m.method_fields::<RlMetrics>().ok());
                c.k_novelty.insert(s.generation, rl.map_or((None, None), |rl| (rl.k_novelty_before, rl.k_novelty_after)));
                if let Some(m) = line {
                    c.last_summary_episodes = Some(m.episodes);
                }
            }
            Entry::Population(_) => c.populations += 1,
        }
    }
    Ok(())
}

#[derive(Serialize)]
struct ReportJson {
    recordings: Vec<String>,
    complete: bool,
    run: Option<RunInfoJson>,
    episodes: u64,
    population_episodes: u64,
    improved_episodes: u64,
    other_slabs: u64,
    unfinished_episodes: u64,
    episodes_in_last_summary: Option<u64>,
    generations: u32,
    summaries: u64,
    populations: u64,
    best: Option<Episode>,
    first_success: Option<Episode>,
    figures: Vec<String>,
    skipped: Vec<String>,
}

#[derive(Serialize)]
struct RunInfoJson {
    run_id: String,
    env: String,
    algo: String,
    preset: String,
    seed: u64,
}

fn report(path: &Path, out: &Path) -> anyhow::Result<()> {
    // A run directory: all its recordings (a resumed run has one per start).
    let files = if path.is_dir() {
        recording::run_recordings(path).with_context(|| format!("cannot list {}", path.display())).or_bad_input()?
    } else {
        vec![path.to_path_buf()]
    };
    if files.is_empty() {
        return Err(bad_input(format!("{} holds no recording (recording*.mcap)", path.display())));
    }
    let recs = files.iter().map(|f| open(f)).collect::<anyhow::Result<Vec<_>>>()?;
    let complete = recs.iter().all(Recording::is_complete);
    let c = read_contents(&recs)?;
    let generations = c.max_generation.map_or(0, |g| g + 1);
    let Some(env) = c.env else {
        return Err(bad_input(format!("{}: no slab of the search and no run metadata: nothing says which maze this is", path.display())));
    };
    let spec = c
        .info
        .as_ref()
        .and_then(|i| i.config())
        .and_then(Result::ok)
        .map(|cfg| cfg.run.env_spec())
        .unwrap_or_else(|| env.spec());
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut figures = Vec::new();
    let mut skipped = Vec::new();
    let title = match &c.info {
        Some(i) => format!("{} {} seed {}", i.env, i.algo, i.seed),
        None => env.as_str().to_string(),
    };
    if c.points.is_empty() {
        skipped.push("archive figures: the recording has no slab of the search".to_string());
    } else {
        for pct in ARCHIVE_SHARES_PCT {
            let upto = generations_at_share(generations, pct);
            let file = out.join(format!("archive_{pct:03}pct.png"));
            draw_archive(&file, &spec, &c.points, upto, generations, pct, &title)?;
            figures.push(file.display().to_string());
        }
    }
    let k: Vec<(u32, f64, f64)> = c.k_novelty.iter().filter_map(|(&g, &(b, a))| Some((g, b?, a?))).collect();
    if k.is_empty() {
        let why = if c.summaries == 0 {
            "the recording has no generation summaries".to_string()
        } else {
            let cause = match c.info.as_ref().map(|i| i.algo.as_str()) {
                Some(algo) if algo != Algo::NsRl.as_str() => format!("an {algo} run has no improvement step; Fig. 4 is NS-RL's"),
                _ => "no improvement step ran".to_string(),
            };
            format!("k_novelty_before/k_novelty_after are null in all {} summaries ({cause})", c.summaries)
        };
        skipped.push(format!("k novelty figure (Fig. 4): {why}"));
    } else {
        let file = out.join("k_novelty.png");
        draw_k_novelty(&file, &k, &title)?;
        figures.push(file.display().to_string());
    }

    let episodes = c.population_episodes + c.improved_episodes;
    for (f, rec) in files.iter().zip(&recs) {
        println!("recording {}{}", f.display(), if rec.is_complete() { "" } else { " (not closed: read up to its last finished chunk)" });
    }
    if let Some(i) = &c.info {
        println!("run {}: {} {} (preset {}), seed {}", i.run_id, i.env, i.algo, i.preset, i.seed);
    }
    println!(
        "episodes: {episodes} recorded ({} population, {} improved){}{}{}",
        c.population_episodes,
        c.improved_episodes,
        if c.other_slabs > 0 { format!(", and {} other slabs", c.other_slabs) } else { String::new() },
        if c.unfinished_episodes > 0 { format!("; not counted: {} of the generation in progress when the recording ends", c.unfinished_episodes) } else { String::new() },
        c.last_summary_episodes.map_or(String::new(), |e| format!("; the last summary counts {e}")),
    );
    println!("generations: {generations} ({} summaries, {} populations recorded)", c.summaries, c.populations);
    match c.best {
        Some(b) => println!("best goal distance: {:.3} (generation {}, policy {}, {})", b.goal_distance, b.generation, b.policy_id, b.kind),
        None => println!("best goal distance: none (no episodes)"),
    }
    match c.first_success {
        Some(s) => println!(
            "first success: episode {} (generation {}, policy {}, {}), distance {:.3}",
            s.episode, s.generation, s.policy_id, s.kind, s.goal_distance
        ),
        None => println!("first success: none (no episode reached the goal within {})", spec.success_threshold),
    }
    for f in &figures {
        println!("wrote {f}");
    }
    for s in &skipped {
        println!("skipped {s}");
    }
    let json = ReportJson {
        recordings: files.iter().map(|f| f.display().to_string()).collect(),
        complete,
        run: c.info.as_ref().map(|i| RunInfoJson { run_id: i.run_id.clone(), env: i.env.clone(), algo: i.algo.clone(), preset: i.preset.clone(), seed: i.seed }),
        episodes,
        population_episodes: c.population_episodes,
        improved_episodes: c.improved_episodes,
        other_slabs: c.other_slabs,
        unfinished_episodes: c.unfinished_episodes,
        episodes_in_last_summary: c.last_summary_episodes,
        generations,
        summaries: c.summaries,
        populations: c.populations,
        best: c.best,
        first_success: c.first_success,
        figures,
        skipped,
    };
    let file = out.join("report.json");
    std::fs::write(&file, serde_json::to_string_pretty(&json)? + "\n").with_context(|| format!("cannot write {}", file.display()))?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use recorder::figures::{pixels_of as count, read_png, BLOCK, CHASM, IMPROVED, INK, POPULATION, WALL};
    use shared::recording::{RecordingWriter, WriterOptions};
    use shared::slab::{env_code, SlabHeader};

    /// An NS-RL-like recording: 4 generations of 6 population and 2 improved slabs
    /// spreading out from the start, and summaries with k novelty.
    fn ns_rl_recording(dir: &Path, env: EnvName) -> PathBuf {
        recording_with_summaries(dir, env, 4)
    }

    /// The same, with summaries for the first `summaries` generations only (the
    /// others were in progress when the run stopped).
    fn recording_with_summaries(dir: &Path, env: EnvName, summaries: u32) -> PathBuf {
        let path = dir.join(format!("{}.mcap", env.as_str()));
        let info = RunInfo { run_id: "0000beef".into(), env: env.as_str().into(), algo: "ns-rl".into(), seed: 1, ..RunInfo::default() };
        let mut w = RecordingWriter::create(&path, &info, WriterOptions::default()).unwrap();
        let mut n = 0u64;
        for g in 0..4u32 {
            for i in 0..8u32 {
                let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
                let r = 1.0 + g as f32 * 2.0 + i as f32 * 0.3;
                let a = i as f32 * 0.8;
                let improved = i >= 6;
                slab.header = SlabHeader {
                    run_id: 0xbeef,
                    // Each job once, as the evolver numbers them.
                    job_id: n,
                    sequence: n,
                    generation: g,
                    job_kind: if improved { JobKind::Improved } else { JobKind::Population } as u32,
                    env: env_code(env),
                    steps: 500,
                    final_bc: [r * a.cos(), r * a.sin()],
                    goal_distance: 16.0 - r,
                    success: (g == 3 && i == 7) as u32,
                    ..bytemuck::Zeroable::zeroed()
                };
                w.write_slab(&slab, n).unwrap();
                n += 1;
            }
            if g < summaries {
                let line = serde_json::to_string(&shared::run_dir::GenerationMetrics {
                    generation: g,
                    episodes: u64::from(g + 1) * 8,
                    method: RlMetrics { k_novelty_before: Some(1.0 + g as f64), k_novelty_after: Some(1.5 + g as f64 * 1.2), replaced: 1, rl_step: "ran".into(), ..Default::default() },
                    ..Default::default()
                })
                .unwrap();
                w.write_summary(&line, n).unwrap();
            }
        }
        w.finish().unwrap();
        path
    }

    #[test]
    fn ns_rl_recordings_get_every_figure() {
        let dir = tempfile::tempdir().unwrap();
        let path = ns_rl_recording(dir.path(), EnvName::AntMaze);
        let out = dir.path().join("report");
        report(&path, &out).unwrap();
        let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
        assert_eq!(json["episodes"], 32);
        assert_eq!(json["improved_episodes"], 8);
        assert_eq!(json["generations"], 4);
        assert_eq!(json["first_success"]["generation"], 3);
        assert_eq!(json["skipped"].as_array().unwrap().len(), 0, "{json}");
        assert_eq!(json["figures"].as_array().unwrap().len(), 6);

        let (w, h, px) = read_png(&out.join("k_novelty.png")).unwrap();
        assert_eq!((w, h), (900, 560));
        // Both curves are drawn, and so is text (ink-coloured pixels beyond the frame).
        assert!(count(&px, POPULATION) > 500 && count(&px, IMPROVED) > 500);
        assert!(count(&px, INK) > 3000, "{}", count(&px, INK));

        // 20% of 4 generations is the first one: its 8 points only; 100% shows all 32.
        let (_, _, first) = read_png(&out.join("archive_020pct.png")).unwrap();
        let (w, h, all) = read_png(&out.join("archive_100pct.png")).unwrap();
        assert_eq!((w, h), (760, 820));
        assert!(count(&all, IMPROVED) > count(&first, IMPROVED) && count(&all, POPULATION) > count(&first, POPULATION));
        assert!(count(&all, WALL) > (w * h / 5) as usize, "the maze's walls are drawn");
    }

    #[test]
    fn a_generation_without_its_summary_is_not_counted() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("report");
        report(&recording_with_summaries(dir.path(), EnvName::AntMaze, 3), &out).unwrap();
        let json: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
        assert_eq!((json["episodes"].as_u64(), json["unfinished_episodes"].as_u64()), (Some(24), Some(8)), "{json}");
        assert_eq!(json["generations"], 3);
        assert!(json["first_success"].is_null(), "the success was in generation 3: {json}");
    }

    #[test]
    fn every_maze_fits_its_figure() {
        let dir = tempfile::tempdir().unwrap();
        for env in EnvName::ALL {
            let out = dir.path().join(env.as_str());
            report(&ns_rl_recording(dir.path(), env), &out).unwrap();
            let (w, h, px) = read_png(&out.join("archive_100pct.png")).unwrap();
            assert_eq!((w, h), (760, 820));
            // The frame's bottom-right corner lies inside the image, above the legend.
            let spec = env.spec();
            let walls = count(&px, WALL);
            assert!(walls > 50_000, "{env}: {walls} wall pixels");
            assert_eq!(count(&px, CHASM) > 0, !spec.chasms().is_empty(), "{env}");
            assert_eq!(count(&px, BLOCK) > 0, !spec.movable_blocks().is_empty(), "{env}");
            // Nothing drawn is cut at the image's bottom edge: the last rows are white.
            assert!(px[px.len() - 3 * w as usize * 4..].iter().all(|&b| b == 255), "{env}: drawn past the bottom");
        }
    }
}
