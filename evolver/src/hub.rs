//! The evolver's seat in a run: its iceoryx2 node, who else is attached (from
//! heartbeats), and the run-control heartbeat it gives everyone.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use shared::messages::{Heartbeat, PopulationMember, Role, RunControl, RunState};

use crate::dispatch::Dispatcher;
use shared::services::{send, send_in_place, wait_for_wake, wake, Endpoint, Pub, Sub, Wake};

/// The run was interrupted (SIGINT/SIGTERM): stop, keeping what is computed.
#[derive(Debug, thiserror::Error)]
#[error("interrupted by a signal")]
pub struct Interrupted;

/// A process that sent heartbeats.
#[derive(Clone, Copy, Debug)]
pub struct Peer {
    pub role: Role,
    pub id: u32,
    pub last_seen: Instant,
    pub beat: Heartbeat,
}

/// Peers that came or went since the last pump.
#[derive(Debug, Default)]
pub struct PeerChanges {
    pub joined: Vec<(Role, u32)>,
    pub left: Vec<(Role, u32)>,
}

impl PeerChanges {
    /// Gives a dispatcher the workers of `role` that came, and takes those that went.
    pub fn apply(&self, role: Role, dispatch: &mut Dispatcher) {
        self.joined.iter().filter(|(r, _)| *r == role).for_each(|&(_, id)| dispatch.add_worker(id));
        self.left.iter().filter(|(r, _)| *r == role).for_each(|&(_, id)| dispatch.remove_worker(id));
    }
}

pub struct Hub {
    pub ep: Endpoint,
    pub run_id: u64,
    heartbeats: Sub<Heartbeat>,
    control: Pub<RunControl>,
    population: Pub<PopulationMember>,
    population_sequence: u64,
    wake_me: Listener<ipc::Service>,
    wake_sims: Notifier<ipc::Service>,
    wake_learners: Notifier<ipc::Service>,
    wake_recorder: Notifier<ipc::Service>,
    peers: BTreeMap<(u32, u32), Peer>,
    pub status: RunControl,
    last_control: Option<Instant>,
    last_cleanup: Instant,
}

/// How often dead nodes' shared memory is swept.
const CLEANUP_EVERY: Duration = Duration::from_secs(5);

impl Hub {
    pub fn new(ep: Endpoint, run_id: u64) -> anyhow::Result<Hub> {
        Ok(Hub {
            heartbeats: ep.subscriber::<Heartbeat>()?,
            control: ep.publisher::<RunControl>()?,
            population: ep.publisher::<PopulationMember>()?,
            population_sequence: 0,
            wake_me: ep.listener(Wake::Evolver)?,
            wake_sims: ep.notifier(Wake::Sims)?,
            wake_learners: ep.notifier(Wake::Learners)?,
            wake_recorder: ep.notifier(Wake::Recorder)?,
            ep,
            run_id,
            peers: BTreeMap::new(),
            status: RunControl { run_id, state: RunState::Running as u32, best_goal_distance: f32::INFINITY, ..RunControl::default() },
            last_control: None,
            last_cleanup: Instant::now(),
        })
    }

    /// Reads heartbeats, forgets silent or leaving peers, gives the control heartbeat
    /// when due, and checks for SIGINT/SIGTERM.
    pub fn pump(&mut self) -> anyhow::Result<PeerChanges> {
        if self.ep.node.wait(Duration::ZERO).is_err() {
            return Err(Interrupted.into());
        }
        let mut changes = PeerChanges::default();
        let now = Instant::now();
        while let Some(sample) = self.heartbeats.receive().map_err(|e| anyhow::anyhow!("receive heartbeats: {e:?}"))? {
            let beat = *sample.payload();
            let Some(role) = Role::from_u32(beat.role) else { continue };
            if beat.run_id != self.run_id {
                continue;
            }
            let key = (beat.role, beat.worker_id);
            if beat.leaving != 0 {
                if self.peers.remove(&key).is_some() {
                    changes.left.push((role, beat.worker_id));
                }
                continue;
            }
            if self.peers.insert(key, Peer { role, id: beat.worker_id, last_seen: now, beat }).is_none() {
                changes.joined.push((role, beat.worker_id));
            }
        }
        let timeout = self.ep.cfg.peer_timeout();
        let silent: Vec<(u32, u32)> = self.peers.iter().filter(|(_, p)| now.duration_since(p.last_seen) > timeout).map(|(k, _)| *k).collect();
        for key in silent {
            let peer = self.peers.remove(&key).expect("listed above");
            changes.left.push((peer.role, peer.id));
        }
        for (role, id) in &changes.joined {
            eprintln!("{} {id} attached", role.as_str());
        }
        for (role, id) in &changes.left {
            eprintln!("{} {id} left", role.as_str());
        }
        if !changes.left.is_empty() || self.last_cleanup.elapsed() > CLEANUP_EVERY {
            // Dead processes leave shared memory behind; sweeping also unblocks ports they held.
            let _ = self.ep.node.try_cleanup_dead_nodes();
            self.last_cleanup = now;
        }
        if self.last_control.is_none_or(|t| t.elapsed() >= self.ep.cfg.heartbeat()) {
            self.publish_status()?;
        }
        Ok(changes)
    }

    /// Sends the control heartbeat now and wakes everyone to read it.
    pub fn publish_status(&mut self) -> anyhow::Result<()> {
        self.status.sequence += 1;
        send(&self.control, &self.status)?;
        self.last_control = Some(Instant::now());
        self.wake_all();
        Ok(())
    }

    /// Publishes a generation's population (for the recorder), member by member.
    pub fn publish_population<'a>(&mut self, generation: u32, members: impl ExactSizeIterator<Item = (u64, &'a [f32])>) -> anyhow::Result<()> {
        let count = members.len() as u32;
        for (index, (policy_id, params)) in members.enumerate() {
            let (run_id, sequence) = (self.run_id, self.population_sequence);
            send_in_place(&self.population, |m: &mut PopulationMember| {
                m.run_id = run_id;
                m.sequence = sequence;
                m.policy_id = policy_id;
                m.generation = generation;
                m.index = index as u32;
                m.count = count;
                m.params.copy_from_slice(params);
            })?;
            self.population_sequence += 1;
        }
        wake(&self.wake_recorder);
        Ok(())
    }

    pub fn wake_sims(&self) {
        wake(&self.wake_sims);
    }

    pub fn wake_learners(&self) {
        wake(&self.wake_learners);
    }

    fn wake_all(&self) {
        wake(&self.wake_sims);
        wake(&self.wake_learners);
        wake(&self.wake_recorder);
    }

    /// Sleeps until something arrives for the evolver, at most `timeout`.
    pub fn wait(&self, timeout: Duration) {
        wait_for_wake(&self.wake_me, timeout.min(self.ep.cfg.heartbeat()));
    }

    pub fn peers(&self, role: Role) -> impl Iterator<Item = &Peer> + '_ {
        self.peers.values().filter(move |p| p.role == role)
    }

    pub fn count(&self, role: Role) -> usize {
        self.peers(role).count()
    }

    /// Tells everyone the run is over, a few times so that nobody misses it.
    pub fn finish(&mut self, state: RunState) -> anyhow::Result<()> {
        self.status.state = state as u32;
        for _ in 0..3 {
            self.publish_status()?;
            std::thread::sleep(Duration::from_millis(20));
        }
        Ok(())
    }
}
