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
//! --held-out N keeps the recording's last N population episodes out of the replay and,
//! after the improvements, checks the critic on them (docs/reference.md#value-check): Q of
//! each episode's steps against their discounted returns, as the critic is fitted to the
//! episode's own policy for --fit-steps updates ("value_check" lines, then their means).
//!
//! Exit codes: 2 for bad input (flags, a recording that is missing, damaged or holds
//! nothing to learn from), 1 for a failure while running (torch, writing --save).

use std::collections::{BTreeMap, HashMap, VecDeque};
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Parser;
use learner::device::{self, DeviceChoice, TorchSettings, DEFAULT_THREADS};
use learner::value_check::{self, ValueFit};
use learner::ddpg::ActorStates;
use learner::Ddpg;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use serde_json::json;
use shared::cli::{bad_input, OrBadInput};
use shared::config::{overrides, DdpgConfig, Preset, RunConfig};
use shared::env::{EnvName, ACT_DIM, EPISODE_STEPS, OBS_DIM};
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
    /// How many policies to improve (0: none, only the value check of --held-out).
    #[arg(long, default_value_t = 3)]
    policies: usize,
    /// DDPG updates towards the goal before the improvements, with the actor copied from
    /// the first candidate and then dropped, so the improvements start from a trained critic.
    #[arg(long, value_name = "UPDATES", default_value_t = 0)]
    warmup_steps: usize,
    /// Keep the recording's last N population episodes out of the replay and check the
    /// critic's values on them (see --fit-steps).
    #[arg(long, value_name = "N", default_value_t = 0)]
    held_out: usize,
    /// Critic-only updates that fit each held-out episode's own policy before its values
    /// are compared with its returns; reported at 0 and doubling up to this.
    #[arg(long, value_parser = shared::cli::count, requires = "held_out")]
    fit_steps: Option<usize>,
    /// DDPG updates per policy (default: the config's steps_per_improvement, M = 100).
    #[arg(long, value_parser = shared::cli::count)]
    steps: Option<usize>,
    /// Train each improved policy's actor at the states of its own recorded episode
    /// (its generation's), not at the critic's batch from the whole replay.
    #[arg(long)]
    own_states: bool,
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

/// Critic-only updates per held-out episode when --fit-steps is not given: the updates
/// of one NS-RL generation (k = 10 policies x M = 100).
const DEFAULT_FIT_STEPS: usize = 1000;

/// A recorded population episode, kept out of the replay while it may be held out.
struct Episode {
    obs: Vec<[f32; OBS_DIM]>,
    act: Vec<[f32; ACT_DIM]>,
    policy_id: u64,
    generation: u32,
    final_bc: [f32; 2],
}

/// A held-out episode with the weights of the policy that produced it.
struct HeldOut {
    episode: Episode,
    params: Vec<f32>,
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
    if cli.policies == 0 && cli.held_out == 0 {
        return Err(bad_input("--policies 0 leaves nothing to do without --held-out N"));
    }
    let steps = cli.steps.unwrap_or(config.steps_per_improvement);
    let device = TorchSettings { device: cli.device, threads: cli.threads }.apply()?;
    let mut ddpg = Ddpg::new(config, device, cli.seed)?;

    // The replay: every episode the run's live learners took (the search's, and what
    // a replay tool published into the run), in the order it was recorded.
    let start = Instant::now();
    let mut episodes = 0usize;
    let mut last_population = None;
    // The newest population episodes whose policies the recording holds; one pushed out
    // goes to the replay. An episode waits in `awaiting` for its generation's population,
    // which is recorded after the generation's episodes.
    let mut held_out: VecDeque<HeldOut> = VecDeque::with_capacity(cli.held_out + 1);
    let mut awaiting: Vec<Episode> = Vec::new();
    // The last two generations' population episodes' states by policy id, for --own-states.
    let mut own_states: BTreeMap<u32, HashMap<u64, Vec<[f32; OBS_DIM]>>> = BTreeMap::new();
    for entry in rec.entries() {
        match entry.or_bad_input()? {
            Entry::Slab(s) if cli.max_episodes.is_none_or(|m| episodes + held_out.len() + awaiting.len() < m) => {
                let kind = JobKind::from_u32(s.slab.header.job_kind);
                if !matches!(kind, Some(JobKind::Population | JobKind::Improved | JobKind::Replayed)) {
                    continue;
                }
                let steps = s.slab.transitions().min(EPISODE_STEPS);
                let (obs, act) = (&s.slab.obs[..=steps], &s.slab.act[..steps]);
                let h = &s.slab.header;
                if cli.own_states && kind == Some(JobKind::Population) {
                    own_states.entry(h.generation).or_default().insert(h.policy_id, obs[..steps].to_vec());
                    while own_states.len() > 2 {
                        own_states.pop_first();
                    }
                }
                if cli.held_out == 0 || kind != Some(JobKind::Population) {
                    ddpg.push_episode(obs, act)?;
                    episodes += 1;
                    continue;
                }
                awaiting.push(Episode { obs: obs.to_vec(), act: act.to_vec(), policy_id: h.policy_id, generation: h.generation, final_bc: h.final_bc });
            }
            Entry::Population(p) => {
                for episode in std::mem::take(&mut awaiting) {
                    if episode.generation > p.generation {
                        awaiting.push(episode);
                        continue;
                    }
                    let params = p.members.iter().find(|m| episode.generation == p.generation && m.policy_id == episode.policy_id);
                    let into_replay = match params {
                        Some(m) => {
                            held_out.push_back(HeldOut { episode, params: m.params.to_vec() });
                            (held_out.len() > cli.held_out).then(|| held_out.pop_front().expect("more than N held").episode)
                        }
                        None => Some(episode),
                    };
                    if let Some(e) = into_replay {
                        ddpg.push_episode(&e.obs, &e.act)?;
                        episodes += 1;
                    }
                }
                last_population = Some(p);
            }
            _ => {}
        }
    }
    if !awaiting.is_empty() {
        tracing::info!("learn-offline: {} population episodes of a generation with no recorded population (a run stopped within it?) go to the replay, not held out", awaiting.len());
    }
    for e in awaiting {
        ddpg.push_episode(&e.obs, &e.act)?;
        episodes += 1;
    }
    println!(
        "{}",
        json!({
            "event": "replay",
            "recording": cli.recording.display().to_string(),
            "run_id": info.as_ref().map(|i| i.run_id.clone()),
            "episodes": episodes,
            "held_out": held_out.len(),
            "transitions": ddpg.replay().len(),
            "device": device::device_name(device),
            "seconds": start.elapsed().as_secs_f64(),
        })
    );

    if cli.warmup_steps > 0 {
        // The first candidate trains the critic, then is dropped: the improvements start
        // from a critic as trained as a live run's after that many updates.
        let warmup = candidates(cli, last_population.as_ref(), 1).remove(0);
        let (_, stats) = ddpg.improve(&warmup.params, goal, cli.warmup_steps)?;
        println!("{}", json!({ "event": "warmup", "source": warmup.source, "goal": goal, "stats": stats }));
    }
    let candidates = candidates(cli, last_population.as_ref(), cli.policies);
    if let Some(dir) = &cli.save {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    }
    for (i, c) in candidates.iter().enumerate() {
        let t = Instant::now();
        let actor_states = match (cli.own_states, c.policy_id) {
            (false, _) => ActorStates::Replay,
            (true, id) => {
                let generation = last_population.as_ref().map(|p| p.generation);
                let states = generation.zip(id).and_then(|(g, id)| own_states.get(&g)?.get(&id));
                let states = states.ok_or_else(|| bad_input(format!("--own-states: the recording holds no episode of {}", c.source)))?;
                ActorStates::Own { states, seed: cli.seed ^ i as u64 }
            }
        };
        let (improved, stats) = ddpg.improve_at(&c.params, goal, steps, actor_states)?;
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
    let checked = value_check(&mut ddpg, cli, &held_out, goal)?;
    println!("{}", json!({ "event": "done", "improved": candidates.len(), "value_checked": checked, "seconds": start.elapsed().as_secs_f64() }));
    Ok(())
}

/// The value check of the held-out episodes (docs/reference.md#value-check): each from the
/// critic the improvements left, fitted to its own policy; one "value_check" line per
/// episode and report point, then one "value_check_mean" per point. Returns how many
/// episodes were checked.
fn value_check(ddpg: &mut Ddpg, cli: &Cli, held_out: &VecDeque<HeldOut>, goal: [f32; 2]) -> anyhow::Result<usize> {
    let points = value_check::report_points(cli.fit_steps.unwrap_or(DEFAULT_FIT_STEPS));
    let start = ddpg.state()?;
    let mut fits: Vec<Vec<ValueFit>> = vec![Vec::new(); points.len()];
    for (i, HeldOut { episode: h, params }) in held_out.iter().enumerate() {
        ddpg.restore(&start)?;
        ddpg.reseed_sampling(cli.seed ^ i as u64);
        let returns = value_check::discounted_returns(ddpg.config(), &h.obs, goal);
        let mut done = 0;
        for (&updates, fits) in points.iter().zip(&mut fits) {
            let t = Instant::now();
            let stats = ddpg.evaluate_policy(params, goal, updates - done)?;
            done = updates;
            let fit = value_check::value_fit(&ddpg.q_values(&h.obs, &h.act, goal)?, &returns);
            fits.push(fit);
            println!(
                "{}",
                json!({
                    "event": "value_check",
                    "index": i,
                    "policy_id": h.policy_id,
                    "generation": h.generation,
                    "final_bc": h.final_bc,
                    "goal": goal,
                    "updates": updates,
                    "critic_loss": stats.critic_loss,
                    "fit": fit,
                    "seconds": t.elapsed().as_secs_f64(),
                })
            );
        }
    }
    for (&updates, fits) in points.iter().zip(&fits).filter(|(_, f)| !f.is_empty()) {
        let mean = |field: fn(&ValueFit) -> f64| fits.iter().map(field).sum::<f64>() / fits.len() as f64;
        println!(
            "{}",
            json!({
                "event": "value_check_mean",
                "updates": updates,
                "episodes": fits.len(),
                "mean_q": mean(|f| f.mean_q),
                "mean_return": mean(|f| f.mean_return),
                "bias": mean(|f| f.bias),
                "rmse": mean(|f| f.rmse),
                "correlation": mean(|f| f.correlation),
            })
        );
    }
    Ok(fits[0].len())
}

/// The recording's last population (its first `count` members), else random policies.
fn candidates(cli: &Cli, population: Option<&shared::recording::RecordedPopulation>, count: usize) -> Vec<Candidate> {
    match population {
        Some(p) if !p.members.is_empty() => p
            .members
            .iter()
            .take(count)
            .enumerate()
            .map(|(i, m)| Candidate {
                source: format!("population of generation {}, member {i}", p.generation),
                policy_id: Some(m.policy_id),
                params: m.params.to_vec(),
            })
            .collect(),
        _ => {
            let mut rng = ChaCha8Rng::seed_from_u64(cli.seed ^ 0x5eed);
            (0..count)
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
