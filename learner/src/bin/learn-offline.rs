//! `learn-offline`: trains NS-RL's learner from a recording instead of a live run.
//!
//! The same DDPG as live (`learner::Ddpg`, with the recording's own DDPG settings
//! from its config.toml unless --preset says otherwise): every recorded episode of
//! the search goes into the replay buffer, as the live learner takes slabs, then
//! policies are improved towards a goal as in Algorithm 1, lines 15-24. The policies
//! are the recording's last population where it holds populations, else random
//! ones (N(0, 0.3^2), as the GA starts). Stats go to stdout as JSON lines; --save
//! writes the improved policies as raw f32 files that `sim-pool` can evaluate.
//!
//! Exit codes: 2 for bad input (flags, a recording that is missing, damaged or holds
//! nothing to learn from), 1 for a failure while running (torch, writing --save).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use learner::device::{self, DeviceChoice, TorchSettings, DEFAULT_THREADS};
use learner::Ddpg;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use shared::cli::{bad_input, OrBadInput};
use shared::config::{overrides, DdpgConfig, Preset, RunConfig};
use shared::env::{EnvName, EPISODE_STEPS};
use shared::policy::Policy;
use shared::recording::{Entry, Recording};
use shared::slab::JobKind;

#[derive(Parser, Debug)]
#[command(name = "learn-offline", version, about = "Trains NS-RL's DDPG learner from a recording and improves policies towards a goal")]
struct Cli {
    /// The recording (RUN_DIR/recording.mcap).
    recording: PathBuf,
    /// Goal (x, y) of the improvement. Default: the maze's goal.
    #[arg(long, value_name = "X,Y", value_parser = parse_goal, allow_hyphen_values = true)]
    goal: Option<[f32; 2]>,
    /// How many policies to improve.
    #[arg(long, default_value_t = 3, value_parser = shared::cli::count)]
    policies: usize,
    /// DDPG updates per policy (default: the config's steps_per_improvement, M = 100).
    #[arg(long, value_parser = shared::cli::count)]
    steps: Option<usize>,
    /// Use this preset's DDPG settings instead of the recording's config.toml.
    #[arg(long)]
    preset: Option<Preset>,
    /// Change a DDPG setting of the recording's config (or of --preset's), as
    /// `launch/run.sh --set` does: e.g. `--set ddpg.critic_lr=1e-3`; repeatable.
    #[arg(long = "set", value_name = "ddpg.KEY=VALUE")]
    overrides: Vec<String>,
    /// Use at most this many recorded episodes (the first ones).
    #[arg(long, value_parser = shared::cli::count)]
    max_episodes: Option<usize>,
    /// Seed of the critic's initialisation, replay sampling and random policies.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Write each improved policy to DIR/improved-N.f32 (raw little-endian f32).
    #[arg(long, value_name = "DIR")]
    save: Option<PathBuf>,
    /// Torch device: auto (CUDA when usable), cpu or cuda.
    #[arg(long, default_value_t = DeviceChoice::Auto)]
    device: DeviceChoice,
    /// Torch intra-op threads.
    #[arg(long, default_value_t = DEFAULT_THREADS, value_parser = shared::cli::count)]
    threads: usize,
}

fn parse_goal(s: &str) -> Result<[f32; 2], String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    match parts.as_slice() {
        [x, y] => match (x.parse::<f32>(), y.parse::<f32>()) {
            (Ok(x), Ok(y)) if x.is_finite() && y.is_finite() => Ok([x, y]),
            _ => Err(format!("expected two numbers X,Y, got {s:?}")),
        },
        _ => Err(format!("expected X,Y, got {s:?}")),
    }
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("learn-offline") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    match run(&cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}

/// `--set ddpg.KEY=VALUE` over `config`, typed and range-checked as a run's `--set`
/// is, within the recording's run config (`run`); any other section is refused
/// (this tool runs only the DDPG).
fn with_overrides(config: DdpgConfig, run: Option<&RunConfig>, overrides: &[String]) -> anyhow::Result<DdpgConfig> {
    if overrides.is_empty() {
        return Ok(config);
    }
    if let Some(other) = overrides.iter().find(|o| !o.trim_start().starts_with("ddpg.")) {
        return Err(bad_input(format!("--set {other}: learn-offline takes only ddpg.* settings")));
    }
    let Some(run) = run else {
        return Err(bad_input("--set needs the recording's config.toml, and this recording carries none"));
    };
    let run = overrides::apply(&RunConfig { ddpg: config, ..run.clone() }, overrides)?;
    run.ddpg.validate()?;
    Ok(run.ddpg)
}

/// A policy to improve and where it came from.
struct Candidate {
    source: String,
    policy_id: Option<u64>,
    params: Vec<f32>,
}

fn run(cli: &Cli) -> anyhow::Result<()> {
    let rec = Recording::open(&cli.recording).or_bad_input()?;
    if !rec.is_complete() {
        tracing::warn!("learn-offline: {} was not closed (its recorder was killed?): using it up to its last finished chunk", cli.recording.display());
    }
    let info = rec.run_info();
    let run_config = info
        .as_ref()
        .and_then(|i| i.config())
        .transpose()
        .with_context(|| format!("{}: the recording's run configuration", cli.recording.display()))
        .or_bad_input()?;
    let config: DdpgConfig = match (cli.preset, &run_config) {
        (Some(p), _) => DdpgConfig::preset(p),
        (None, Some(cfg)) => cfg.ddpg.clone(),
        (None, None) => return Err(bad_input(format!("{} carries no config.toml: say which DDPG settings to use with --preset", cli.recording.display()))),
    };
    let config = with_overrides(config, run_config.as_ref(), &cli.overrides)?;
    let env = match (&run_config, &info) {
        (Some(cfg), _) => Some(cfg.run.env_spec()),
        (None, Some(i)) => i.env.parse::<EnvName>().ok().map(EnvName::spec),
        (None, None) => None,
    };
    let goal = match (cli.goal, &env) {
        (Some(g), _) => g,
        (None, Some(spec)) => [spec.goal[0] as f32, spec.goal[1] as f32],
        (None, None) => return Err(bad_input(format!("{} does not say which maze it is: give the goal with --goal X,Y", cli.recording.display()))),
    };
    let steps = cli.steps.unwrap_or(config.steps_per_improvement);
    let device = TorchSettings { device: cli.device, threads: cli.threads }.apply()?;
    let mut ddpg = Ddpg::new(config, device, cli.seed)?;

    // The replay: every episode the run's live learners took (the search's, and what
    // a replay tool published into the run), in the order it was recorded.
    let start = Instant::now();
    let mut episodes = 0usize;
    let mut last_population = None;
    for entry in rec.entries() {
        match entry.or_bad_input()? {
            Entry::Slab(s) if cli.max_episodes.is_none_or(|m| episodes < m) => {
                let kind = JobKind::from_u32(s.slab.header.job_kind);
                if !matches!(kind, Some(JobKind::Population | JobKind::Improved | JobKind::Replayed)) {
                    continue;
                }
                let steps = s.slab.transitions().min(EPISODE_STEPS);
                ddpg.push_episode(&s.slab.obs[..=steps], &s.slab.act[..steps])?;
                episodes += 1;
            }
            Entry::Population(p) => last_population = Some(p),
            _ => {}
        }
    }
    if episodes == 0 {
        return Err(bad_input(format!("{} holds no episode to learn from (population, improved or replayed slabs)", cli.recording.display())));
    }
    println!(
        "{}",
        json!({
            "event": "replay",
            "recording": cli.recording.display().to_string(),
            "run_id": info.as_ref().map(|i| i.run_id.clone()),
            "episodes": episodes,
            "transitions": ddpg.replay().len(),
            "device": device::device_name(device),
            "seconds": start.elapsed().as_secs_f64(),
        })
    );

    let candidates = candidates(cli, last_population);
    if let Some(dir) = &cli.save {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    for (i, c) in candidates.iter().enumerate() {
        let t = Instant::now();
        let (improved, stats) = ddpg.improve(&c.params, goal, steps)?;
        let change = c.params.iter().zip(&improved).map(|(a, b)| (a - b) as f64 * (a - b) as f64).sum::<f64>().sqrt();
        let saved = match &cli.save {
            Some(dir) => Some(save(dir, i, improved)?),
            None => None,
        };
        println!(
            "{}",
            json!({
                "event": "improve",
                "index": i,
                "source": c.source,
                "policy_id": c.policy_id,
                "goal": goal,
                "steps": steps,
                "critic_loss": stats.critic_loss,
                "actor_loss": stats.actor_loss,
                "mean_q": stats.mean_q,
                "updates": stats.updates,
                "param_change_l2": change,
                "replay_transitions": ddpg.replay().len(),
                "saved": saved,
                "seconds": t.elapsed().as_secs_f64(),
            })
        );
    }
    println!("{}", json!({ "event": "done", "improved": candidates.len(), "seconds": start.elapsed().as_secs_f64() }));
    Ok(())
}

/// The recording's last population (its first --policies members), else random policies.
fn candidates(cli: &Cli, population: Option<shared::recording::RecordedPopulation>) -> Vec<Candidate> {
    match population {
        Some(p) if !p.members.is_empty() => p
            .members
            .iter()
            .take(cli.policies)
            .enumerate()
            .map(|(i, m)| Candidate {
                source: format!("population of generation {}, member {i}", p.generation),
                policy_id: Some(m.policy_id),
                params: m.params.to_vec(),
            })
            .collect(),
        _ => {
            let mut rng = ChaCha8Rng::seed_from_u64(cli.seed ^ 0x5eed);
            (0..cli.policies)
                .map(|i| Candidate { source: format!("random policy {i} (the recording has no populations)"), policy_id: None, params: Policy::random(&mut rng).params().to_vec() })
                .collect()
        }
    }
}

fn save(dir: &Path, index: usize, params: Vec<f32>) -> anyhow::Result<String> {
    let path = dir.join(format!("improved-{index}.f32"));
    let policy = Policy::from_params(params)?;
    std::fs::write(&path, policy.to_le_bytes()).with_context(|| format!("cannot write {}", path.display()))?;
    Ok(path.display().to_string())
}
