//! What every worker process (sim, learner, recorder) does to belong to a run: say
//! it is alive (heartbeats), listen to the evolver's run control, notice signals,
//! and leave cleanly, telling the evolver so that it re-issues unfinished work at once.
//!
//! An evolver silent for the peer timeout is either dead (its process is gone: leave
//! at once) or stopped (SIGSTOP, a suspend, a long pause: wait for it up to
//! `transport.evolver_grace_ms`, heartbeating all along, so that it finds everyone
//! still attached when it wakes). On a joined host (another machine's domain of
//! the run, see `transport::write_joined_iceoryx_config`) the evolver runs elsewhere:
//! its bridge stands for it, so a network loss shorter than the grace is waited out
//! (Zenoh reconnects, the evolver takes the workers back) and a dead bridge is left
//! at once.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::config::Config;
use iceoryx2::node::{NodeState, NodeView};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::{ipc, CallbackProgression, Node};

use crate::messages::{Heartbeat, Role, RunControl, RunState};
use crate::services::{send, wake, Endpoint, Pub, Sub, Wake};
use crate::transport;

/// The node name of a run's evolver (`evolver run`, `evolver feed`).
pub const EVOLVER_NODE: &str = "evolver";
/// The node name of a host's bridge (`bridge listen`, `bridge join`).
pub const BRIDGE_NODE: &str = "bridge";

/// How long a worker waits for the evolver's first word before it gives up.
pub const STARTUP_GRACE: Duration = Duration::from_secs(60);

/// Why a worker stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum Exit {
    /// The evolver said the run is over.
    RunOver,
    /// SIGINT or SIGTERM.
    Signal,
}

pub struct WorkerLink {
    pub ep: Endpoint,
    run_id: u64,
    control: Sub<RunControl>,
    heartbeats: Pub<Heartbeat>,
    wake_evolver: Notifier<ipc::Service>,
    /// This worker's heartbeat; its counters are the worker's to keep.
    pub beat: Heartbeat,
    last_beat: Option<Instant>,
    last_control: Option<Instant>,
    started: Instant,
    /// iceoryx2 reports a termination request once; remembered here.
    signalled: bool,
    /// While the evolver is silent past the peer timeout: when we last looked
    /// whether its process is alive, and whether we said we are waiting for it.
    last_liveness_check: Option<Instant>,
    said_waiting: bool,
}

impl WorkerLink {
    /// Creates the worker's control subscriber and heartbeat publisher. Create the
    /// subscribers for work addressed to you first: the first heartbeat announces you.
    pub fn new(ep: Endpoint, run_id: u64, role: Role, worker_id: u32) -> anyhow::Result<WorkerLink> {
        Ok(WorkerLink {
            control: ep.subscriber::<RunControl>()?,
            heartbeats: ep.publisher::<Heartbeat>()?,
            wake_evolver: ep.notifier(Wake::Evolver)?,
            ep,
            run_id,
            beat: Heartbeat { run_id, incarnation: new_incarnation(), role: role as u32, worker_id, pid: std::process::id(), ..Heartbeat::default() },
            last_beat: None,
            last_control: None,
            started: Instant::now(),
            signalled: false,
            last_liveness_check: None,
            said_waiting: false,
        })
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn signalled(&mut self) -> bool {
        if !self.signalled && transport::termination_requested(&self.ep.node) {
            self.signalled = true;
        }
        self.signalled
    }

    /// The loop's first question each pass: a signal or the end of the run says
    /// leave; an evolver whose process is gone (silent for the peer timeout), or that
    /// stayed silent for the whole grace, is an error.
    pub fn should_leave(&mut self) -> anyhow::Result<Option<Exit>> {
        if self.signalled() {
            return Ok(Some(Exit::Signal));
        }
        let mut latest = None;
        while let Some(sample) = self.control.receive().map_err(|e| anyhow::anyhow!("receive control: {e:?}"))? {
            let c = *sample.payload();
            if c.run_id == self.run_id {
                if let (true, Some(t)) = (self.said_waiting, self.last_control) {
                    tracing::info!("{}: the evolver is back after {:.1} s of silence", self.name(), t.elapsed().as_secs_f64());
                }
                self.said_waiting = false;
                self.last_control = Some(Instant::now());
                latest = RunState::from_u32(c.state).or(latest);
            }
        }
        if latest.is_some_and(|s| s != RunState::Running) {
            return Ok(Some(Exit::RunOver));
        }
        let Some(heard) = self.last_control else {
            if self.started.elapsed() > STARTUP_GRACE {
                bail!("no evolver appeared within {} s", STARTUP_GRACE.as_secs());
            }
            return Ok(None);
        };
        let silent = heard.elapsed();
        let cfg = &self.ep.cfg;
        if silent <= cfg.peer_timeout() {
            return Ok(None);
        }
        if silent > cfg.evolver_grace() {
            bail!("the evolver has been silent for {:.1} s (transport.evolver_grace_ms = {}): leaving", silent.as_secs_f64(), cfg.evolver_grace_ms);
        }
        // Listing the run's nodes reads a few files per node: once a heartbeat is plenty.
        if self.last_liveness_check.is_none_or(|t| t.elapsed() >= cfg.heartbeat()) {
            self.last_liveness_check = Some(Instant::now());
            let (stand_in, what) = evolver_stand_in(&self.ep.node, self.run_id);
            if live_node_named(self.ep.node.config(), stand_in)?.is_none() {
                bail!("the evolver has been silent for {:.1} s and {what} is gone: leaving", silent.as_secs_f64());
            }
            if !self.said_waiting {
                self.said_waiting = true;
                tracing::warn!(
                    "{}: the evolver has been silent for {:.1} s but {what} is alive (stopped, or the network lost?); waiting up to {} s for it",
                    self.name(),
                    silent.as_secs_f64(),
                    cfg.evolver_grace().as_secs()
                );
            }
        }
        Ok(None)
    }

    fn name(&self) -> String {
        let role = Role::from_u32(self.beat.role).map_or("worker", Role::as_str);
        format!("{role} {}", self.beat.worker_id)
    }

    /// Sends the heartbeat now and wakes the evolver to read it.
    pub fn heartbeat(&mut self) -> anyhow::Result<()> {
        self.beat.sequence += 1;
        send(&self.heartbeats, &self.beat)?;
        self.last_beat = Some(Instant::now());
        wake(&self.wake_evolver);
        Ok(())
    }

    pub fn heartbeat_if_due(&mut self) -> anyhow::Result<()> {
        if self.last_beat.is_none_or(|t| t.elapsed() >= self.ep.cfg.heartbeat()) {
            self.heartbeat()?;
        }
        Ok(())
    }

    /// Wakes the evolver without a heartbeat (after publishing something for it).
    pub fn wake_evolver(&self) {
        wake(&self.wake_evolver);
    }

    /// Tells the evolver not to wait for us: our unfinished jobs get re-issued.
    pub fn leave(&mut self) -> anyhow::Result<()> {
        self.beat.leaving = 1;
        self.heartbeat().context("send leaving heartbeat")
    }
}

/// A process identity for the heartbeat: random, never 0 (the value of a heartbeat
/// that does not set it).
fn new_incarnation() -> u64 {
    rand::random::<u64>().max(1)
}

/// What stands for the evolver in this domain, by node name and in words: its own
/// node, or on a joined host the bridge that carries the run's evolver here.
fn evolver_stand_in(node: &Node<ipc::Service>, run_id: u64) -> (&'static str, &'static str) {
    if node.config().global.prefix.as_str() == transport::RunId(run_id).prefix() {
        (EVOLVER_NODE, "its process")
    } else {
        (BRIDGE_NODE, "this host's bridge to it")
    }
}

/// The process id of a live node of the run named `name`, if there is one.
pub fn live_node_named(config: &Config, name: &str) -> anyhow::Result<Option<u32>> {
    let mut found = None;
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Alive(view) = &state {
            if let Some(details) = view.details().as_ref().filter(|d| d.name().as_str() == name) {
                found = Some(details.process_id().value() as u32);
                return CallbackProgression::Stop;
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| anyhow::anyhow!("cannot list the run's iceoryx2 nodes: {e:?}"))?;
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn incarnations_differ_per_process_start_and_are_never_zero() {
        let a: Vec<u64> = (0..64).map(|_| new_incarnation()).collect();
        assert!(a.iter().all(|&i| i != 0));
        let distinct: std::collections::BTreeSet<u64> = a.iter().copied().collect();
        assert_eq!(distinct.len(), a.len());
    }
}
