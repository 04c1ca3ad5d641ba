//! `recorder`: records a run to RUN_DIR/recording.mcap (format: `shared::recording`).
//!
//! It joins the run like a sim does (the run's config and iceoryx2 settings, node
//! "recorder"), then writes down
//! - every slab published on the run's slab topic, as received in shared memory;
//! - every generation summary, by tailing RUN_DIR/metrics.jsonl (the evolver writes
//!   and flushes a line per generation there);
//! - every generation's population, from the population topic, once all of its
//!   members have arrived.
//!
//! The services use safe overflow, so a slow recorder never blocks a publisher: it
//! loses the oldest samples instead, and counts them from sequence gaps (per sim for
//! slabs). It leaves when the evolver says the run is over, on SIGINT/SIGTERM, or when
//! the evolver has been silent too long, and always closes the file (index written).
//! A SIGKILLed recorder leaves a file readable up to its last finished chunk.
//!
//! `recorder --bench` measures the write path on synthetic slabs instead.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Read, Seek, SeekFrom};
use std::os::unix::fs::MetadataExt;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use bytemuck::Zeroable;
use clap::Parser;
use iceoryx2::port::listener::Listener;
use iceoryx2::prelude::ipc;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use shared::bench::{run_round, Rounds, Spread};
use shared::config::RunConfig;
use shared::env::{EnvName, EPISODE_STEPS, TIME_OBS_SCALE};
use shared::messages::{PopulationMember, Role};
use shared::policy::Policy;
use shared::recording::{
    self, next_recording_path, now_ns, Compression, PopulationRow, RecordingWriter, RunInfo, WriteStats, WriterOptions, MAX_CHUNK_TARGET_BYTES,
    MAX_POPULATION_MEMBERS,
};
use shared::services::{wait_for_wake, Endpoint, Sub, Wake};
use shared::sequence::SequenceGaps;
use shared::slab::{env_code, JobKind, SlabHeader, TrajectorySlab, REPLAY_STREAM_BASE};
use shared::validate::{self, Invalid, Refusals};
use shared::run_dir::{LoadedCheckpoint, CHECKPOINT_FILE, METRICS_FILE};
use shared::transport;
use shared::worker_link::{Exit as WorkerExit, WorkerLink};

/// The env whose sim the bench measures: run.sh's default.
const SIM_BENCH_ENV: EnvName = EnvName::AntMaze;
/// Slabs the bench writes over and over.
const SYNTHETIC_SLABS: usize = 64;
/// Slabs written between clock reads: a slab takes ~0.1 ms.
const SLABS_PER_CLOCK_READ: usize = 16;

#[derive(Parser, Debug)]
#[command(name = "recorder", version, about = "Records an nsrl run's slabs, generation summaries and populations to an MCAP file")]
struct Cli {
    /// The run directory to join (made by `evolver init`).
    #[arg(long, value_name = "DIR", required_unless_present = "bench")]
    run_dir: Option<PathBuf>,
    /// Where to write: default RUN_DIR/recording.mcap (recording-N.mcap if that exists).
    /// With --bench: the scratch file (default in the temp directory, removed after).
    #[arg(long, value_name = "FILE")]
    out: Option<PathBuf>,
    /// Chunk compression, lz4 (default) or zstd (level 1). --bench measures both unless given.
    #[arg(long)]
    compression: Option<Compression>,
    /// A chunk ends once it holds this many KiB of messages (before compression).
    #[arg(long, value_name = "KIB", default_value_t = WriterOptions::default().chunk_bytes / 1024, value_parser = clap::value_parser!(u64).range(1..=MAX_CHUNK_TARGET_BYTES / 1024))]
    chunk_kib: u64,
    /// A chunk also ends this many seconds after its first message: the most a killed recorder loses.
    #[arg(long, value_name = "S", default_value_t = WriterOptions::default().max_chunk_age.as_secs_f64(), value_parser = shared::cli::positive)]
    chunk_seconds: f64,
    /// Measure the write path on synthetic slabs; prints a JSON line per compression.
    #[arg(long)]
    bench: bool,
    /// --bench: seconds of writing per compression (split between the rounds); a sim
    /// runs as long beside each round.
    #[arg(long, default_value_t = 5.0, value_parser = shared::cli::positive)]
    seconds: f64,
    /// --bench: rounds per compression, the order of writing and the sim alternating.
    #[arg(long, default_value_t = 3, value_parser = shared::cli::count)]
    rounds: usize,
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("recorder") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    let result = if cli.bench { bench(&cli) } else { record(&cli) };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}

// ---------------------------------------------------------------------------------
// Recording a run
// ---------------------------------------------------------------------------------

/// Why the recorder stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "kebab-case")]
enum Exit {
    RunOver,
    Signal,
    EvolverSilent,
    /// Something failed while recording; the file was closed all the same.
    Error,
}

/// A generation's population while its members arrive.
struct Partial {
    count: u32,
    rows: Vec<Option<PopulationRow>>,
    have: u32,
}

/// Puts populations back together from their members.
struct Populations {
    /// The most a generation of the run publishes (`RunConfig::published_population`:
    /// NS-RL's improved policies take their originals' places, so no more than
    /// `ga.population`).
    max_population: u32,
    open: BTreeMap<(u64, u32), Partial>,
    gaps: SequenceGaps<u64>,
    /// Generations dropped because members never came (lost in the queue).
    incomplete: u64,
}

/// A whole population: run id, generation, members in order.
type Population = (u64, u32, Vec<PopulationRow>);

impl Populations {
    fn new(max_population: u32) -> Populations {
        Populations { max_population, open: BTreeMap::new(), gaps: SequenceGaps::default(), incomplete: 0 }
    }

    /// Takes a member; returns the whole population once its last member arrived,
    /// Err for a member that cannot be one (it is left out).
    fn add(&mut self, m: &PopulationMember) -> Result<Option<Population>, Invalid> {
        // Received, so not lost, whatever it holds.
        self.gaps.see(m.run_id, m.sequence);
        validate::population_member(m, self.max_population)?;
        let key = (m.run_id, m.generation);
        let p = self.open.entry(key).or_insert_with(|| Partial { count: m.count, rows: vec![None; m.count as usize], have: 0 });
        if p.count != m.count {
            return Err(Invalid(format!("claims a population of {} in generation {}, whose first member said {}", m.count, m.generation, p.count)));
        }
        let slot = &mut p.rows[m.index as usize];
        if slot.is_none() {
            *slot = Some(PopulationRow { policy_id: m.policy_id, params: m.params });
            p.have += 1;
        }
        if p.have < p.count {
            // The evolver sends generations in order: two generations on, an unfinished one is lost.
            let stale: Vec<(u64, u32)> = self.open.keys().filter(|k| k.0 == m.run_id && k.1 + 2 <= m.generation).copied().collect();
            for k in stale {
                self.open.remove(&k);
                self.incomplete += 1;
            }
            return Ok(None);
        }
        let p = self.open.remove(&key).expect("just filled");
        Ok(Some((key.0, key.1, p.rows.into_iter().map(|r| r.expect("all members present")).collect())))
    }
}

/// Follows RUN_DIR/metrics.jsonl as the evolver appends to it.
struct MetricsTail {
    path: PathBuf,
    offset: u64,
    /// The file being read: a resumed evolver replaces it by one cut at its checkpoint.
    inode: Option<u64>,
    /// The next generation whose line is wanted: the evolver writes them in order, so
    /// a line of an earlier one was recorded already, here or in an earlier recording.
    next_generation: u32,
    /// Lines starting before this byte were there before the run resumed: those of
    /// generations past its checkpoint are replaced by the resumed run, so none is taken.
    stale_below: u64,
    /// Bytes after the last newline at the last look: a line being written, or torn
    /// by an evolver that died while writing it.
    unfinished: u64,
}

/// The generation field of a metrics line.
#[derive(serde::Deserialize)]
struct GenerationOf {
    generation: u32,
}

impl MetricsTail {
    /// `resumed_at`: the checkpoint's generation when this is a later recording of a
    /// resumed run (the lines before it are in the earlier recordings).
    fn new(run_dir: &Path, resumed_at: Option<u32>) -> MetricsTail {
        let path = run_dir.join(METRICS_FILE);
        let (inode, stale_below) = match (resumed_at, std::fs::metadata(&path)) {
            (Some(_), Ok(m)) => (Some(m.ino()), m.len()),
            _ => (None, 0),
        };
        MetricsTail { path, offset: 0, inode, next_generation: resumed_at.unwrap_or(0), stale_below, unfinished: 0 }
    }

    /// The lines of generations not recorded yet, and lines that name no generation
    /// (the writer says what is wrong with those).
    fn poll(&mut self) -> anyhow::Result<Vec<String>> {
        let mut fresh = Vec::new();
        for (start, line) in self.new_lines()? {
            match serde_json::from_str::<GenerationOf>(&line) {
                Ok(g) if g.generation < self.next_generation || start < self.stale_below => continue,
                Ok(g) => self.next_generation = g.generation + 1,
                Err(_) => {}
            }
            fresh.push(line);
        }
        Ok(fresh)
    }

    /// New whole lines since the last call, with the byte each starts at.
    fn new_lines(&mut self) -> anyhow::Result<Vec<(u64, String)>> {
        let mut file = match File::open(&self.path) {
            Ok(f) => f,
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(Vec::new()),
            Err(e) => return Err(e).with_context(|| format!("cannot open {}", self.path.display())),
        };
        let meta = file.metadata()?;
        let replaced = self.inode.is_some_and(|i| i != meta.ino());
        if replaced || meta.len() < self.offset {
            // A resumed evolver cut the file at its checkpoint: read it again from the
            // start; lines recorded already are skipped by generation.
            tracing::info!("recorder: {} was rewritten; reading it again", self.path.display());
            (self.offset, self.stale_below) = (0, 0);
        }
        self.inode = Some(meta.ino());
        let len = meta.len();
        if len == self.offset {
            return Ok(Vec::new());
        }
        file.seek(SeekFrom::Start(self.offset))?;
        let mut bytes = Vec::with_capacity((len - self.offset) as usize);
        file.take(len - self.offset).read_to_end(&mut bytes)?;
        // Only whole lines: the evolver may be half-way through writing one.
        let whole = bytes.iter().rposition(|&b| b == b'\n').map_or(0, |end| end + 1);
        self.unfinished = (bytes.len() - whole) as u64;
        let mut lines = Vec::new();
        let mut start = self.offset;
        for raw in bytes[..whole].split_inclusive(|&b| b == b'\n') {
            let text = String::from_utf8_lossy(raw);
            if !text.trim().is_empty() {
                lines.push((start, text.trim_end_matches('\n').to_string()));
            }
            start += raw.len() as u64;
        }
        self.offset += whole as u64;
        Ok(lines)
    }
}

struct Recorder {
    link: WorkerLink,
    slabs: Sub<TrajectorySlab>,
    population: Sub<PopulationMember>,
    /// Whether this run's populations fit in a recording's message.
    record_populations: bool,
    wake_me: Listener<ipc::Service>,
    writer: RecordingWriter<BufWriter<File>>,
    path: PathBuf,
    metrics: MetricsTail,
    slab_gaps: SequenceGaps<(u64, u32)>,
    populations: Populations,
    /// Slabs and members that failed their checks: never recorded.
    bad_slabs: Refusals,
    bad_members: Refusals,
    transitions: u64,
    bad_summaries: u64,
    last_tail: Instant,
    started: Instant,
}

/// What the recorder says when it leaves (a JSON line on stdout).
#[derive(Serialize)]
struct Report {
    recording: String,
    exit: Exit,
    #[serde(flatten)]
    written: WriteStats,
    file_bytes: u64,
    /// Slabs the recorder knows it missed: sequence gaps, and slabs a sim published
    /// before the recorder attached.
    missed_slabs: u64,
    missed_slabs_at_start: u64,
    missed_population_members: u64,
    incomplete_populations: u64,
    /// Refused by `shared::validate` (logged once per sender), never recorded.
    bad_slabs: u64,
    bad_members: u64,
    bad_summary_lines: u64,
    seconds: f64,
}

impl Recorder {
    fn join(run_dir: &Path, out: Option<PathBuf>, options: WriterOptions) -> anyhow::Result<Recorder> {
        let cfg = RunConfig::load(run_dir)?;
        let iox = transport::load_iceoryx_config(run_dir)?;
        let node = transport::create_node(iox, "recorder")?;
        let ep = Endpoint::new(node, cfg.transport.clone());
        let run_id = cfg.run.run_id()?.0;
        // Subscribers first: every slab published from now on reaches us.
        let slabs = ep.subscriber::<TrajectorySlab>()?;
        let population = ep.subscriber::<PopulationMember>()?;
        let wake_me = ep.listener(Wake::Recorder)?;
        let path = out.unwrap_or_else(|| next_recording_path(run_dir));
        // A later recording of a resumed run: the summaries before its checkpoint are
        // in the earlier ones.
        let later_recording = recording::run_recordings(run_dir)?.iter().any(|p| *p != path);
        let resumed_at = if later_recording && run_dir.join(CHECKPOINT_FILE).exists() { Some(LoadedCheckpoint::load(run_dir)?.progress.generation) } else { None };
        let writer = RecordingWriter::create(&path, &RunInfo::from_config(&cfg), options)?;
        let (population_key, max_population) = cfg.published_population();
        let record_populations = max_population <= MAX_POPULATION_MEMBERS;
        if !record_populations {
            tracing::warn!(
                "recorder: {population_key} = {max_population} is more than a recording's population holds ({MAX_POPULATION_MEMBERS}): populations are not recorded"
            );
        }
        tracing::info!(
            "recorder: recording run {} to {} ({}, chunks of {} KiB or {} s)",
            cfg.run.run_id,
            path.display(),
            options.compression,
            options.chunk_bytes / 1024,
            options.max_chunk_age.as_secs_f64()
        );
        let long_ago = Instant::now() - Duration::from_secs(3600);
        Ok(Recorder {
            link: WorkerLink::new(ep, run_id, Role::Recorder, 0)?,
            slabs,
            population,
            record_populations,
            wake_me,
            writer,
            path,
            metrics: MetricsTail::new(run_dir, resumed_at),
            slab_gaps: SequenceGaps::default(),
            populations: Populations::new(u32::try_from(max_population).unwrap_or(u32::MAX)),
            bad_slabs: Refusals::default(),
            bad_members: Refusals::default(),
            transitions: 0,
            bad_summaries: 0,
            last_tail: long_ago,
            started: Instant::now(),
        })
    }

    fn serve(&mut self) -> anyhow::Result<Exit> {
        let heartbeat = self.link.ep.cfg.heartbeat();
        let exit = loop {
            // Decide first, drain after: what arrived before the decision is written.
            let leave = self.link.should_leave();
            self.drain()?;
            if self.last_tail.elapsed() >= heartbeat {
                self.tail_metrics()?;
            }
            self.writer.flush_if_due()?;
            self.update_beat();
            self.link.heartbeat_if_due()?;
            match leave {
                Ok(Some(WorkerExit::Signal)) => break Exit::Signal,
                Ok(Some(WorkerExit::RunOver)) => break Exit::RunOver,
                // The evolver went silent: keep the file, close it cleanly.
                Err(_) => break Exit::EvolverSilent,
                Ok(None) => {}
            }
            let wait = self.writer.chunk_due_in().map_or(heartbeat, |due| due.min(heartbeat));
            wait_for_wake(&self.wake_me, wait.max(Duration::from_millis(1)));
        };
        // What arrived while we decided to stop, and the evolver's last metrics line.
        self.drain()?;
        self.tail_metrics()?;
        Ok(exit)
    }

    /// Writes every slab and population member waiting in our queues.
    fn drain(&mut self) -> anyhow::Result<()> {
        while let Some(sample) = self.slabs.receive().map_err(|e| anyhow::anyhow!("receive slabs: {e:?}"))? {
            let slab: &TrajectorySlab = sample.payload();
            self.slab_gaps.see((slab.header.run_id, slab.header.sim_id), slab.header.sequence);
            if let Err(why) = validate::slab(slab) {
                let sender = if slab.header.sim_id >= REPLAY_STREAM_BASE { Role::Tool } else { Role::Sim };
                self.bad_slabs.refuse("recorder", "slab", (sender, slab.header.sim_id), &why);
                continue;
            }
            // Straight from shared memory into the compressor: no copy of our own.
            self.writer.write_slab(slab, now_ns())?;
            self.transitions += slab.header.steps as u64;
        }
        while let Some(sample) = self.population.receive().map_err(|e| anyhow::anyhow!("receive population: {e:?}"))? {
            if !self.record_populations {
                continue;
            }
            match self.populations.add(sample.payload()) {
                Ok(Some((run_id, generation, rows))) => {
                    drop(sample);
                    self.writer.write_population(run_id, generation, &rows, now_ns())?;
                }
                Ok(None) => {}
                Err(why) => self.bad_members.refuse("recorder", "population member", (Role::Evolver, 0), &why),
            }
        }
        Ok(())
    }

    fn tail_metrics(&mut self) -> anyhow::Result<()> {
        self.last_tail = Instant::now();
        for line in self.metrics.poll()? {
            if let Err(e) = self.writer.write_summary(&line, now_ns()) {
                // A line we cannot parse is the evolver's business; say so and go on.
                tracing::warn!("recorder: skipped a line of {}: {e}", self.metrics.path.display());
                self.bad_summaries += 1;
            }
        }
        Ok(())
    }

    /// The heartbeat's counters: what was written, and what we know we missed.
    fn update_beat(&mut self) {
        let stats = self.writer.stats();
        let beat = &mut self.link.beat;
        beat.jobs_done = stats.slabs + stats.summaries + stats.populations;
        beat.work_units = self.transitions;
        beat.lost_samples = self.slab_gaps.total() + self.populations.gaps.total();
    }

    /// Says goodbye to the evolver and closes the file (summary and index written).
    fn close(mut self, exit: Exit) -> anyhow::Result<Report> {
        self.update_beat();
        if let Err(e) = self.link.leave() {
            tracing::warn!("recorder: could not send the leaving heartbeat: {e:#}");
        }
        let incomplete = self.populations.incomplete + self.populations.open.len() as u64;
        if self.metrics.unfinished > 0 {
            tracing::warn!(
                "recorder: {} ends with {} bytes of an unfinished line (torn by a crash?): not recorded",
                self.metrics.path.display(),
                self.metrics.unfinished
            );
        }
        let (file, written) = self.writer.finish().with_context(|| format!("cannot close {}", self.path.display()))?;
        let file = file.into_inner().map_err(|e| anyhow::anyhow!("cannot flush {}: {}", self.path.display(), e.error()))?;
        file.sync_all().with_context(|| format!("cannot sync {}", self.path.display()))?;
        Ok(Report {
            recording: self.path.display().to_string(),
            exit,
            written,
            file_bytes: file.metadata()?.len(),
            missed_slabs: self.slab_gaps.total(),
            missed_slabs_at_start: self.slab_gaps.at_start(),
            missed_population_members: self.populations.gaps.total(),
            incomplete_populations: incomplete,
            bad_slabs: self.bad_slabs.count(),
            bad_members: self.bad_members.count(),
            bad_summary_lines: self.bad_summaries,
            seconds: self.started.elapsed().as_secs_f64(),
        })
    }
}

fn writer_options(cli: &Cli, compression: Compression) -> WriterOptions {
    WriterOptions { compression, chunk_bytes: cli.chunk_kib * 1024, max_chunk_age: Duration::from_secs_f64(cli.chunk_seconds) }
}

fn record(cli: &Cli) -> anyhow::Result<()> {
    let run_dir = cli.run_dir.as_deref().expect("clap requires --run-dir without --bench");
    let mut recorder = Recorder::join(run_dir, cli.out.clone(), writer_options(cli, cli.compression.unwrap_or(Compression::Lz4)))?;
    let exit = recorder.serve();
    // Close the file whatever happened, so that it keeps its index.
    let exit = match exit {
        Ok(exit) => exit,
        Err(e) => {
            let path = recorder.path.display().to_string();
            match recorder.close(Exit::Error) {
                Ok(_) => tracing::error!("recorder: closed {path} after an error"),
                Err(close) => tracing::error!("recorder: could not close {path} either: {close:#}"),
            }
            return Err(e);
        }
    };
    let grace_ms = recorder.link.ep.cfg.evolver_grace_ms;
    let report = recorder.close(exit)?;
    tracing::info!(
        "recorder: {} slabs, {} generation summaries, {} populations in {} ({:.1} MB); missed {} slabs{}; refused {} bad slabs and {} bad population members",
        report.written.slabs,
        report.written.summaries,
        report.written.populations,
        report.recording,
        report.file_bytes as f64 / 1e6,
        report.missed_slabs,
        if report.missed_slabs_at_start > 0 {
            format!(" ({} of them published before the recorder attached)", report.missed_slabs_at_start)
        } else {
            String::new()
        },
        report.bad_slabs,
        report.bad_members,
    );
    println!("{}", serde_json::to_string(&report)?);
    if exit == Exit::EvolverSilent {
        bail!(
            "the evolver died or stayed silent past the grace (transport.evolver_grace_ms = {grace_ms}); the recording is closed"
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------
// Benchmark of the write path
// ---------------------------------------------------------------------------------

#[derive(Serialize)]
struct BenchLine {
    bench: &'static str,
    compression: Compression,
    rounds: usize,
    seconds_per_round: f64,
    slabs: u64,
    slab_bytes: usize,
    chunk_bytes: u64,
    /// The figure: slab bytes taken per second by the writer (compression, file writes
    /// and closing the file included), per round.
    write_mb_per_s: Spread,
    /// Where it came from.
    write_rate_from: String,
    /// The limit it is held against: the slab bytes one sim produces per second, from
    /// its env steps/s measured in the same run, per round.
    sim_mb_per_s: Spread,
    sim_env_steps_per_s: Spread,
    sim_rate_from: String,
    /// Per round: how many such sims one recorder keeps up with (each on its own core).
    sims_per_recorder: Spread,
    compression_ratio: f64,
}

/// Slabs that compress like real ones: a random policy's actions (tanh-saturated
/// floats) driving a crude damped body, with observation noise.
fn synthetic_slabs(n: usize, seed: u64) -> Vec<Box<TrajectorySlab>> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|i| {
            let policy = Policy::random(&mut rng);
            let mut slab: Box<TrajectorySlab> = bytemuck::zeroed_box();
            let mut state = [0f32; 30];
            state[2] = 0.75;
            state[3] = 1.0;
            for t in 0..=EPISODE_STEPS {
                state[29] = t as f32 * TIME_OBS_SCALE;
                slab.obs[t] = state;
                if t == EPISODE_STEPS {
                    break;
                }
                let mut act = [0f32; 8];
                policy.act(&state, &mut act);
                slab.act[t] = act;
                for (k, v) in state.iter_mut().enumerate().take(29) {
                    let drive = act[k % 8] * 0.001;
                    *v = 0.98 * *v + drive + rng.gen_range(-0.01..0.01);
                }
                state[0] += act[0] * 0.002;
                state[1] += act[1] * 0.002;
            }
            let [x, y] = [state[0], state[1]];
            slab.header = SlabHeader {
                run_id: 1,
                job_id: i as u64,
                policy_id: i as u64,
                episode_seed: rng.gen(),
                sequence: i as u64,
                job_kind: JobKind::Bench as u32,
                env: env_code(EnvName::AntMaze),
                steps: EPISODE_STEPS as u32,
                final_bc: [x, y],
                final_torso_z: 0.75,
                goal_distance: (x * x + (y - 16.0) * (y - 16.0)).sqrt(),
                ..SlabHeader::zeroed()
            };
            slab
        })
        .collect()
}

/// One round's writing: a fresh file, `seconds` of slabs, closed.
struct Written {
    slabs: u64,
    file_bytes: u64,
    seconds: f64,
}

fn write_for(cli: &Cli, compression: Compression, slabs: &[Box<TrajectorySlab>], seconds: f64) -> anyhow::Result<Written> {
    let path = cli.out.clone().unwrap_or_else(|| std::env::temp_dir().join(format!("nsrl-recorder-bench-{}.mcap", std::process::id())));
    let _ = std::fs::remove_file(&path);
    let mut writer = RecordingWriter::create(&path, &RunInfo { run_id: "00000001".into(), ..RunInfo::default() }, writer_options(cli, compression))?;
    let start = Instant::now();
    let budget = Duration::from_secs_f64(seconds);
    let mut n = 0u64;
    while start.elapsed() < budget {
        for _ in 0..SLABS_PER_CLOCK_READ {
            writer.write_slab(&slabs[n as usize % slabs.len()], now_ns())?;
            n += 1;
        }
    }
    let (file, _) = writer.finish()?;
    let file = file.into_inner().map_err(|e| anyhow::anyhow!("cannot flush {}: {}", path.display(), e.error()))?;
    let seconds = start.elapsed().as_secs_f64();
    let file_bytes = file.metadata()?.len();
    drop(file);
    if cli.out.is_none() {
        std::fs::remove_file(&path).with_context(|| format!("cannot remove {}", path.display()))?;
    }
    Ok(Written { slabs: n, file_bytes, seconds })
}

/// The sim-pool binary beside this one: the recorder links no MuJoCo, so a sim's rate
/// is measured by a sim (`sim-pool bench --local`: a sim's episodes without IPC).
fn sim_pool_binary() -> anyhow::Result<PathBuf> {
    let exe = std::env::current_exe().context("where this binary is")?;
    let path = exe.parent().context("this binary's directory")?.join("sim-pool");
    anyhow::ensure!(path.exists(), "{} not built (cargo build --release --workspace): the recorder bench measures a sim with it", path.display());
    Ok(path)
}

/// Runs one sim's episodes for `seconds` without IPC; its env steps/s.
fn sim_env_steps_per_s(sim_pool: &Path, seconds: f64) -> anyhow::Result<f64> {
    let out = std::process::Command::new(sim_pool)
        .args(["bench", "--local", "--env", SIM_BENCH_ENV.as_str(), "--seconds", &seconds.to_string()])
        .stderr(std::process::Stdio::inherit())
        .output()
        .with_context(|| format!("cannot start {}", sim_pool.display()))?;
    anyhow::ensure!(out.status.success(), "{} bench --local failed ({})", sim_pool.display(), out.status);
    let run: serde_json::Value = serde_json::from_slice(&out.stdout).context("sim-pool bench --local output")?;
    let (steps, seconds) = (run["env_steps"].as_f64(), run["seconds"].as_f64());
    steps.zip(seconds).map(|(n, s)| n / s).context("sim-pool bench --local output without env_steps and seconds")
}

fn bench(cli: &Cli) -> anyhow::Result<()> {
    let slabs = synthetic_slabs(SYNTHETIC_SLABS, 0);
    let sim_pool = sim_pool_binary()?;
    let compressions = match cli.compression {
        Some(c) => vec![c],
        None => vec![Compression::Lz4, Compression::Zstd],
    };
    let slab_bytes = std::mem::size_of::<TrajectorySlab>();
    let mb_per_s = |slabs_per_s: f64| slabs_per_s * slab_bytes as f64 / 1e6;
    let per_round = cli.seconds / cli.rounds as f64;
    for compression in compressions {
        let mut measured = Rounds::default();
        let mut sim_steps = Vec::new();
        let (mut slabs_written, mut file_bytes) = (0, 0);
        for round in 0..cli.rounds {
            let (written, sim_rate) = run_round(
                round,
                &mut (),
                |_| write_for(cli, compression, &slabs, per_round),
                |_| sim_env_steps_per_s(&sim_pool, per_round),
            )?;
            measured.push(mb_per_s(written.slabs as f64 / written.seconds), mb_per_s(sim_rate / EPISODE_STEPS as f64));
            sim_steps.push(sim_rate);
            slabs_written += written.slabs;
            file_bytes += written.file_bytes;
        }
        let line = BenchLine {
            bench: "recorder-write",
            compression,
            rounds: cli.rounds,
            seconds_per_round: per_round,
            slabs: slabs_written,
            slab_bytes,
            chunk_bytes: cli.chunk_kib * 1024,
            write_mb_per_s: measured.figure(),
            write_rate_from: format!("this process: the recording writer ({compression}) on {SYNTHETIC_SLABS} synthetic slabs"),
            sim_mb_per_s: measured.limit(),
            sim_env_steps_per_s: Spread::of(&sim_steps),
            sim_rate_from: format!("{} bench --local --env {SIM_BENCH_ENV}: one sim's episodes without IPC, alternating with the writes", sim_pool.display()),
            sims_per_recorder: measured.ratio(),
            compression_ratio: (slabs_written as f64 * slab_bytes as f64) / file_bytes as f64,
        };
        println!("{}", serde_json::to_string(&line)?);
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn line(generation: u32, tag: &str) -> String {
        format!("{{\"generation\":{generation},\"tag\":\"{tag}\"}}\n")
    }

    fn append(path: &Path, text: &str) {
        use std::io::Write;
        std::fs::OpenOptions::new().create(true).append(true).open(path).unwrap().write_all(text.as_bytes()).unwrap();
    }

    fn tags(lines: Vec<String>) -> Vec<String> {
        lines.iter().map(|l| serde_json::from_str::<serde_json::Value>(l).unwrap()["tag"].as_str().unwrap().to_string()).collect()
    }

    #[test]
    fn a_fresh_runs_tail_takes_every_line_once() {
        let dir = tempfile::tempdir().unwrap();
        let metrics = dir.path().join(METRICS_FILE);
        let mut tail = MetricsTail::new(dir.path(), None);
        assert!(tail.poll().unwrap().is_empty(), "no file yet");
        append(&metrics, &(line(0, "a") + &line(1, "b") + "{\"generation\":2"));
        assert_eq!(tags(tail.poll().unwrap()), ["a", "b"], "half a line waits");
        assert_eq!(tail.unfinished, "{\"generation\":2".len() as u64);
        append(&metrics, ",\"tag\":\"c\"}\nnot json\n");
        assert_eq!(tail.poll().unwrap(), [line(2, "c").trim_end(), "not json"]);
        assert!(tail.poll().unwrap().is_empty());
        assert_eq!(tail.unfinished, 0);
    }

    #[test]
    fn a_resumed_runs_tail_takes_only_what_the_resumed_evolver_writes() {
        let dir = tempfile::tempdir().unwrap();
        let metrics = dir.path().join(METRICS_FILE);
        // The first session ran generations 0-4; its checkpoint is at generation 3.
        append(&metrics, &(0..5).map(|g| line(g, "old")).collect::<String>());
                let mut tail = MetricsTail::new(dir.path(), Some(3));
        assert!(tail.poll().unwrap().is_empty(), "every line there is in the earlier recording or replaced");
        // The resumed evolver cuts the file at its checkpoint and writes generations 3-5
        // before the tail looks again: the file is as long as before, only replaced.
        // (as the evolver's RunLog::open_resumed does: the cut file renamed over the old)
        shared::atomic_file::write(&metrics, (0..3).map(|g| line(g, "old")).collect::<String>().as_bytes()).unwrap();
        append(&metrics, &(line(3, "new") + &line(4, "new") + &line(5, "new")));
        assert_eq!(tags(tail.poll().unwrap()), ["new", "new", "new"]);
        append(&metrics, &line(6, "new"));
        assert_eq!(tags(tail.poll().unwrap()), ["new"]);
        // Cut in place (same file, shorter): read again, nothing twice.
        std::fs::write(&metrics, (0..7).map(|g| line(g, "again")).collect::<String>().split_at(10).0).unwrap();
        assert!(tail.poll().unwrap().is_empty());
    }

    #[test]
    fn populations_are_put_back_together() {
        let member = |generation, index, count, seq| PopulationMember {
            run_id: 1,
            sequence: seq,
            policy_id: 100 * generation as u64 + index as u64,
            generation,
            index,
            count,
            reserved: 0,
            params: [index as f32; shared::policy::PARAM_COUNT],
        };
        let mut p = Populations::new(2);
        assert!(p.add(&member(0, 1, 2, 0)).unwrap().is_none());
        let (run, generation, rows) = p.add(&member(0, 0, 2, 1)).unwrap().expect("complete");
        assert_eq!((run, generation, rows.len()), (1, 0, 2));
        assert_eq!((rows[0].policy_id, rows[1].params[0]), (0, 1.0));
        // Generation 1 loses a member; generation 3 arriving gives it up.
        assert!(p.add(&member(1, 0, 2, 2)).unwrap().is_none());
        assert!(p.add(&member(3, 0, 2, 4)).unwrap().is_none());
        assert_eq!((p.incomplete, p.gaps.total()), (1, 1));

        // Members that cannot be part of this run's populations are refused before
        // anything is allocated for them, and counted as received.
        let huge = member(4, 0, u32::MAX, 5);
        assert!(p.add(&huge).unwrap_err().0.contains("4294967295"));
        assert!(p.add(&member(4, 2, 2, 6)).is_err(), "index past its count");
        let mut nan = member(4, 0, 2, 7);
        nan.params[9] = f32::NAN;
        assert!(p.add(&nan).unwrap_err().0.contains("parameter 9"));
        // One that disagrees with its generation's first member about the count.
        assert!(p.add(&member(4, 1, 2, 8)).unwrap().is_none());
        assert!(p.add(&member(4, 0, 1, 9)).unwrap_err().0.contains("first member said 2"));
        assert_eq!(p.gaps.total(), 1, "refused members were received, not lost");
        assert!(p.open.values().all(|g| g.rows.len() <= 2));
    }
}
