//! Checks of what enters a process from another one: one function per message type.
//! A message that fails its check is counted and dropped where it arrives; it never
//! ends a run, enters the archive or a replay, or reaches a policy. The transport
//! (iceoryx2) guarantees the size and type name; these check the values.
//!
//! Messages of another run (`run_id`) are not invalid, only not ours: callers filter
//! them before these checks.

use std::collections::BTreeSet;
use std::fmt;

use crate::env::{EPISODE_STEPS, ACTION_BOUND};
use crate::messages::{EvalJob, Heartbeat, LearnJob, LearnResult, PopulationMember, Role, RunControl, RunState};
use crate::policy::PARAM_COUNT;
use crate::slab::{env_from_code, JobKind, SlabHeader, TrajectorySlab};

/// Why a message was refused.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Invalid(pub String);

impl fmt::Display for Invalid {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Invalid {}

fn invalid(message: impl Into<String>) -> Result<(), Invalid> {
    Err(Invalid(message.into()))
}

/// Largest coordinate a BC or a goal may have: the mazes span a few dozen units;
/// anything far beyond is a broken sender, not an ant.
pub const MAX_COORDINATE: f32 = 1.0e4;

/// Policy weights: all finite. A non-finite policy is never evaluated or trained.
pub fn params(params: &[f32]) -> Result<(), Invalid> {
    if params.len() != PARAM_COUNT {
        return invalid(format!("{} parameters, a policy has {PARAM_COUNT}", params.len()));
    }
    match params.iter().position(|p| !p.is_finite()) {
        Some(i) => invalid(format!("parameter {i} is {}", params[i])),
        None => Ok(()),
    }
}

fn finite_point(what: &str, p: [f32; 2]) -> Result<(), Invalid> {
    if p.iter().all(|c| c.is_finite() && c.abs() <= MAX_COORDINATE) {
        Ok(())
    } else {
        invalid(format!("{what} ({}, {}) is not a finite point within {MAX_COORDINATE} of the origin", p[0], p[1]))
    }
}

/// A slab's header: what the evolver reads of a slab (it never touches the arrays).
pub fn slab_header(h: &SlabHeader) -> Result<(), Invalid> {
    if h.steps as usize > EPISODE_STEPS {
        return invalid(format!("claims {} steps; a slab holds at most {EPISODE_STEPS}", h.steps));
    }
    if JobKind::from_u32(h.job_kind).is_none() {
        return invalid(format!("unknown job kind {}", h.job_kind));
    }
    if env_from_code(h.env).is_none() {
        return invalid(format!("unknown env code {}", h.env));
    }
    if h.success > 1 {
        return invalid(format!("success flag {} is neither 0 nor 1", h.success));
    }
    finite_point("final BC", h.final_bc)?;
    if !h.final_torso_z.is_finite() {
        return invalid(format!("final torso z is {}", h.final_torso_z));
    }
    if !(h.goal_distance.is_finite() && h.goal_distance >= 0.0) {
        return invalid(format!("goal distance is {}", h.goal_distance));
    }
    if !(h.sim_seconds.is_finite() && h.sim_seconds >= 0.0) {
        return invalid(format!("sim seconds is {}", h.sim_seconds));
    }
    Ok(())
}

/// A whole slab: its header, and the steps it claims, all finite, with actions
/// inside the motors' range. What learners and the recorder take.
pub fn slab(s: &TrajectorySlab) -> Result<(), Invalid> {
    slab_header(&s.header)?;
    let steps = s.header.steps as usize;
    if let Some(t) = s.obs[..=steps].iter().position(|o| o.iter().any(|v| !v.is_finite())) {
        return invalid(format!("observation {t} is not finite"));
    }
    if let Some(t) = s.act[..steps].iter().position(|a| a.iter().any(|v| !(v.is_finite() && v.abs() <= ACTION_BOUND))) {
        return invalid(format!("action {t} is not finite or outside ±{ACTION_BOUND}"));
    }
    Ok(())
}

/// An evaluation job, for a sim that runs `env_code`.
pub fn eval_job(j: &EvalJob, env_code: u32) -> Result<(), Invalid> {
    if j.env != env_code {
        return invalid(format!("is for env code {}, this sim runs env code {env_code}", j.env));
    }
    match JobKind::from_u32(j.job_kind) {
        Some(JobKind::Population | JobKind::Improved | JobKind::Bench) => {}
        _ => return invalid(format!("job kind {} is not one a sim runs", j.job_kind)),
    }
    params(&j.params)
}

/// An improvement job, for a learner.
pub fn learn_job(j: &LearnJob, max_steps: u32) -> Result<(), Invalid> {
    finite_point("goal", j.goal)?;
    if j.steps > max_steps {
        return invalid(format!("asks for {} DDPG steps, more than the {max_steps} this run allows", j.steps));
    }
    params(&j.params)
}

/// A learner's answer to a job that asked for `steps` updates: finite weights, and
/// diagnostics that say what ran: with updates, finite losses and mean Q (a squared
/// error is never negative) from a replay that held something, timed within the
/// job; without, NaN losses and no training time.
pub fn learn_result(r: &LearnResult, steps: u32) -> Result<(), Invalid> {
    let time = |what: &str, s: f32| if s.is_finite() && s >= 0.0 { Ok(()) } else { invalid(format!("{what} is {s}")) };
    time("seconds", r.seconds)?;
    params(&r.params)?;
    time("train seconds", r.train_seconds)?;
    if r.train_seconds > r.seconds {
        return invalid(format!("claims {} s of training in a job of {} s", r.train_seconds, r.seconds));
    }
    if r.updates > steps {
        return invalid(format!("claims {} updates; the job asked for {steps}", r.updates));
    }
    let losses = [("critic loss", r.critic_loss), ("actor loss", r.actor_loss), ("mean Q", r.mean_q)];
    if r.updates == 0 {
        if let Some((what, v)) = losses.iter().find(|(_, v)| !v.is_nan()) {
            return invalid(format!("{what} is {v} from no update"));
        }
        if r.train_seconds > 0.0 {
            return invalid(format!("claims {} s of training for no update", r.train_seconds));
        }
        return Ok(());
    }
    if let Some((what, v)) = losses.iter().find(|(_, v)| !v.is_finite()) {
        return invalid(format!("{what} is {v} after {} updates", r.updates));
    }
    if r.critic_loss < 0.0 {
        return invalid(format!("critic loss {} is negative (a mean squared error)", r.critic_loss));
    }
    if r.replay_size == 0 {
        return invalid(format!("claims {} updates from an empty replay", r.updates));
    }
    Ok(())
}

/// A worker's heartbeat.
pub fn heartbeat(h: &Heartbeat) -> Result<(), Invalid> {
    match Role::from_u32(h.role) {
        Some(Role::Evolver) | None => invalid(format!("role {} is not a worker's", h.role)),
        Some(_) if h.leaving > 1 => invalid(format!("leaving flag {} is neither 0 nor 1", h.leaving)),
        Some(_) => Ok(()),
    }
}

/// The evolver's run control.
pub fn run_control(c: &RunControl) -> Result<(), Invalid> {
    if RunState::from_u32(c.state).is_none() {
        return invalid(format!("unknown run state {}", c.state));
    }
    Ok(())
}

/// A population member, for the recorder: its place in a population of at most
/// `max_population` (a count beyond it would make the recorder allocate it).
pub fn population_member(m: &PopulationMember, max_population: u32) -> Result<(), Invalid> {
    if m.count == 0 || m.count > max_population {
        return invalid(format!("claims a population of {}; this run's is at most {max_population}", m.count));
    }
    if m.index >= m.count {
        return invalid(format!("index {} is outside its population of {}", m.index, m.count));
    }
    params(&m.params)
}

/// Refused messages of one kind: counted, and logged once per sender so a broken
/// peer cannot flood the log.
#[derive(Clone, Debug, Default)]
pub struct Refusals {
    count: u64,
    logged: BTreeSet<(u32, u32)>,
}

impl Refusals {
    /// Counts a refused `what` (e.g. "slab") from `sender` (a role and id) and logs
    /// the first one of each sender on stderr, prefixed with `me`.
    pub fn refuse(&mut self, me: &str, what: &str, sender: (Role, u32), why: &Invalid) {
        self.count += 1;
        if self.logged.insert((sender.0 as u32, sender.1)) {
            tracing::warn!(
                "{me}: refused a {what} from {} {}: {why} (later bad ones from it are counted, not logged)",
                sender.0.as_str(),
                sender.1
            );
        }
    }

    pub fn count(&self) -> u64 {
        self.count
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::slab::env_code;
    use crate::env::EnvName;

    fn good_header() -> SlabHeader {
        SlabHeader {
            run_id: 1,
            job_id: 0,
            policy_id: 0,
            episode_seed: 0,
            sequence: 0,
            generation: 0,
            job_kind: JobKind::Population as u32,
            env: env_code(EnvName::AntMaze),
            steps: EPISODE_STEPS as u32,
            sim_id: 0,
            success: 0,
            final_bc: [1.0, 2.0],
            final_torso_z: 0.5,
            goal_distance: 3.0,
            sim_seconds: 0.1,
            reserved: 0,
        }
    }

    #[test]
    fn slab_headers_out_of_range_or_not_finite_are_refused() {
        assert_eq!(slab_header(&good_header()), Ok(()));
        type Spoil = fn(&mut SlabHeader);
        let cases: [(Spoil, &str); 8] = [
            (|h| h.steps = 501, "501 steps"),
            (|h| h.job_kind = 0, "job kind"),
            (|h| h.env = 9, "env code"),
            (|h| h.success = 2, "success"),
            (|h| h.final_bc[0] = f32::NAN, "final BC"),
            (|h| h.final_bc[1] = 1e9, "final BC"),
            (|h| h.goal_distance = f32::INFINITY, "goal distance"),
            (|h| h.sim_seconds = -1.0, "sim seconds"),
        ];
        for (spoil, fragment) in cases {
            let mut h = good_header();
            spoil(&mut h);
            let why = slab_header(&h).unwrap_err();
            assert!(why.0.contains(fragment), "{why} lacks {fragment:?}");
        }
    }

    #[test]
    fn slab_arrays_are_checked_up_to_the_steps_they_claim() {
        let mut s: Box<TrajectorySlab> = bytemuck::zeroed_box();
        s.header = good_header();
        s.header.steps = 10;
        assert_eq!(slab(&s), Ok(()));
        // Past the claimed steps nothing is read.
        s.obs[11][0] = f32::NAN;
        s.act[10][0] = f32::NAN;
        assert_eq!(slab(&s), Ok(()));
        s.obs[10][3] = f32::NAN;
        assert!(slab(&s).unwrap_err().0.contains("observation 10"));
        s.obs[10][3] = 0.0;
        s.act[9][7] = 31.0;
        assert!(slab(&s).unwrap_err().0.contains("action 9"));
    }

    #[test]
    fn jobs_results_and_members_need_finite_weights_and_sane_fields() {
        let mut job: Box<EvalJob> = bytemuck::zeroed_box();
        job.env = env_code(EnvName::AntPush);
        job.job_kind = JobKind::Population as u32;
        assert_eq!(eval_job(&job, env_code(EnvName::AntPush)), Ok(()));
        assert!(eval_job(&job, env_code(EnvName::AntMaze)).unwrap_err().0.contains("env code"));
        job.job_kind = JobKind::Replayed as u32;
        assert!(eval_job(&job, env_code(EnvName::AntPush)).is_err());
        job.job_kind = JobKind::Improved as u32;
        job.params[6000] = f32::NAN;
        assert!(eval_job(&job, env_code(EnvName::AntPush)).unwrap_err().0.contains("parameter 6000"));

        let mut learn: Box<LearnJob> = bytemuck::zeroed_box();
        learn.steps = 100;
        assert_eq!(learn_job(&learn, 100), Ok(()));
        assert!(learn_job(&learn, 99).is_err());
        learn.goal = [f32::NAN, 0.0];
        assert!(learn_job(&learn, 100).unwrap_err().0.contains("goal"));

        let mut result = no_update_result();
        assert_eq!(learn_result(&result, 20), Ok(()), "NaN losses say no update ran");
        result.params[0] = f32::NEG_INFINITY;
        assert!(learn_result(&result, 20).unwrap_err().0.contains("parameter 0"));

        let mut member: Box<PopulationMember> = bytemuck::zeroed_box();
        member.count = 50;
        member.index = 49;
        assert_eq!(population_member(&member, 50), Ok(()));
        member.count = u32::MAX;
        assert!(population_member(&member, 50).unwrap_err().0.contains("population of 4294967295"));
        member.count = 50;
        member.index = 50;
        assert!(population_member(&member, 50).is_err());
    }

    /// An answer that ran no update: NaN losses, no training time.
    fn no_update_result() -> Box<LearnResult> {
        let mut r: Box<LearnResult> = bytemuck::zeroed_box();
        (r.critic_loss, r.actor_loss, r.mean_q) = (f32::NAN, f32::NAN, f32::NAN);
        r.seconds = 0.5;
        r
    }

    /// An answer of 20 updates from a replay of 1000 transitions.
    fn trained_result() -> Box<LearnResult> {
        let mut r = no_update_result();
        (r.critic_loss, r.actor_loss, r.mean_q) = (0.25, 3.0, -3.0);
        (r.updates, r.train_seconds, r.replay_size) = (20, 0.4, 1000);
        r
    }

    #[test]
    fn learn_results_diagnostics_must_say_what_ran() {
        assert_eq!(learn_result(&trained_result(), 20), Ok(()));
        type Spoil = fn(&mut LearnResult);
        let cases: [(Spoil, &str); 11] = [
            (|r| r.critic_loss = f32::NAN, "critic loss is NaN after 20 updates"),
            (|r| r.actor_loss = f32::INFINITY, "actor loss is inf"),
            (|r| r.mean_q = f32::NEG_INFINITY, "mean Q is -inf"),
            (|r| r.critic_loss = -0.5, "negative"),
            (|r| r.updates = 21, "21 updates; the job asked for 20"),
            (|r| r.replay_size = 0, "empty replay"),
            (|r| r.train_seconds = f32::NAN, "train seconds is NaN"),
            (|r| r.train_seconds = -1.0, "train seconds is -1"),
            (|r| r.train_seconds = 0.6, "0.6 s of training in a job of 0.5 s"),
            (|r| r.seconds = f32::INFINITY, "seconds is inf"),
            (|r| r.updates = 0, "critic loss is 0.25 from no update"),
        ];
        for (spoil, fragment) in cases {
            let mut r = trained_result();
            spoil(&mut r);
            let why = learn_result(&r, 20).unwrap_err();
            assert!(why.0.contains(fragment), "{why} lacks {fragment:?}");
        }
        let mut idle = no_update_result();
        idle.train_seconds = 0.1;
        assert!(learn_result(&idle, 20).unwrap_err().0.contains("for no update"));
    }

    #[test]
    fn heartbeats_and_control_need_known_codes() {
        let beat = Heartbeat { role: Role::Sim as u32, ..Heartbeat::default() };
        assert_eq!(heartbeat(&beat), Ok(()));
        assert!(heartbeat(&Heartbeat { role: 77, ..beat }).is_err());
        assert!(heartbeat(&Heartbeat { role: Role::Evolver as u32, ..beat }).is_err());
        assert!(heartbeat(&Heartbeat { leaving: 5, ..beat }).is_err());
        assert_eq!(run_control(&RunControl { state: RunState::Running as u32, ..RunControl::default() }), Ok(()));
        assert!(run_control(&RunControl { state: 0, ..RunControl::default() }).is_err());
    }

    #[test]
    fn refusals_count_every_one_and_log_each_sender_once() {
        let mut r = Refusals::default();
        let why = Invalid("x".into());
        r.refuse("evolver", "slab", (Role::Sim, 1), &why);
        r.refuse("evolver", "slab", (Role::Sim, 1), &why);
        r.refuse("evolver", "slab", (Role::Sim, 2), &why);
        assert_eq!(r.count(), 3);
        assert_eq!(r.logged.len(), 2);
    }
}
