//! The trajectory slab: one evaluated episode, fixed layout, written in place by a
//! sim into shared memory and read in place by the evolver, learners and recorder.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::env::{EnvName, ACT_DIM, EPISODE_STEPS, OBS_DIM};

/// What an evaluated episode was for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum JobKind {
    /// A member of the GA's population.
    Population = 1,
    /// A policy the learner improved (NS-RL's lines 26-28).
    Improved = 2,
    /// Throughput measurement; not part of any search.
    Bench = 3,
    /// A recorded episode published again (`replay --republish`): experience for
    /// learners and tools, never the result of one of the run's jobs.
    Replayed = 4,
}

impl JobKind {
    pub const ALL: [JobKind; 4] = [JobKind::Population, JobKind::Improved, JobKind::Bench, JobKind::Replayed];

    pub fn from_u32(v: u32) -> Option<JobKind> {
        JobKind::ALL.into_iter().find(|k| *k as u32 == v)
    }

    /// Its name in recordings' code tables and reports.
    pub fn name(self) -> &'static str {
        match self {
            JobKind::Population => "population",
            JobKind::Improved => "improved",
            JobKind::Bench => "bench",
            JobKind::Replayed => "replayed",
        }
    }
}

/// `sim_id` of replayed slabs: a replay publisher numbers its own stream, and ids
/// from here on never meet a real sim's (a run has at most a few dozen), so every
/// consumer's per-sim sequence counting stays right with both in the topic.
pub const REPLAY_STREAM_BASE: u32 = 1 << 31;

/// The stream id a replay tool with process id `pid` publishes under.
pub fn replay_stream_id(pid: u32) -> u32 {
    REPLAY_STREAM_BASE | (pid & !REPLAY_STREAM_BASE)
}

/// Stable numeric codes of the envs inside messages.
pub fn env_code(env: EnvName) -> u32 {
    match env {
        EnvName::AntMaze => 1,
        EnvName::AntPush => 2,
        EnvName::AntFall => 3,
    }
}

pub fn env_from_code(code: u32) -> Option<EnvName> {
    EnvName::ALL.into_iter().find(|e| env_code(*e) == code)
}

/// Everything about an episode but its arrays. No implicit padding (Pod checks it).
#[repr(C)]
#[derive(Clone, Copy, Debug, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.SlabHeader.v1")]
pub struct SlabHeader {
    pub run_id: u64,
    pub job_id: u64,
    pub policy_id: u64,
    pub episode_seed: u64,
    /// Per-publisher sequence number, from 0: gaps mean a consumer lost slabs.
    pub sequence: u64,
    pub generation: u32,
    /// [`JobKind`] as u32.
    pub job_kind: u32,
    /// [`env_code`].
    pub env: u32,
    /// Env steps taken (EPISODE_STEPS for a whole episode).
    pub steps: u32,
    pub sim_id: u32,
    /// 1 when the final distance to the goal is below the env's threshold.
    pub success: u32,
    /// Behaviour characteristic: final torso (x, y).
    pub final_bc: [f32; 2],
    pub final_torso_z: f32,
    pub goal_distance: f32,
    /// Wall time of the episode in the sim, seconds.
    pub sim_seconds: f32,
    pub reserved: u32,
}

/// One episode: header, obs[0..=500] and act[0..500]. s' of transition i is obs[i + 1].
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.TrajectorySlab.v1")]
pub struct TrajectorySlab {
    pub header: SlabHeader,
    pub obs: [[f32; OBS_DIM]; EPISODE_STEPS + 1],
    pub act: [[f32; ACT_DIM]; EPISODE_STEPS],
}

/// iceoryx2 type name of the slab, also the MCAP schema name.
pub const SLAB_TYPE_NAME: &str = "nsrl.TrajectorySlab.v1";

impl TrajectorySlab {
    pub fn transitions(&self) -> usize {
        self.header.steps as usize
    }

    pub fn as_bytes(&self) -> &[u8] {
        bytemuck::bytes_of(self)
    }
}

/// Byte offsets of the slab's parts, for schema descriptions of recordings.
pub fn slab_layout() -> [(&'static str, usize, usize); 3] {
    let header = std::mem::size_of::<SlabHeader>();
    let obs = std::mem::size_of::<[[f32; OBS_DIM]; EPISODE_STEPS + 1]>();
    let act = std::mem::size_of::<[[f32; ACT_DIM]; EPISODE_STEPS]>();
    [("header", 0, header), ("obs", header, obs), ("act", header + obs, act)]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layout_is_packed_and_stable() {
        assert_eq!(std::mem::size_of::<SlabHeader>(), 88);
        assert_eq!(std::mem::size_of::<TrajectorySlab>(), 88 + 501 * 30 * 4 + 500 * 8 * 4);
        let [(_, h0, h), (_, o0, o), (_, a0, a)] = slab_layout();
        assert_eq!((h0, o0, a0), (0, h, h + o));
        assert_eq!(a0 + a, std::mem::size_of::<TrajectorySlab>());
        assert_eq!(unsafe { <TrajectorySlab as iceoryx2::prelude::ZeroCopySend>::type_name() }, SLAB_TYPE_NAME);
    }

    #[test]
    fn codes_round_trip() {
        for e in EnvName::ALL {
            assert_eq!(env_from_code(env_code(e)), Some(e));
        }
        assert_eq!(env_from_code(0), None);
        for k in JobKind::ALL {
            assert_eq!(JobKind::from_u32(k as u32), Some(k));
        }
        assert_eq!(JobKind::from_u32(9), None);
    }

    #[test]
    fn replay_streams_never_meet_sim_ids() {
        for pid in [0, 1, 4242, u32::MAX] {
            assert!(replay_stream_id(pid) >= REPLAY_STREAM_BASE);
        }
        assert_ne!(replay_stream_id(7), replay_stream_id(8));
    }
}
