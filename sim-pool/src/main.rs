//! `sim-pool`: the simulator process and its tools.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Args, Parser, Subcommand};
use shared::env::{EnvName, DEFAULT_SUCCESS_THRESHOLD};
use shared::cli::bad_input;
use shared::config::{Algo, Field, Mutation, RunConfig, MUTATION_SCALE};
use shared::recording::Recording;
use shared::policy::Policy;
use sim_pool::{bc_spread, bench, mjcf, rollout, scene, worker};

#[derive(Parser)]
#[command(name = "sim-pool", version, about = "MuJoCo Ant environments for nsrl: build, roll out, benchmark, show a run in Foxglove.")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Print an env's MuJoCo model XML (open it in MuJoCo's viewer with `simulate FILE`).
    Mjcf {
        #[command(flatten)]
        env: EnvArg,
    },
    /// Run one episode and write its trajectory as CSV.
    Rollout(RolloutArgs),
    /// Measure the env + policy path against a bare mj_step loop; prints JSON lines.
    Bench(BenchArgs),
    /// Join a run as one simulator process and evaluate the jobs it is given.
    Serve(ServeArgs),
    /// Write a run's recordings as a Foxglove scene (MCAP, Foxglove's own schemas):
    /// the maze, every episode's torso path, each generation's best episode as the
    /// whole ant, the generation summaries. Prints a JSON line of what it wrote.
    Scene(SceneArgs),
    /// How much of a recorded NS-GA / NS-RL population's behaviour is its policies':
    /// their BCs under several reset draws, and their mutants' under the parent's draw.
    /// Prints a JSON line (docs/reference.md#bc-spread).
    BcSpread(BcSpreadArgs),
}

#[derive(Args)]
struct BcSpreadArgs {
    /// An NS-GA or NS-RL run directory with its recording: config.toml gives the env
    /// and the GA's mutation, the recording the population.
    #[arg(long, value_name = "RUN_DIR")]
    run_dir: PathBuf,
    /// The recorded generation whose population is measured (default: the last one).
    #[arg(long)]
    generation: Option<u32>,
    /// How many of its members, the first ones (at least 2).
    #[arg(long, default_value_t = 20, value_parser = shared::cli::count)]
    policies: usize,
    /// Reset draws per policy (at least 2).
    #[arg(long, default_value_t = 4, value_parser = shared::cli::count)]
    resets: usize,
    /// Mutants per policy, each rolled out under its parent's first reset draw.
    #[arg(long, default_value_t = 4)]
    mutants: usize,
    /// The mutation's std (multiplicative) or sigma (additive) in place of the run's.
    #[arg(long, value_name = "X")]
    mutation_std: Option<f64>,
    /// Seeds the reset draws and the mutations.
    #[arg(long, default_value_t = 1)]
    seed: u64,
}

#[derive(Args)]
struct SceneArgs {
    /// A run directory (all its recordings, oldest first: a resumed run has one per
    /// start) or one recording file; repeat to give a run's files in order.
    #[arg(long, value_name = "RUN_DIR|FILE", required = true)]
    recording: Vec<PathBuf>,
    /// The scene file to write (replaced if it exists).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Also draw a top-down PNG preview from the written scene's messages: the maze,
    /// the last generation's paths and its best episode's ant at its last step.
    #[arg(long, value_name = "PNG")]
    preview: Option<PathBuf>,
}

#[derive(Args)]
struct ServeArgs {
    /// The run directory (holds config.toml and iceoryx2.toml).
    #[arg(long, value_name = "DIR")]
    run_dir: PathBuf,
    /// This sim's id within the run, below its transport.max_sims (launch/run.sh
    /// numbers its sims 0..N); defaults to the process id.
    #[arg(long)]
    sim_id: Option<u32>,
}

#[derive(Args)]
struct EnvArg {
    /// Environment: ant-maze, ant-push or ant-fall.
    #[arg(long, value_parser = shared::cli::env_name)]
    env: EnvName,
}

#[derive(Args)]
#[command(group = clap::ArgGroup::new("controller").required(true).args(["random", "policy"]))]
struct RolloutArgs {
    #[command(flatten)]
    env: EnvArg,
    /// Episode seed: reset noise (and random actions) come from it.
    #[arg(long)]
    seed: u64,
    /// Uniform random actions in [-30, 30]^8, drawn from the seed.
    #[arg(long)]
    random: bool,
    /// Policy file: 6664 raw little-endian f32 (26656 bytes), or safetensors with one
    /// F32 tensor `policy` [6664] or tensors w1 [30,64] b1 [64] w2 [64,64] b2 [64] w3 [64,8] b3 [8].
    #[arg(long, value_name = "FILE")]
    policy: Option<PathBuf>,
    /// Output CSV: header t,obs_0..obs_29,act_0..act_7; 501 rows, the last with empty actions.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Success when the final distance to the goal is below this.
    #[arg(long, default_value_t = DEFAULT_SUCCESS_THRESHOLD, value_parser = shared::cli::positive)]
    success_threshold: f64,
}

#[derive(Args)]
struct BenchArgs {
    /// Environments to measure (repeat the flag); all three when omitted (ant-maze with --pipeline).
    #[arg(long, value_parser = shared::cli::env_name)]
    env: Vec<EnvName>,
    /// Seconds of measurement per env (split between the rounds, both paths together),
    /// or per phase of each round with --pipeline.
    #[arg(long, default_value_t = 10.0, value_parser = shared::cli::positive)]
    seconds: f64,
    /// Measure the whole pipeline (sims -> slabs -> evolver) against the same sims without IPC.
    #[arg(long, conflicts_with = "local")]
    pipeline: bool,
    /// Sim processes for --pipeline (default: the number of cores).
    #[arg(long, value_parser = shared::cli::count)]
    sims: Option<usize>,
    /// Rounds, the order of the two sides alternating; their spread is reported
    /// (default 5, or 3 with --pipeline).
    #[arg(long, value_parser = shared::cli::count)]
    rounds: Option<usize>,
    /// One process's no-IPC share of --pipeline (internal).
    #[arg(long, hide = true)]
    local: bool,
    /// Seed of --local's episodes (internal).
    #[arg(long, hide = true, default_value_t = 0)]
    seed: u64,
    /// --local runs jobs first-job, first-job + job-stride, ... (internal).
    #[arg(long, hide = true, default_value_t = 0)]
    first_job: u64,
    #[arg(long, hide = true, default_value_t = 1, value_parser = clap::value_parser!(u64).range(1..))]
    job_stride: u64,
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Mjcf { env } => print!("{}", mjcf::model_xml(&env.env.spec())),
        Command::Rollout(args) => {
            // Refused before the episode runs; a write that fails later is a runtime failure.
            let out_dir = args.out.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
            if !out_dir.is_dir() {
                return Err(bad_input(format!("--out {}: no directory {}", args.out.display(), out_dir.display())));
            }
            let controller = match &args.policy {
                Some(path) => rollout::Controller::Policy(Policy::load(path)?),
                None => rollout::Controller::Random,
            };
            let spec = args.env.env.spec().with_success_threshold(args.success_threshold);
            let traj = rollout::rollout(spec, args.seed, &controller)?;
            rollout::write_csv_file(&args.out, &traj)?;
            tracing::info!(
                "final torso ({:.3}, {:.3}, {:.3}), distance to goal {:.3}, success {}",
                traj.end.torso[0], traj.end.torso[1], traj.end.torso[2], traj.end.goal_distance, traj.end.success
            );
        }
        Command::Serve(args) => {
            if let Some(id) = args.sim_id {
                let max_sims = RunConfig::load(&args.run_dir)?.transport.max_sims;
                if id as usize >= max_sims {
                    return Err(bad_input(format!("--sim-id {id} is out of range: 0..={} (transport.max_sims = {max_sims})", max_sims - 1)));
                }
            }
            let sim_id = args.sim_id.unwrap_or_else(std::process::id);
            let mut worker = worker::SimWorker::join(&args.run_dir, sim_id)?;
            let exit = worker.serve()?;
            tracing::info!("sim {sim_id}: {exit:?}, {} job(s) refused", worker.refused_jobs());
        }
        Command::Scene(args) => {
            if let Some(png) = &args.preview {
                let dir = png.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or(std::path::Path::new("."));
                if !dir.is_dir() {
                    return Err(bad_input(format!("--preview {}: no directory {}", png.display(), dir.display())));
                }
            }
            let files = scene::recording_files(&args.recording)?;
            let summary = scene::export(&files, &args.out)?;
            tracing::info!(
                "scene: {}: {} generation(s), {} path(s) ({} population, {} improved), {} best episode(s) as the ant",
                summary.out, summary.generations, summary.episodes, summary.population_paths, summary.improved_paths, summary.best_episodes
            );
            print_line(&summary)?;
            if let Some(png) = &args.preview {
                print_line(&scene::preview::draw(&args.out, png)?)?;
            }
        }
        Command::BcSpread(args) => print_line(&bc_spread_of(&args)?)?,
        Command::Bench(args) if args.local => {
            let env = args.env.first().copied().unwrap_or(EnvName::AntMaze);
            let share = bench::JobShare { seed: args.seed, first: args.first_job, stride: args.job_stride };
            println!("{}", serde_json::to_string(&bench::local(env.spec(), args.seconds, share)?)?);
        }
        Command::Bench(args) if args.pipeline => {
            let sims = args.sims.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |n| n.get()));
            let rounds = args.rounds.unwrap_or(bench::PIPELINE_ROUNDS);
            let envs = if args.env.is_empty() { vec![EnvName::AntMaze] } else { args.env };
            for env in envs {
                let summary = bench::pipeline(env, args.seconds, sims, rounds, print_line)?;
                print_line(&summary)?;
            }
        }
        Command::Bench(args) => {
            let envs = if args.env.is_empty() { EnvName::ALL.to_vec() } else { args.env };
            for env in envs {
                print_line(&bench::physics(env.spec(), args.seconds, args.rounds.unwrap_or(bench::PHYSICS_ROUNDS))?)?;
            }
        }
    }
    Ok(())
}

fn bc_spread_of(args: &BcSpreadArgs) -> anyhow::Result<bc_spread::Spread> {
    let cfg = RunConfig::load(&args.run_dir)?;
    if !matches!(cfg.run.algo, Algo::NsGa | Algo::NsRl) {
        return Err(bad_input(format!("{}: bc-spread measures the GA's mutation, and this run is {}", args.run_dir.display(), cfg.run.algo.as_str())));
    }
    if args.policies < 2 || args.resets < 2 {
        return Err(bad_input(format!("--policies and --resets must be at least 2 (got {} and {})", args.policies, args.resets)));
    }
    let mut mutation = cfg.ga.mutation.clone();
    if let Some(x) = args.mutation_std {
        Field::new("--mutation-std", x, MUTATION_SCALE).check()?;
        match &mut mutation {
            Mutation::Multiplicative { std, .. } => *std = x,
            Mutation::Additive { sigma } => *sigma = x,
        }
    }
    let files = scene::recording_files(std::slice::from_ref(&args.run_dir))?;
    // The last recording that holds the generation (a resumed run has several).
    let mut found = None;
    for file in files.iter().rev() {
        let rec = Recording::open(file)?;
        for population in rec.populations() {
            let population = population?;
            if args.generation.is_none_or(|g| g == population.generation) {
                found = Some(population);
            }
        }
        if found.is_some() {
            break;
        }
    }
    let what = args.generation.map_or("any population".to_string(), |g| format!("generation {g}'s population"));
    let population = found.ok_or_else(|| bad_input(format!("{} holds no recording of {what}", args.run_dir.display())))?;
    if population.members.len() < args.policies {
        return Err(bad_input(format!("--policies {}: generation {} recorded {} members", args.policies, population.generation, population.members.len())));
    }
    let policies = population.members[..args.policies].iter().map(|m| Policy::from_params(m.params.to_vec())).collect::<anyhow::Result<_>>()?;
    let plan = bc_spread::SpreadPlan { generation: population.generation, policies, resets: args.resets, mutants: args.mutants, mutation, seed: args.seed };
    tracing::info!("bc-spread: generation {}, {} policies x {} resets + {} mutants each", population.generation, args.policies, args.resets, args.mutants);
    bc_spread::measure(cfg.run.env.spec(), &plan)
}

/// One JSON line of a benchmark's results.
fn print_line(line: &impl serde::Serialize) -> anyhow::Result<()> {
    println!("{}", serde_json::to_string(line).context("serialise bench result")?);
    Ok(())
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("sim-pool") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}
