//! `evolver`: the novelty-search process and its tools.

use std::process::ExitCode;

use anyhow::Context;

use clap::{Args, Parser, Subcommand};
use std::path::PathBuf;

use evolver::bench::{self, BenchSettings, Layout};
use shared::config::{Preset, RunConfig};
use evolver::hub::{Hub, Interrupted};
use evolver::checkpoint::LoadedCheckpoint;
use evolver::learners::LearnerPool;
use evolver::search::Search;
use evolver::pool::SimPool;
use evolver::run_dir::RunLog;
use evolver::new_run::{NewRun, DEFAULT_GENERATIONS};
use shared::config::Algo;
use shared::env::EnvName;
use shared::messages::RunState;
use shared::services::Endpoint;
use shared::transport::{self, RunId};


#[derive(Parser)]
#[command(name = "evolver", version, about = "Novelty search for nsrl: archive, GA, benchmarks.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Create a run directory: the resolved config.toml and the run's iceoryx2 settings.
    Init(InitArgs),
    /// Keep a run's sims busy with random policies for a while and report the
    /// throughput through the pipeline (what `sim-pool bench --pipeline` drives).
    Feed {
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// Seconds of measurement, once `--sims` sims are attached.
        #[arg(long, default_value_t = 10.0, value_parser = shared::cli::positive)]
        seconds: f64,
        /// Sims to wait for before measuring.
        #[arg(long, default_value_t = 1, value_parser = shared::cli::count)]
        sims: usize,
    },
    /// After a run's processes have ended: remove what is left of it in shared memory.
    Cleanup {
        #[arg(long, value_name = "DIR", required_unless_present = "stale")]
        run_dir: Option<PathBuf>,
        /// Instead: remove the debris of every crashed run of this machine (no live process).
        #[arg(long, conflicts_with = "run_dir")]
        stale: bool,
    },
    /// Run the search of an initialised run directory (sims and learners attach to it).
    Run {
        /// The run directory made by `evolver init`.
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// Continue from the run's last checkpoint, as if it had never stopped.
        #[arg(long)]
        resume: bool,
        #[command(flatten)]
        expect: Expected,
    },
    /// Give a stopped or finished run another generation budget before it is resumed
    /// (`launch/run.sh --resume RUN_DIR --generations G`); config.toml records it.
    Extend {
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// The run's new budget: at least the generations it has run.
        #[arg(long, value_name = "G", value_parser = shared::cli::count_u32)]
        generations: u32,
    },
    /// Time novelty queries and archive inserts on random archives; prints JSON lines.
    Bench(BenchArgs),
}

/// Who must have joined before the first generation: a learner or the recorder that
/// joined later would miss that generation's slabs, and the run would depend on when
/// each process happened to start.
#[derive(Args, Clone, Copy)]
struct Expected {
    /// Learners the run was started with.
    #[arg(long, default_value_t = 0)]
    expect_learners: usize,
    /// The run was started with a recorder.
    #[arg(long)]
    expect_recorder: bool,
    /// Seconds to wait for them (a learner loads libtorch and reads the recordings first).
    #[arg(long, default_value_t = 300.0, value_parser = shared::cli::positive)]
    join_timeout_s: f64,
}

/// Waits until the expected learners and recorder have joined (sent a heartbeat:
/// their subscribers exist by then, so they see every slab from here on).
fn wait_for_expected(hub: &mut Hub, expected: Expected, run_dir: &std::path::Path) -> anyhow::Result<()> {
    use shared::messages::Role;
    let wanted = [(Role::Learner, expected.expect_learners), (Role::Recorder, usize::from(expected.expect_recorder))];
    let missing = |hub: &Hub| -> Vec<String> {
        wanted
            .iter()
            .filter(|&&(role, n)| hub.count(role) < n)
            .map(|&(role, n)| format!("{} of {n} {}(s)", hub.count(role), role.as_str()))
            .collect()
    };
    let start = std::time::Instant::now();
    let mut last_report = start;
    loop {
        hub.pump()?;
        let still = missing(hub);
        if still.is_empty() {
            return Ok(());
        }
        let waited = start.elapsed();
        if waited.as_secs_f64() > expected.join_timeout_s {
            anyhow::bail!(
                "only {} joined within {:.0} s; see the logs in {}",
                still.join(" and "),
                expected.join_timeout_s,
                run_dir.join("logs").display()
            );
        }
        if last_report.elapsed() >= evolver::hub::WAIT_REPORT_EVERY {
            tracing::info!("waiting {:.0} s for the run's processes to join: {} so far", waited.as_secs_f64(), still.join(", "));
            last_report = std::time::Instant::now();
        }
        hub.wait(std::time::Duration::from_millis(50));
    }
}

#[derive(Args)]
struct BenchArgs {
    /// Archive sizes to measure, comma separated.
    #[arg(long, value_delimiter = ',', default_values_t = [1_000, 10_000, 100_000])]
    sizes: Vec<usize>,
    /// BC layouts to measure (repeat the flag); both when omitted.
    #[arg(long, value_enum)]
    layout: Vec<Layout>,
    /// Novelty queries per timed batch, and points per insert (one generation).
    #[arg(long, default_value_t = 60, value_parser = shared::cli::count)]
    queries: usize,
    /// Timed query batches per size; the median is reported.
    #[arg(long, default_value_t = 21, value_parser = shared::cli::count)]
    repetitions: usize,
    /// Generations inserted in the insert benchmark.
    #[arg(long, default_value_t = 500, value_parser = shared::cli::count)]
    generations: usize,
    /// Side of the square the BCs fall in (a 5x5 maze of 8-unit cells is 40 across).
    #[arg(long, default_value_t = 40.0, value_parser = shared::cli::positive)]
    side: f64,
    /// Seed of the random BCs.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

#[derive(Args)]
struct InitArgs {
    /// The run directory to create (must not hold a config.toml yet).
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
    /// Environment: ant-maze, ant-push or ant-fall.
    #[arg(long, value_parser = shared::cli::env_name)]
    env: EnvName,
    /// Search method: ns-ga, ns-rl (NS-GA + the RL step), ns-es or ns-lc.
    #[arg(long, default_value = "ns-rl", value_parser = parse_algo)]
    algo: Algo,
    /// Hyperparameter preset: paper (the paper's text), authors-code (their published code) or nsrl+ (beyond the paper; NS-RL and NS-GA).
    #[arg(long, default_value = "paper", value_parser = parse_preset)]
    preset: Preset,
    /// Seed of the whole run: initial population, GA draws, episode seeds.
    #[arg(long, default_value_t = 1)]
    seed: u64,
    /// Generations at most.
    #[arg(long, default_value_t = DEFAULT_GENERATIONS, value_parser = shared::cli::count_u32)]
    generations: u32,
    /// Success when the final distance to the goal is below this.
    #[arg(long, default_value_t = shared::env::DEFAULT_SUCCESS_THRESHOLD, value_parser = shared::cli::positive)]
    success_threshold: f64,
    /// Keep going after the goal is reached, until --generations.
    #[arg(long)]
    no_stop_at_goal: bool,
    /// The run's id (8 hex digits); random when omitted.
    #[arg(long)]
    run_id: Option<String>,
    /// Override any config field, e.g. --set ga.population=10 (repeatable).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Sims the caller will start: refused (before anything is written) above transport.max_sims.
    #[arg(long, value_parser = shared::cli::count)]
    sims: Option<usize>,
    /// Learners the caller will start: refused above transport.max_learners.
    #[arg(long)]
    learners: Option<usize>,
    /// Learners that will join from other machines (run.sh --remote-learners): they
    /// take ids from the same room as --learners.
    #[arg(long, requires = "learners")]
    remote_learners: Option<usize>,
}


fn parse_algo(s: &str) -> Result<Algo, String> {
    s.parse()
}

fn parse_preset(s: &str) -> Result<Preset, String> {
    s.parse().map_err(|e: shared::config::UnknownPreset| e.to_string())
}




/// Writes config.toml and iceoryx2.toml, and clears what a crashed run with the
/// same id left in shared memory.
fn init(args: InitArgs) -> anyhow::Result<()> {
    let run_id = match &args.run_id {
        Some(hex) => RunId::parse(hex).map_err(|e| shared::cli::bad_input(format!("--run-id: {e}")))?,
        None => RunId::random(),
    };
    let config = NewRun {
        env: args.env,
        algo: args.algo,
        preset: args.preset,
        seed: args.seed,
        generations: args.generations,
        success_threshold: args.success_threshold,
        stop_at_goal: !args.no_stop_at_goal,
        overrides: &args.overrides,
    }
    .config(run_id)?;
    let learners = args.learners.map(|n| {
        let remote = args.remote_learners.unwrap_or(0);
        let asked = if remote == 0 { format!("--learners {n} is") } else { format!("--learners {n} and --remote-learners {remote} are") };
        (n + remote, asked)
    });
    let room = [
        (args.sims.map(|n| (n, format!("--sims {n} is"))), "transport.max_sims", config.transport.max_sims),
        (learners, "transport.max_learners", config.transport.max_learners),
    ];
    for (wanted, key, max) in room {
        if let Some((_, asked)) = wanted.filter(|&(n, _)| n > max) {
            return Err(shared::cli::bad_input(format!("{asked} more than the run has room for: {key} = {max}")));
        }
    }
    if args.run_dir.join(shared::config::CONFIG_FILE).exists() {
        return Err(shared::cli::bad_input(format!("{} already holds a run (config.toml exists); pick a new --run-dir", args.run_dir.display())));
    }
    evolver::run_dir::create_run_dir(&args.run_dir)?;
    // iceoryx2.toml first: it refuses an unsafe user root before config.toml marks the directory as taken.
    transport::write_iceoryx_config(&args.run_dir, run_id)?;
    config.save(&args.run_dir)?;
    let iox = transport::load_iceoryx_config(&args.run_dir)?;
    let cleaned = transport::cleanup_dead_nodes(iox)?;
    if cleaned > 0 {
        tracing::info!("cleaned {cleaned} dead node(s) of an earlier run with id {}", run_id.hex());
    }
    println!("{}", run_id.hex());
    Ok(())
}

/// Runs the search of an initialised run directory.
fn run_search(run_dir: &std::path::Path, resume: bool, expected: Expected) -> anyhow::Result<()> {
    let config = RunConfig::load(run_dir)?;
    let run_id = config.run.run_id()?;
    // Held until the process ends: one evolver per run directory.
    let _owner = evolver::run_dir::RunLock::acquire(run_dir)?;
    // Read the checkpoint before joining the run, so a bad one fails before anyone waits on us.
    let checkpoint = if resume { Some(LoadedCheckpoint::load_to_resume(run_dir)?) } else { None };
    if !resume && LoadedCheckpoint::exists(run_dir) {
        return Err(shared::cli::bad_input(format!("{} has already run (checkpoint.json exists); continue it with --resume", run_dir.display())));
    }
    let iox = transport::load_iceoryx_config(run_dir)?;
    let node = transport::create_node(iox, "evolver")?;
    let mut hub = Hub::new(Endpoint::new(node, config.transport.clone()), run_id.0)?;
    let mut sims = SimPool::new(&hub, shared::slab::env_code(config.run.env))?;
    let mut learners = LearnerPool::new(&hub)?;
    let mut log = match &checkpoint {
        Some(c) => {
            let p = &c.progress;
            sims.resume(p.next_sim_job, p.episodes, p.env_steps);
            learners.set_next_job_id(p.next_learn_job);
            RunLog::open_resumed(run_dir, p.metrics_lines, p.archive_rows)?
        }
        None => RunLog::open(run_dir)?,
    };
    tracing::info!(
        "run {} in {}: {} {} on {}, preset {}, seed {}{}",
        run_id.hex(),
        run_dir.display(),
        config.run.algo.as_str(),
        if config.run.stop_at_goal { "to the goal" } else { "for all generations" },
        config.run.env,
        config.run.preset,
        config.run.seed,
        match &checkpoint {
            Some(c) => format!(", resumed at generation {}", c.progress.generation),
            None => String::new(),
        },
    );
    let mut search = Search { cfg: &config, hub: &mut hub, sims: &mut sims, learners: &mut learners, log: &mut log };
    let result = evolver::search::run(&mut search, checkpoint.as_ref(), |hub| wait_for_expected(hub, expected, run_dir));
    match result {
        Ok(outcome) => {
            println!(
                "{}",
                serde_json::json!({
                    "run_id": run_id.hex(),
                    "generations": outcome.generations,
                    "episodes": outcome.episodes,
                    "reached": outcome.reached,
                    "best_goal_distance": outcome.best_goal_distance,
                    "wall_s": outcome.wall_s,
                })
            );
            Ok(())
        }
        Err(e) => {
            // Tell sims and learners to leave instead of waiting for a silent evolver.
            let _ = hub.finish(RunState::Aborted);
            Err(e)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Init(args) => init(args)?,
        Command::Run { run_dir, resume, expect } => run_search(&run_dir, resume, expect)?,
        Command::Extend { run_dir, generations } => {
            let before = evolver::run_dir::set_budget(&run_dir, generations)?;
            if before != generations {
                tracing::info!("{}: generation budget {before} -> {generations}", run_dir.display());
            }
        }
        Command::Feed { run_dir, seconds, sims } => evolver::feed::run(&run_dir, seconds, sims)?,
        Command::Cleanup { stale: true, .. } => {
            for domain in transport::sweep_stale_runs()? {
                tracing::info!("removed the shared memory left by crashed {domain}");
            }
        }
        Command::Cleanup { run_dir: Some(run_dir), .. } => {
            let config = shared::config::RunConfig::load(&run_dir)?;
            let iox = transport::load_iceoryx_config(&run_dir)?;
            let removed = transport::remove_run_leftovers(iox, config.run.run_id()?)?;
            tracing::info!("run {}: removed {removed} leftover file(s) from /dev/shm", config.run.run_id);
        }
        Command::Cleanup { run_dir: None, stale: false } => unreachable!("clap requires one"),
        Command::Bench(args) => {
            let layouts = if args.layout.is_empty() { vec![Layout::Uniform, Layout::Clustered] } else { args.layout };
            for layout in layouts {
                for &archive_size in &args.sizes {
                    let settings = BenchSettings {
                        archive_size,
                        layout,
                        queries: args.queries,
                        repetitions: args.repetitions,
                        insert_generations: args.generations,
                        side: args.side,
                        seed: args.seed,
                    };
                    let q = bench::queries(&settings)?;
                    println!("{}", serde_json::to_string(&q).context("serialise bench result")?);
                    let i = bench::inserts(&settings)?;
                    println!("{}", serde_json::to_string(&i).context("serialise bench result")?);
                }
            }
        }
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("evolver") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.is::<Interrupted>() => {
            tracing::warn!("evolver: {e:#}; the logs in the run directory are complete up to the last generation");
            ExitCode::from(130)
        }
        Err(e) => shared::cli::fail(&e),
    }
}
