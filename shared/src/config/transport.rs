//! The valid `[transport]` settings. The struct lives with the run's plumbing
//! ([`crate::transport::TransportConfig`]); its ranges live here, with the other
//! sections'.

use super::valid::{Field, Rule, Section, Valid};
use crate::transport::TransportConfig;

/// Every sim's slab publisher and the jobs topic (2 x max_sims x job_credits
/// samples) take shared memory; past 256 sims /dev/shm of a common machine is full.
pub const MAX_SIMS: u64 = 256;
/// Learners and tools are sized like sims, with fewer of them in any run.
pub const MAX_LEARNERS: u64 = 64;
pub const MAX_TOOLS: u64 = 64;
/// Each slab a subscriber may fall behind is 76 KB for every sim publishing:
/// 256 slabs of 32 sims are 620 MB per subscriber.
pub const MAX_SLAB_BUFFER: u64 = 256;
/// Below 10 ms a heartbeat is a busy loop; above 10 s a dead peer goes unnoticed for long.
pub const MIN_HEARTBEAT_MS: u64 = 10;
pub const MAX_HEARTBEAT_MS: u64 = 10_000;
/// An hour: a peer or job silent longer than that is dead on any machine.
pub const MAX_TIMEOUT_MS: u64 = 3_600_000;
/// An episode takes seconds of wall time on a loaded machine; a deadline below one
/// second would issue every job again before any sim could finish it.
pub const MIN_JOB_DEADLINE_MS: u64 = 1_000;

impl Section for TransportConfig {
    fn fields(&self) -> Vec<Field> {
        vec![
            Field::new("transport.max_sims", self.max_sims, Valid::whole(1, MAX_SIMS)),
            // 0 is a run without learners (NS-GA).
            Field::new("transport.max_learners", self.max_learners, Valid::whole(0, MAX_LEARNERS)),
            // The recorder is a tool, and `evolver cleanup` sizes by the same numbers.
            Field::new("transport.max_tools", self.max_tools, Valid::whole(1, MAX_TOOLS)),
            // A sim with no job in hand waits between episodes; more than 64 only
            // moves jobs a dying sim takes with it.
            Field::new("transport.job_credits", self.job_credits, Valid::whole(1, 64)),
            Field::new("transport.slab_buffer", self.slab_buffer, Valid::whole(1, MAX_SLAB_BUFFER)),
            Field::new("transport.heartbeat_ms", self.heartbeat_ms, Valid::whole(MIN_HEARTBEAT_MS, MAX_HEARTBEAT_MS)),
            // Above two heartbeats (a rule), so one late heartbeat kills nobody.
            Field::new("transport.peer_timeout_ms", self.peer_timeout_ms, Valid::whole(2 * MIN_HEARTBEAT_MS + 1, MAX_TIMEOUT_MS)),
            Field::new("transport.job_deadline_ms", self.job_deadline_ms, Valid::whole(MIN_JOB_DEADLINE_MS, MAX_TIMEOUT_MS)),
            Field::new("transport.evolver_grace_ms", self.evolver_grace_ms, Valid::whole(2 * MIN_HEARTBEAT_MS + 1, MAX_TIMEOUT_MS)),
        ]
    }

    fn rules(&self) -> Vec<Rule> {
        vec![
            Rule::new(self.peer_timeout_ms > 2 * self.heartbeat_ms, || {
                format!(
                    "transport.peer_timeout_ms = {} must exceed two heartbeats (transport.heartbeat_ms = {})",
                    self.peer_timeout_ms, self.heartbeat_ms
                )
            }),
            // Below the peer timeout the grace would never apply: workers would leave a
            // paused evolver as soon as they would leave a dead one.
            Rule::new(self.evolver_grace_ms >= self.peer_timeout_ms, || {
                format!(
                    "transport.evolver_grace_ms = {} must be at least transport.peer_timeout_ms = {}",
                    self.evolver_grace_ms, self.peer_timeout_ms
                )
            }),
        ]
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_pass_and_bad_timings_are_refused() {
        TransportConfig::default().check().unwrap();
        let bad = |t: TransportConfig| t.check().unwrap_err().to_string();
        let d = TransportConfig::default;
        assert_eq!(bad(TransportConfig { heartbeat_ms: 0, ..d() }), "transport.heartbeat_ms = 0 is out of range: 10..=10000");
        assert!(bad(TransportConfig { job_deadline_ms: 0, ..d() }).starts_with("transport.job_deadline_ms = 0 "));
        assert!(bad(TransportConfig { slab_buffer: 1_000_000, ..d() }).contains("1..=256"));
        assert!(bad(TransportConfig { peer_timeout_ms: 400, ..d() }).contains("two heartbeats"));
    }
}
