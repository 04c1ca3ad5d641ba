//! `learner`: the DDPG learner's command line: the learner process of a run
//! (`serve`), benchmarks and environment facts.

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use learner::bench;
use learner::serve::Learner;
use shared::cli::OrBadInput;
use shared::config::{DdpgConfig, Preset};
use learner::device::{self, DeviceChoice, TorchSettings, DEFAULT_THREADS};

/// Seed of the benchmark's random replay, policy and critic.
const BENCH_SEED: u64 = 0;

#[derive(Parser, Debug)]
#[command(name = "learner", version, about = "NS-RL's goal-conditioned DDPG learner (tch)")]
// A missing subcommand is bad input like any other (one line, exit 2), not a help page.
#[command(arg_required_else_help = false)]
struct Cli {
    /// Torch device: auto (CUDA when usable), cpu or cuda.
    #[arg(long, global = true, default_value_t = DeviceChoice::Auto)]
    device: DeviceChoice,
    /// Torch intra-op threads (1 is fastest for these small networks).
    #[arg(long, global = true, default_value_t = DEFAULT_THREADS, value_parser = shared::cli::count)]
    threads: usize,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Updates per second of the learner's path vs a bare tch loop, one JSON line per
    /// replay size and batch size.
    Bench {
        /// Timed seconds per replay size and batch size (both sides together).
        #[arg(long, default_value_t = 5.0, value_parser = shared::cli::positive)]
        seconds: f64,
        /// Batch sizes to measure.
        #[arg(long, value_delimiter = ',', default_values_t = [32, 256], value_parser = shared::cli::count)]
        batch: Vec<usize>,
        /// Replay sizes (transitions) to sample from, each filled with random episodes first.
        #[arg(long, value_delimiter = ',', default_values_t = bench::DEFAULT_REPLAY_SIZES, value_parser = shared::cli::count)]
        replay: Vec<usize>,
        /// Rounds per line, the order of the two sides alternating; their spread is reported.
        #[arg(long, default_value_t = bench::DEFAULT_ROUNDS, value_parser = shared::cli::count)]
        rounds: usize,
        /// Hyperparameter preset (the batch size is replaced by --batch).
        #[arg(long, default_value_t = Preset::Paper)]
        preset: Preset,
    },
    /// Prints tch/libtorch versions, CUDA availability, the device auto picks and the thread count as JSON.
    Info,
    /// Join a run as one learner process: keep its replay, answer its improvement jobs.
    /// Prints one JSON summary line when it stops.
    Serve {
        /// The run directory (holds config.toml and iceoryx2.toml).
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// This learner's id within the run; defaults to the process id.
        #[arg(long)]
        learner_id: Option<u32>,
    },
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("learner") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}

fn run(cli: Cli) -> anyhow::Result<()> {
    let settings = TorchSettings { device: cli.device, threads: cli.threads };
    match cli.command {
        Command::Bench { seconds, batch, replay, rounds, preset } => {
            let device = settings.apply().or_bad_input()?;
            let config = DdpgConfig::preset(preset);
            let setups: Vec<bench::BenchSetup> =
                replay.iter().flat_map(|&replay| batch.iter().map(move |&batch| bench::BenchSetup { batch, replay, seconds, rounds })).collect();
            // Every size is checked before the first one runs.
            for setup in &setups {
                bench::config_for(&config, setup)
                    .map_err(|e| shared::cli::bad_input(format!("--replay {} --batch {}: {e}", setup.replay, setup.batch)))?;
            }
            for setup in setups {
                println!("{}", serde_json::to_string(&bench::run(&config, setup, device, BENCH_SEED)?)?);
            }
        }
        Command::Info => {
            // Info reports the facts even where the chosen device is unusable.
            let device = settings.apply();
            let cuda_backend = match device::load_cuda_backend() {
                Ok(()) => "loaded".to_string(),
                Err(why) => why,
            };
            let info = serde_json::json!({
                "tch_version": option_env!("LEARNER_TCH_VERSION"),
                "libtorch_version": option_env!("LEARNER_LIBTORCH_VERSION"),
                "cuda_available": device::cuda_available(),
                "cuda_device_count": if device::cuda_available() { tch::Cuda::device_count() } else { 0 },
                "cuda_backend": cuda_backend,
                "auto_device": device::device_name(DeviceChoice::Auto.resolve()?),
                "device": match &device { Ok(d) => serde_json::json!(device::device_name(*d)), Err(e) => serde_json::json!(e.to_string()) },
                "threads": tch::get_num_threads(),
            });
            println!("{info}");
        }
        Command::Serve { run_dir, learner_id } => {
            let id = learner_id.unwrap_or_else(std::process::id);
            // --device and --threads are the user's: a device that is not usable here is bad input.
            let device = settings.apply().or_bad_input()?;
            let mut learner = Learner::join(&run_dir, id, device)?;
            tracing::info!(
                "learner {id}: joined run {:08x} on {} with {} torch thread(s), replay capacity {} ({:?})",
                learner.run_id(),
                device::device_name(device),
                tch::get_num_threads(),
                learner.ddpg().replay().capacity(),
                learner.ddpg().replay().kind(),
            );
            let served = learner.serve();
            let summary = learner.summary(served.as_ref().ok().copied());
            // The summary also goes out when the learner stops on an error.
            println!("{}", serde_json::to_string(&summary)?);
            let exit = served?;
            tracing::info!("learner {id}: {exit:?}");
        }
    }
    Ok(())
}
