//! Every message between nsrl processes besides the slab (see [`crate::slab`]).
//! All are `#[repr(C)]` Pod with versioned type names, sent zero-copy.

use bytemuck::{Pod, Zeroable};
use iceoryx2::prelude::ZeroCopySend;

use crate::policy::PARAM_COUNT;

/// Evolver -> one sim: evaluate this policy for one episode.
/// Jobs go out on one service; `sim_id` says which sim the dispatcher gave it to.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.EvalJob.v1")]
pub struct EvalJob {
    pub run_id: u64,
    pub job_id: u64,
    pub policy_id: u64,
    pub episode_seed: u64,
    pub generation: u32,
    /// [`crate::slab::JobKind`] as u32.
    pub job_kind: u32,
    /// The sim this job is addressed to.
    pub sim_id: u32,
    pub env: u32,
    pub params: [f32; PARAM_COUNT],
}

/// Evolver -> one learner: improve this policy towards `goal` with `steps` DDPG updates.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.LearnJob.v2")]
pub struct LearnJob {
    pub run_id: u64,
    pub job_id: u64,
    pub policy_id: u64,
    /// The replay this job trains on: every episode of the run's evaluation jobs with
    /// a job id below this (the sims' next job id when the job was issued), each once,
    /// in job-id order. It fixes the replay whatever order slabs arrived in.
    pub replay_through_job: u64,
    pub generation: u32,
    pub learner_id: u32,
    pub goal: [f32; 2],
    pub steps: u32,
    pub reserved: u32,
    pub params: [f32; PARAM_COUNT],
}

/// Learner -> evolver: the improved policy and how training went. v2 added
/// `updates` and `train_seconds` (the learner's diagnostics in metrics.jsonl).
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.LearnResult.v2")]
pub struct LearnResult {
    pub run_id: u64,
    pub job_id: u64,
    pub policy_id: u64,
    /// Transitions in the learner's replay when the job ran.
    pub replay_size: u64,
    pub generation: u32,
    pub learner_id: u32,
    /// Means over the job's `updates` DDPG updates: (y - Q(s, a, g))^2, -Q(s, pi(s), g)
    /// and Q(s, a, g). NaN when no update counts (`updates` 0).
    pub critic_loss: f32,
    pub actor_loss: f32,
    pub mean_q: f32,
    /// The whole job on the learner's monotonic clock: from taking it to sending this
    /// (waiting for its replay, the updates, the snapshot).
    pub seconds: f32,
    /// DDPG updates whose result this is: the job's steps, or 0 when none ran or
    /// they were undone (an empty replay, a diverged job).
    pub updates: u32,
    /// The part of `seconds` spent in those updates (0 when `updates` is 0).
    pub train_seconds: f32,
    pub params: [f32; PARAM_COUNT],
}

/// Roles of processes in a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum Role {
    Evolver = 1,
    Sim = 2,
    Learner = 3,
    Recorder = 4,
    /// Anything else attached for a while: a benchmark driver, a replay tool.
    Tool = 5,
}

impl Role {
    pub fn from_u32(v: u32) -> Option<Role> {
        [Role::Evolver, Role::Sim, Role::Learner, Role::Recorder, Role::Tool].into_iter().find(|r| *r as u32 == v)
    }

    pub fn as_str(self) -> &'static str {
        match self {
            Role::Evolver => "evolver",
            Role::Sim => "sim",
            Role::Learner => "learner",
            Role::Recorder => "recorder",
            Role::Tool => "tool",
        }
    }
}

/// Worker -> evolver, every heartbeat interval and after each finished job.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.Heartbeat.v2")]
pub struct Heartbeat {
    pub run_id: u64,
    /// Random per process start: a worker restarted under a used (role, id) is a new
    /// member to the evolver (the old one left; its unfinished jobs go back in line).
    pub incarnation: u64,
    /// Per-sender sequence number.
    pub sequence: u64,
    /// Jobs finished so far.
    pub jobs_done: u64,
    /// Jobs addressed to this worker it has received so far.
    pub jobs_received: u64,
    /// Samples this worker knows it lost (sequence gaps on what it consumes).
    pub lost_samples: u64,
    /// Env steps simulated (sims) or transitions in replay (learners).
    pub work_units: u64,
    /// [`Role`] as u32.
    pub role: u32,
    pub worker_id: u32,
    pub pid: u32,
    /// 1 while the worker is leaving: do not send it more work.
    pub leaving: u32,
}

/// What the run is doing, from the evolver.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum RunState {
    Running = 1,
    /// The goal was reached or the generations ran out: everyone leaves.
    Finished = 2,
    /// The evolver stopped on an error or a signal: everyone leaves.
    Aborted = 3,
}

impl RunState {
    pub fn from_u32(v: u32) -> Option<RunState> {
        [RunState::Running, RunState::Finished, RunState::Aborted].into_iter().find(|s| *s as u32 == v)
    }
}

/// Evolver -> everyone, every heartbeat interval: the evolver is alive, and where the run is.
#[repr(C)]
#[derive(Clone, Copy, Debug, Default, PartialEq, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.RunControl.v1")]
pub struct RunControl {
    pub run_id: u64,
    pub sequence: u64,
    pub episodes: u64,
    pub generation: u32,
    /// [`RunState`] as u32.
    pub state: u32,
    pub best_goal_distance: f32,
    pub reserved: u32,
}

/// Evolver -> recorder (and any tool): one member of a generation's population, sent
/// for every member once the generation's GA step has made it. One message per member
/// keeps the message fixed-size whatever `ga.population` is; `index` and `count` let a
/// consumer put a generation back together, and `sequence` gaps tell it what it lost.
#[repr(C)]
#[derive(Clone, Copy, Debug, Pod, Zeroable, ZeroCopySend)]
#[type_name("nsrl.PopulationMember.v1")]
pub struct PopulationMember {
    pub run_id: u64,
    /// Per-publisher sequence number, from 0.
    pub sequence: u64,
    pub policy_id: u64,
    pub generation: u32,
    /// Position in the population, 0..count.
    pub index: u32,
    /// Population size of this generation.
    pub count: u32,
    pub reserved: u32,
    pub params: [f32; PARAM_COUNT],
}
