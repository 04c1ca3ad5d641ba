//! The evolver's seat in a run: its iceoryx2 node, who else is attached (from
//! heartbeats), and the run-control heartbeat it gives everyone.

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::prelude::ipc;
use shared::messages::{Heartbeat, PopulationMember, Role, RunControl, RunState};

use crate::dispatch::Dispatcher;
use shared::services::{send, send_in_place, wait_for_wake, wake, Endpoint, Pub, Sub, Wake};
use shared::transport;

/// The run was interrupted (SIGINT/SIGTERM/SIGHUP): stop, keeping what is computed.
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

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Change {
    Joined,
    Left,
}

/// Peers that came or went since the last pump.
#[derive(Debug, Default)]
pub struct PeerChanges {
    /// In the order they happened: a worker restarted under its old id is the old
    /// one leaving, then a new one joining.
    pub events: Vec<(Change, Role, u32)>,
    /// The evolver itself did not run for this long before this pump (stopped,
    /// suspended, starved): deadlines of jobs in flight move on by as much.
    pub paused: Option<Duration>,
}

impl PeerChanges {
    /// Gives a dispatcher the workers of `role` that came, and takes those that went,
    /// in order; jobs in flight do not expire for the time the evolver was stopped.
    pub fn apply(&self, role: Role, dispatch: &mut Dispatcher) {
        if let Some(paused) = self.paused {
            dispatch.postpone(paused);
        }
        for &(change, r, id) in &self.events {
            match change {
                _ if r != role => {}
                Change::Joined => dispatch.add_worker(id),
                Change::Left => dispatch.remove_worker(id),
            }
        }
    }

    pub fn left(&self) -> impl Iterator<Item = (Role, u32)> + '_ {
        self.events.iter().filter(|e| e.0 == Change::Left).map(|&(_, r, id)| (r, id))
    }
}

/// Process identities a (role, id) is remembered to have had and lost: late
/// heartbeats of a replaced process are dropped, not taken for a comeback.
const RETIRED_PER_ID: usize = 8;

/// Who is attached, from heartbeats: pure bookkeeping, the transport is [`Hub`]'s.
/// A member is a (role, id) held by one process (its heartbeat's `incarnation`),
/// from the heartbeat that made it one to the one that says it leaves or the
/// expiry that drops it; over that time it counts in [`Members::attached_seconds`].
#[derive(Debug, Default)]
pub struct Members {
    peers: BTreeMap<(u32, u32), Peer>,
    retired: BTreeMap<(u32, u32), VecDeque<u64>>,
    /// Seconds members of each role (as u32) were attached, summed, up to `tallied`.
    attached_s: BTreeMap<u32, f64>,
    tallied: Option<Instant>,
}

impl Members {
    /// Adds the time since the last tally to the attached seconds of the members
    /// now (call before the membership changes).
    fn tally(&mut self, now: Instant) {
        if let Some(since) = self.tallied {
            let dt = now.saturating_duration_since(since).as_secs_f64();
            for peer in self.peers.values() {
                *self.attached_s.entry(peer.role as u32).or_insert(0.0) += dt;
            }
        }
        self.tallied = Some(self.tallied.map_or(now, |t| t.max(now)));
    }

    /// The seconds members of `role` were attached until `now`, summed over them.
    pub fn attached_seconds(&self, role: Role, now: Instant) -> f64 {
        let open = self.tallied.map_or(0.0, |t| now.saturating_duration_since(t).as_secs_f64());
        self.attached_s.get(&(role as u32)).copied().unwrap_or(0.0) + open * self.peers(role).count() as f64
    }

    /// Takes one heartbeat (of this run, with a known role) into the member list.
    pub fn see(&mut self, role: Role, beat: Heartbeat, now: Instant, changes: &mut PeerChanges) {
        self.tally(now);
        let key = (beat.role, beat.worker_id);
        if self.retired.get(&key).is_some_and(|r| r.contains(&beat.incarnation)) {
            return;
        }
        if let Some(known) = self.peers.get(&key).map(|p| p.beat) {
            if known.incarnation != beat.incarnation {
                // A new process under a known id: the old one is gone (killed and
                // restarted by hand or by a supervisor), and whatever it held goes
                // back in line.
                tracing::info!("{} {} restarted: process {} replaces process {}", role.as_str(), beat.worker_id, beat.pid, known.pid);
                self.drop_member(key, known.incarnation, changes);
            } else if beat.leaving != 0 {
                self.drop_member(key, known.incarnation, changes);
                return;
            }
        }
        if beat.leaving != 0 {
            return;
        }
        if self.peers.insert(key, Peer { role, id: beat.worker_id, last_seen: now, beat }).is_none() {
            changes.events.push((Change::Joined, role, beat.worker_id));
        }
    }

    fn drop_member(&mut self, key: (u32, u32), incarnation: u64, changes: &mut PeerChanges) {
        if let Some(peer) = self.peers.remove(&key) {
            changes.events.push((Change::Left, peer.role, peer.id));
        }
        let retired = self.retired.entry(key).or_default();
        retired.push_back(incarnation);
        if retired.len() > RETIRED_PER_ID {
            retired.pop_front();
        }
    }

    /// Drops members silent for longer than `timeout`. A dropped member that speaks
    /// again (it was only slow) joins again.
    pub fn expire(&mut self, now: Instant, timeout: Duration, changes: &mut PeerChanges) {
        self.tally(now);
        let silent: Vec<(u32, u32)> = self.peers.iter().filter(|(_, p)| now.duration_since(p.last_seen) > timeout).map(|(k, _)| *k).collect();
        for key in silent {
            let peer = self.peers.remove(&key).expect("listed above");
            changes.events.push((Change::Left, peer.role, peer.id));
        }
    }

    /// After the evolver did not run for a while: nobody's silence can be judged by
    /// that time, so everyone's clock starts again from now (a member that really
    /// died meanwhile is dropped a peer timeout later).
    pub fn forgive_silence(&mut self, now: Instant) {
        self.peers.values_mut().for_each(|p| p.last_seen = now);
    }

    pub fn peers(&self, role: Role) -> impl Iterator<Item = &Peer> + '_ {
        self.peers.values().filter(move |p| p.role == role)
    }
}

/// How often a generation that waits for work says so, and for whom.
pub const WAIT_REPORT_EVERY: Duration = Duration::from_secs(30);

/// The line a waiting generation prints, e.g. `gen 12: waiting 30 s for 3 of 50
/// evaluations: sims 0 (2 jobs), 1 (1 job); learners: none`.
pub fn wait_report(generation: u32, waited: Duration, what: &str, role: Role, dispatch: &Dispatcher, others: &[(Role, Vec<u32>)]) -> String {
    let mut line = format!("gen {generation}: waiting {} s for {} of {} {what}", waited.as_secs(), dispatch.remaining(), dispatch.jobs());
    let unsent = dispatch.unsent();
    if unsent > 0 {
        line += &format!(" ({unsent} not sent yet)");
    }
    let held: Vec<String> = dispatch
        .held()
        .map(|(worker, jobs)| match jobs {
            0 => format!("{worker} (idle)"),
            1 => format!("{worker} (1 job)"),
            n => format!("{worker} ({n} jobs)"),
        })
        .collect();
    line += &format!(": {}s{}", role.as_str(), if held.is_empty() { ": none".to_string() } else { format!(" {}", held.join(", ")) });
    for (other, ids) in others {
        let ids: Vec<String> = ids.iter().map(u32::to_string).collect();
        line += &format!("; {}s: {}", other.as_str(), if ids.is_empty() { "none".to_string() } else { ids.join(", ") });
    }
    line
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
    members: Members,
    pub status: RunControl,
    last_control: Option<Instant>,
    last_cleanup: Instant,
    last_pump: Option<Instant>,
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
            members: Members::default(),
            status: RunControl { run_id, state: RunState::Running as u32, best_goal_distance: f32::INFINITY, ..RunControl::default() },
            last_control: None,
            last_cleanup: Instant::now(),
            last_pump: None,
        })
    }

    /// Reads heartbeats, forgets silent or leaving peers, gives the control heartbeat
    /// when due, and checks for SIGINT/SIGTERM/SIGHUP.
    pub fn pump(&mut self) -> anyhow::Result<PeerChanges> {
        if transport::termination_requested(&self.ep.node) {
            return Err(Interrupted.into());
        }
        let mut changes = PeerChanges::default();
        let now = Instant::now();
        let timeout = self.ep.cfg.peer_timeout();
        // Not having run for a peer timeout (SIGSTOP, a suspend, a long stall), we
        // cannot tell the silent from the unheard: read what is queued first, then
        // judge silence by what arrives from now on.
        let paused = self.last_pump.map(|t| now.duration_since(t)).filter(|gap| *gap > timeout);
        self.last_pump = Some(now);
        while let Some(sample) = self.heartbeats.receive().map_err(|e| anyhow::anyhow!("receive heartbeats: {e:?}"))? {
            let beat = *sample.payload();
            let Some(role) = Role::from_u32(beat.role) else { continue };
            if beat.run_id != self.run_id {
                continue;
            }
            self.members.see(role, beat, now, &mut changes);
        }
        if let Some(gap) = paused {
            tracing::warn!("evolver: did not run for {:.1} s (stopped?); giving every worker a fresh {:.1} s to be heard", gap.as_secs_f64(), timeout.as_secs_f64());
            self.members.forgive_silence(now);
            changes.paused = Some(gap);
        }
        self.members.expire(now, timeout, &mut changes);
        for &(change, role, id) in &changes.events {
            tracing::info!("{} {id} {}", role.as_str(), if change == Change::Joined { "attached" } else { "left" });
        }
        if changes.left().next().is_some() || self.last_cleanup.elapsed() > CLEANUP_EVERY {
            // Dead processes leave shared memory behind; sweeping also unblocks ports they held.
            let _ = self.ep.node.try_cleanup_dead_nodes();
            self.last_cleanup = now;
        }
        if self.last_control.is_none_or(|t| t.elapsed() >= self.ep.cfg.heartbeat()) {
            self.publish_status()?;
        }
        Ok(changes)
    }

    /// Says on stderr, every [`WAIT_REPORT_EVERY`] a batch goes on, how much of it
    /// is left and who holds it: a generation that waits is never silent about why.
    pub fn report_wait(&self, generation: u32, what: &str, role: Role, dispatch: &mut Dispatcher) {
        let Some(waited) = dispatch.report_due(Instant::now(), WAIT_REPORT_EVERY) else { return };
        let others: Vec<(Role, Vec<u32>)> =
            [Role::Sim, Role::Learner].into_iter().filter(|r| *r != role).map(|r| (r, self.peers(r).map(|p| p.id).collect())).collect();
        tracing::info!("{}", wait_report(generation, waited, what, role, dispatch, &others));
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
        self.members.peers(role)
    }

    pub fn count(&self, role: Role) -> usize {
        self.peers(role).count()
    }

    /// Seconds workers of `role` have been attached so far, summed over them.
    pub fn attached_seconds(&self, role: Role) -> f64 {
        self.members.attached_seconds(role, Instant::now())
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

#[cfg(test)]
mod tests {
    use super::*;

    fn beat(role: Role, id: u32, incarnation: u64) -> Heartbeat {
        Heartbeat { role: role as u32, worker_id: id, incarnation, pid: incarnation as u32, ..Heartbeat::default() }
    }

    fn see(members: &mut Members, b: Heartbeat) -> PeerChanges {
        let mut changes = PeerChanges::default();
        members.see(Role::from_u32(b.role).unwrap(), b, Instant::now(), &mut changes);
        changes
    }

    #[test]
    fn a_new_process_under_a_known_id_is_the_old_member_leaving_and_a_new_one_joining() {
        let mut m = Members::default();
        assert_eq!(see(&mut m, beat(Role::Sim, 0, 11)).events, vec![(Change::Joined, Role::Sim, 0)]);
        assert!(see(&mut m, beat(Role::Sim, 0, 11)).events.is_empty());
        let restart = see(&mut m, beat(Role::Sim, 0, 22));
        assert_eq!(restart.events, vec![(Change::Left, Role::Sim, 0), (Change::Joined, Role::Sim, 0)]);
        assert_eq!(m.peers(Role::Sim).map(|p| p.beat.incarnation).collect::<Vec<_>>(), vec![22]);
        // A late beat of the replaced process is not a comeback.
        assert!(see(&mut m, beat(Role::Sim, 0, 11)).events.is_empty());
        assert_eq!(m.peers(Role::Sim).next().unwrap().beat.incarnation, 22);
        // Ids are per role: learner 0 is another member.
        assert_eq!(see(&mut m, beat(Role::Learner, 0, 11)).events, vec![(Change::Joined, Role::Learner, 0)]);
    }

    #[test]
    fn attached_seconds_sum_each_member_s_time_from_joining_to_leaving() {
        let mut m = Members::default();
        let t0 = Instant::now();
        let at = |s: u64| t0 + Duration::from_secs(s);
        let mut changes = PeerChanges::default();
        m.see(Role::Sim, beat(Role::Sim, 0, 1), at(0), &mut changes);
        m.see(Role::Sim, beat(Role::Sim, 1, 2), at(2), &mut changes);
        m.see(Role::Learner, beat(Role::Learner, 0, 3), at(3), &mut changes);
        assert_eq!(m.attached_seconds(Role::Sim, at(4)), 4.0 + 2.0);
        let mut leaving = beat(Role::Sim, 0, 1);
        leaving.leaving = 1;
        m.see(Role::Sim, leaving, at(5), &mut changes);
        // Sim 1 is silent from 2 on and counts until a timeout of 4 drops it, at 7.
        m.see(Role::Learner, beat(Role::Learner, 0, 3), at(7), &mut changes);
        m.expire(at(7), Duration::from_secs(4), &mut changes);
        assert_eq!(m.attached_seconds(Role::Sim, at(10)), 5.0 + 5.0);
        assert_eq!(m.attached_seconds(Role::Learner, at(10)), 7.0);
        assert_eq!(m.attached_seconds(Role::Tool, at(10)), 0.0);
    }

    #[test]
    fn the_replaced_members_jobs_go_back_in_line_first() {
        let mut m = Members::default();
        let mut d = Dispatcher::new(4, 2, Duration::from_secs(100));
        see(&mut m, beat(Role::Sim, 0, 1)).apply(Role::Sim, &mut d);
        let now = Instant::now();
        assert_eq!(d.assign(now), vec![(0, 0), (0, 1)]);
        see(&mut m, beat(Role::Sim, 0, 2)).apply(Role::Sim, &mut d);
        assert_eq!(d.assign(now), vec![(0, 0), (0, 1)], "the new process gets the dead one's jobs, first");
        assert_eq!(d.stats.reissued, 2);
    }

    #[test]
    fn leaving_silence_and_pauses() {
        let mut m = Members::default();
        see(&mut m, beat(Role::Sim, 1, 5));
        let mut leaving = beat(Role::Sim, 1, 5);
        leaving.leaving = 1;
        // A leaving beat of another process than the member's leaves the member be.
        assert_eq!(see(&mut m, Heartbeat { incarnation: 6, ..leaving }).events, vec![(Change::Left, Role::Sim, 1)]);
        see(&mut m, beat(Role::Sim, 2, 7));
        assert_eq!(see(&mut m, Heartbeat { worker_id: 2, incarnation: 7, ..leaving }).events, vec![(Change::Left, Role::Sim, 2)]);
        assert_eq!(m.peers(Role::Sim).count(), 0);

        let t0 = Instant::now();
        let mut changes = PeerChanges::default();
        m.see(Role::Sim, beat(Role::Sim, 3, 8), t0, &mut changes);
        let timeout = Duration::from_secs(3);
        // Woken after 10 s stopped: the member was not heard, but nobody was listening.
        m.forgive_silence(t0 + Duration::from_secs(10));
        m.expire(t0 + Duration::from_secs(11), timeout, &mut changes);
        assert_eq!(m.peers(Role::Sim).count(), 1);
        // Silence after the wake counts.
        let mut later = PeerChanges::default();
        m.expire(t0 + Duration::from_secs(14), timeout, &mut later);
        assert_eq!(later.events, vec![(Change::Left, Role::Sim, 3)]);
        // And a member taken for dead that speaks again joins again.
        assert_eq!(see(&mut m, beat(Role::Sim, 3, 8)).events, vec![(Change::Joined, Role::Sim, 3)]);
    }

    #[test]
    fn a_paused_pump_moves_the_deadlines_of_jobs_in_flight() {
        let mut d = Dispatcher::new(1, 1, Duration::from_secs(5));
        d.add_worker(0);
        let t0 = Instant::now();
        d.assign(t0);
        PeerChanges { paused: Some(Duration::from_secs(10)), ..PeerChanges::default() }.apply(Role::Sim, &mut d);
        d.expire(t0 + Duration::from_secs(12));
        assert_eq!(d.stats.reissued, 0);
    }

    #[test]
    fn the_wait_report_names_who_holds_what() {
        let mut d = Dispatcher::new(50, 2, Duration::from_secs(100));
        d.add_worker(0);
        d.add_worker(1);
        d.add_worker(4);
        let now = Instant::now();
        let sent = d.assign(now);
        for (worker, job) in sent {
            if worker == 4 || job == 3 {
                d.complete(worker, job);
            }
        }
        for job in 6..50 {
            d.complete(9, job);
        }
        let line = wait_report(12, Duration::from_secs(30), "evaluations", Role::Sim, &d, &[(Role::Learner, vec![])]);
        assert_eq!(line, "gen 12: waiting 30 s for 3 of 50 evaluations: sims 0 (2 jobs), 1 (1 job), 4 (idle); learners: none");
        let empty = Dispatcher::new(3, 1, Duration::from_secs(1));
        let line = wait_report(2, Duration::from_secs(60), "improvements", Role::Learner, &empty, &[(Role::Sim, vec![0, 1])]);
        assert_eq!(line, "gen 2: waiting 60 s for 3 of 3 improvements (3 not sent yet): learners: none; sims: 0, 1");
    }
}
