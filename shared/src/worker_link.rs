//! What every worker process (sim, learner, recorder) does to belong to a run: say
//! it is alive (heartbeats), listen to the evolver's run control, notice signals,
//! and leave cleanly, telling the evolver so that it re-issues unfinished work at once.

use std::time::{Duration, Instant};

use anyhow::{bail, Context};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;

use crate::messages::{Heartbeat, Role, RunControl, RunState};
use crate::services::{send, wake, Endpoint, Pub, Sub, Wake};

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
            beat: Heartbeat { run_id, role: role as u32, worker_id, pid: std::process::id(), ..Heartbeat::default() },
            last_beat: None,
            last_control: None,
            started: Instant::now(),
            signalled: false,
        })
    }

    pub fn run_id(&self) -> u64 {
        self.run_id
    }

    pub fn signalled(&mut self) -> bool {
        if !self.signalled && self.ep.node.wait(Duration::ZERO).is_err() {
            self.signalled = true;
        }
        self.signalled
    }

    /// The loop's first question each pass: a signal or the end of the run says
    /// leave; an evolver silent for the peer timeout is an error.
    pub fn should_leave(&mut self) -> anyhow::Result<Option<Exit>> {
        if self.signalled() {
            return Ok(Some(Exit::Signal));
        }
        let mut latest = None;
        while let Some(sample) = self.control.receive().map_err(|e| anyhow::anyhow!("receive control: {e:?}"))? {
            let c = *sample.payload();
            if c.run_id == self.run_id {
                self.last_control = Some(Instant::now());
                latest = RunState::from_u32(c.state).or(latest);
            }
        }
        if latest.is_some_and(|s| s != RunState::Running) {
            return Ok(Some(Exit::RunOver));
        }
        let timeout = self.ep.cfg.peer_timeout();
        match self.last_control {
            Some(t) if t.elapsed() > timeout => bail!("the evolver has been silent for {:.1} s: leaving", t.elapsed().as_secs_f64()),
            None if self.started.elapsed() > STARTUP_GRACE => bail!("no evolver appeared within {} s", STARTUP_GRACE.as_secs()),
            _ => Ok(None),
        }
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
