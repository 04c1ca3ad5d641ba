//! The bridge: one per host of a run that spans hosts. On the run's host (`bridge
//! listen`, started by `launch/run.sh --listen`) it serves joiners the run's config
//! and a block of sim and learner ids; on another host (`bridge join`, started by
//! `launch/join.sh`) it fetches them, makes the host's own iceoryx2 domain of the
//! run, and its sims and learners attach to that domain as they would to a local
//! run. Both then forward every topic between their domain and Zenoh ([`lanes`]).

mod lanes;
mod recordings;
mod session;

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::{Duration, Instant};

use anyhow::Context;
use clap::{Parser, Subcommand};
use serde::{Deserialize, Serialize};
use shared::cli::{bad_input, OrBadInput};
use shared::config::{RunConfig, CONFIG_FILE};
use shared::messages::RunState;
use shared::services::{Endpoint, Wake};
use shared::transport::{self, RunId};
use shared::worker_link::BRIDGE_NODE;
use zenoh::query::Queryable;
use zenoh::Wait;

use crate::lanes::{Lane, LaneCounts};

/// Where a joiner asks for the run (any run: one listening bridge serves one run).
const JOIN_KEY: &str = "nsrl/join";
/// In a joined host's run directory: what its bridge was given (ids, tag).
const JOIN_FILE: &str = "join.json";
/// How long a bridge goes on forwarding after the run ended, so the end reaches
/// every host before the bridge goes.
const RUN_OVER_LINGER: Duration = Duration::from_secs(3);
/// The pause between two join queries that found no run to answer.
const JOIN_RETRY: Duration = Duration::from_millis(200);
/// The pause of an idle forwarding loop: well under an episode's time on a sim.
const IDLE_POLL: Duration = Duration::from_micros(500);

#[derive(Parser)]
#[command(name = "bridge", about = "Carries a run's services between hosts over Zenoh (launch/run.sh --listen, launch/join.sh).")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// On the run's host: make the run reachable at ENDPOINT for joiners with its token.
    Listen {
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// A Zenoh endpoint, e.g. tcp/0.0.0.0:7447, or tls/0.0.0.0:7447 with --tls-cert and --tls-key.
        #[arg(long, value_name = "ENDPOINT")]
        endpoint: String,
        /// With a tls/ endpoint: this host's certificate chain (PEM), naming the host joiners connect to.
        #[arg(long, value_name = "FILE")]
        tls_cert: Option<PathBuf>,
        /// With a tls/ endpoint: the certificate's private key (PEM), readable by its owner only.
        #[arg(long, value_name = "FILE")]
        tls_key: Option<PathBuf>,
        /// The ids joiners' sims start from (the run's own sims have those below).
        #[arg(long, default_value_t = 0)]
        first_sim_id: u32,
        /// The ids joiners' learners start from.
        #[arg(long, default_value_t = 0)]
        first_learner_id: u32,
    },
    /// On another host: join the run at ENDPOINT, with its own domain in RUN_DIR.
    Join {
        #[arg(long, value_name = "ENDPOINT")]
        endpoint: String,
        /// With a tls/ endpoint: the CA certificate (PEM) the run's certificate must be signed by.
        #[arg(long, value_name = "FILE")]
        tls_ca: Option<PathBuf>,
        /// The run's token (RUN_DIR/join-token on the run's host), owner-only.
        #[arg(long, value_name = "FILE")]
        token: PathBuf,
        /// This host's directory of the run (made; its config comes from the run).
        #[arg(long, value_name = "DIR")]
        run_dir: PathBuf,
        /// Sims this host will start (their ids are handed out by the run).
        #[arg(long, default_value_t = 0)]
        sims: u32,
        #[arg(long, default_value_t = 0)]
        learners: u32,
    },
}

/// What a joiner asks for.
#[derive(Debug, Serialize, Deserialize)]
struct JoinRequest {
    sims: u32,
    learners: u32,
}

/// What the run gives a joiner: the run, its config, and ids no other host uses.
#[derive(Debug, Serialize, Deserialize)]
struct JoinOffer {
    run_id: String,
    /// config.toml as the run's host has it.
    config: String,
    first_sim_id: u32,
    first_learner_id: u32,
    /// Names the joined host's iceoryx2 domain (unique per join of this run).
    tag: String,
}

/// The ids the run's bridge hands out, in blocks, and the joins so far.
struct Offers {
    run: RunId,
    config: String,
    next_sim_id: u32,
    next_learner_id: u32,
    max_sims: u32,
    max_learners: u32,
    joins: u32,
}

impl Offers {
    fn offer(&mut self, want: &JoinRequest) -> anyhow::Result<JoinOffer> {
        let sims_end = self.next_sim_id.checked_add(want.sims).filter(|&end| end <= self.max_sims);
        let learners_end = self.next_learner_id.checked_add(want.learners).filter(|&end| end <= self.max_learners);
        let (Some(sims_end), Some(learners_end)) = (sims_end, learners_end) else {
            anyhow::bail!(
                "the run has room for ids below {} sims and {} learners (transport.max_sims, max_learners); {} sim and {} learner ids are taken",
                self.max_sims,
                self.max_learners,
                self.next_sim_id,
                self.next_learner_id
            );
        };
        let offer = JoinOffer {
            run_id: self.run.hex(),
            config: self.config.clone(),
            first_sim_id: self.next_sim_id,
            first_learner_id: self.next_learner_id,
            tag: format!("{}{:x}", self.joins, rand::random::<u16>()),
        };
        (self.next_sim_id, self.next_learner_id, self.joins) = (sims_end, learners_end, self.joins + 1);
        Ok(offer)
    }
}

fn answer(queryable: &Queryable<zenoh::handlers::FifoChannelHandler<zenoh::query::Query>>, offers: &mut Offers) -> anyhow::Result<()> {
    while let Ok(Some(query)) = queryable.try_recv() {
        let asked = query.payload().map(|p| p.to_bytes().to_vec()).unwrap_or_default();
        let reply = serde_json::from_slice::<JoinRequest>(&asked).map_err(anyhow::Error::from).and_then(|want| offers.offer(&want));
        match reply {
            Ok(offer) => {
                tracing::info!("bridge: a host joined: sims from id {}, learners from id {} (domain {})", offer.first_sim_id, offer.first_learner_id, offer.tag);
                query.reply(JOIN_KEY, serde_json::to_vec(&offer)?).wait().map_err(|e| anyhow::anyhow!("cannot answer a join: {e}"))?;
            }
            Err(e) => {
                tracing::warn!("bridge: refused a join: {e:#}");
                query.reply_err(format!("{e:#}")).wait().map_err(|e| anyhow::anyhow!("cannot answer a join: {e}"))?;
            }
        }
    }
    Ok(())
}

/// Asks the run for a place; the reply, or why there is none. A run whose bridge is
/// still starting (its session up, its join queryable not yet) gives no answer: asked
/// again until [`session::CONNECT_TIMEOUT_MS`] has passed.
fn ask_to_join(session: &zenoh::Session, want: &JoinRequest) -> anyhow::Result<JoinOffer> {
    let deadline = Instant::now() + Duration::from_millis(session::CONNECT_TIMEOUT_MS);
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match session::ask(session, JOIN_KEY, serde_json::to_vec(want)?, left)? {
            Some(offer) => return serde_json::from_slice(&offer).context("the run's answer is not a join offer"),
            None if Instant::now() + JOIN_RETRY < deadline => std::thread::sleep(JOIN_RETRY),
            None => anyhow::bail!("no run answered within {} ms", session::CONNECT_TIMEOUT_MS),
        }
    }
}

/// Writes the joined host's run directory: the run's config and this host's own
/// iceoryx2 domain of it.
fn make_joined_run_dir(dir: &Path, offer: &JoinOffer) -> anyhow::Result<RunId> {
    let run = RunId::parse(&offer.run_id)?;
    std::fs::create_dir_all(dir).with_context(|| format!("cannot make {}", dir.display())).or_bad_input()?;
    shared::atomic_file::write(&dir.join(CONFIG_FILE), offer.config.as_bytes())?;
    RunConfig::load(dir).context("the run's config")?;
    transport::write_joined_iceoryx_config(dir, run, &offer.tag)?;
    Ok(run)
}

/// What the run gave (join.json): launch/join.sh starts the workers once it exists.
fn write_join_file(dir: &Path, offer: &JoinOffer) -> anyhow::Result<()> {
    let given = serde_json::json!({ "run_id": offer.run_id, "first_sim_id": offer.first_sim_id, "first_learner_id": offer.first_learner_id, "tag": offer.tag });
    shared::atomic_file::write(&dir.join(JOIN_FILE), format!("{given}\n").as_bytes())
}

/// What a bridge did, printed as one JSON line when it ends.
#[derive(Serialize)]
struct Report {
    run_id: String,
    lanes: std::collections::BTreeMap<String, LaneCounts>,
}

/// Forwards every topic until the run is over (and [`RUN_OVER_LINGER`] has passed)
/// or the bridge is asked to stop.
fn forward(ep: &Endpoint, lanes: &mut [Box<dyn Lane>], mut between: impl FnMut() -> anyhow::Result<()>) -> anyhow::Result<()> {
    let mut over_since: Option<Instant> = None;
    loop {
        if transport::termination_requested(&ep.node) {
            return Ok(());
        }
        between()?;
        let mut moved = 0;
        for lane in lanes.iter_mut() {
            moved += lane.outbound()? + lane.inbound()?;
        }
        let over = lanes.iter().filter_map(|l| l.last_control()).any(|c| RunState::from_u32(c.state) != Some(RunState::Running));
        if over && over_since.is_none() {
            over_since = Some(Instant::now());
        }
        if over_since.is_some_and(|t| t.elapsed() > RUN_OVER_LINGER) {
            return Ok(());
        }
        if moved == 0 {
            std::thread::sleep(IDLE_POLL);
        }
    }
}

fn report(run: RunId, lanes: &[Box<dyn Lane>]) -> anyhow::Result<()> {
    let lanes = lanes.iter().map(|l| (format!("{:?}", l.topic()).to_lowercase(), l.counts())).collect();
    println!("{}", serde_json::to_string(&Report { run_id: run.hex(), lanes })?);
    Ok(())
}

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Listen { run_dir, endpoint, tls_cert, tls_key, first_sim_id, first_learner_id } => {
            let identity = session::Identity::for_endpoint(&endpoint, tls_cert.as_deref(), tls_key.as_deref())?;
            let config = RunConfig::load(&run_dir)?;
            let run = config.run.run_id()?;
            let token = session::token_of_run(&run_dir)?;
            let iox = transport::load_iceoryx_config(&run_dir)?;
            let ep = Endpoint::new(transport::create_node(iox, BRIDGE_NODE)?, config.transport.clone());
            let zenoh = session::listen(&run_dir, &endpoint, &token, identity.as_ref())?;
            let queryable = zenoh.declare_queryable(JOIN_KEY).wait().map_err(|e| anyhow::anyhow!("cannot serve joins: {e}"))?;
            let text = std::fs::read_to_string(run_dir.join(CONFIG_FILE))?;
            let mut offers = Offers {
                run,
                config: text,
                next_sim_id: first_sim_id,
                next_learner_id: first_learner_id,
                max_sims: config.transport.max_sims as u32,
                max_learners: config.transport.max_learners as u32,
                joins: 0,
            };
            // The run's host has every role (its evolver and recorder, maybe sims and learners).
            let mut lanes = lanes::open_all(&ep, &zenoh, run, &[Wake::Evolver, Wake::Recorder, Wake::Sims, Wake::Learners])?;
            let mut recordings = recordings::Server::open(&zenoh, run, &run_dir)?;
            tracing::info!("bridge: run {} listens on {endpoint}; joiners give the token in {}", run.hex(), run_dir.join(session::TOKEN_FILE).display());
            forward(&ep, &mut lanes, || {
                answer(&queryable, &mut offers)?;
                recordings.answer()
            })?;
            report(run, &lanes)
        }
        Command::Join { endpoint, tls_ca, token, run_dir, sims, learners } => {
            let ca = session::TrustedCa::for_endpoint(&endpoint, tls_ca.as_deref())?;
            let token = session::read_token(&token)?;
            let zenoh = session::join(&endpoint, &token, ca.as_ref())?;
            let offer = ask_to_join(&zenoh, &JoinRequest { sims, learners })?;
            let run = make_joined_run_dir(&run_dir, &offer)?;
            let config = RunConfig::load(&run_dir)?;
            let iox = transport::load_iceoryx_config(&run_dir)?;
            let ep = Endpoint::new(transport::create_node(iox, BRIDGE_NODE)?, config.transport.clone());
            let here: Vec<Wake> = [(Wake::Sims, sims), (Wake::Learners, learners)].into_iter().filter(|&(_, n)| n > 0).map(|(w, _)| w).collect();
            let mut lanes = lanes::open_all(&ep, &zenoh, run, &here)?;
            // Learners warm up from the run's recordings before they heartbeat: copy
            // them first (the slabs published meanwhile arrive live), then keep the
            // copies growing for the learners' catch-up.
            let mut copies = (learners > 0).then(|| recordings::Copies::new(&zenoh, run, &run_dir));
            if let Some(copies) = &mut copies {
                let bytes = copies.sync().context("cannot copy the run's recordings for this host's learners")?;
                tracing::info!("bridge: copied {bytes} bytes of the run's recordings into {} for this host's learners", run_dir.display());
            }
            write_join_file(&run_dir, &offer)?;
            tracing::info!("bridge: joined run {} at {endpoint}: sims from id {}, learners from id {}", run.hex(), offer.first_sim_id, offer.first_learner_id);
            let mut copy_failing = false;
            forward(&ep, &mut lanes, || {
                if let Some(copies) = &mut copies {
                    // A lost network or a slow run's host stops the copies, not the bridge.
                    match copies.sync_if_due() {
                        Ok(_) if copy_failing => {
                            copy_failing = false;
                            tracing::info!("bridge: copying the run's recordings again");
                        }
                        Ok(_) => {}
                        Err(e) if !copy_failing => {
                            copy_failing = true;
                            tracing::warn!("bridge: cannot copy the run's recordings now ({e:#}); trying again every {:?}", recordings::COPY_EVERY);
                        }
                        Err(_) => {}
                    }
                }
                Ok(())
            })?;
            report(run, &lanes)
        }
    }
}

fn main() -> ExitCode {
    let cli = match shared::cli::parse_args::<Cli>("bridge") {
        Ok(cli) => cli,
        Err(code) => return code,
    };
    if let Command::Join { sims: 0, learners: 0, .. } = cli.command {
        return shared::cli::fail(&bad_input("a join brings at least one sim or learner (--sims N, --learners N)"));
    }
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => shared::cli::fail(&e),
    }
}
