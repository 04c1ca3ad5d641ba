//! One episode to a CSV file: `sim-pool rollout`.

use std::io::Write;
use std::path::Path;

use anyhow::Context;
use rand::Rng;
use shared::env::{EnvSpec, ACTION_BOUND, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::policy::Policy;

use crate::env::{episode_rng, Action, AntEnv, EpisodeEnd, Observation};

/// The RNG stream random actions are drawn from (the reset noise uses stream 0).
pub const RANDOM_ACTION_STREAM: u64 = 1;

/// Who picks the actions.
pub enum Controller {
    /// Uniform in [-ACTION_BOUND, ACTION_BOUND]^8, drawn from the episode seed.
    Random,
    Policy(Policy),
}

/// A whole episode: obs[0..=500], act[0..500].
pub struct Trajectory {
    pub obs: Vec<Observation>,
    pub act: Vec<Action>,
    pub end: EpisodeEnd,
}

pub fn rollout(spec: EnvSpec, seed: u64, controller: &Controller) -> anyhow::Result<Trajectory> {
    let mut env = AntEnv::new(spec)?;
    let mut obs = vec![[0.0; OBS_DIM]; EPISODE_STEPS + 1];
    let mut act = vec![[0.0; ACT_DIM]; EPISODE_STEPS];
    let end = match controller {
        Controller::Policy(policy) => env.run_episode(seed, &mut |o, a| policy.act(o, a), &mut obs, &mut act),
        Controller::Random => {
            let mut rng = episode_rng(seed, RANDOM_ACTION_STREAM);
            let mut draw = |_: &Observation, a: &mut Action| a.iter_mut().for_each(|x| *x = rng.gen_range(-ACTION_BOUND..=ACTION_BOUND));
            env.run_episode(seed, &mut draw, &mut obs, &mut act)
        }
    };
    Ok(Trajectory { obs, act, end })
}

/// `t,obs_0..obs_29,act_0..act_7`; row t holds obs[t] and act[t]; the last row holds
/// the final observation with empty action fields. Floats print in Rust's shortest
/// round-trip form, so the file reproduces the f32 values exactly.
pub fn write_csv(out: &mut impl Write, traj: &Trajectory) -> std::io::Result<()> {
    let mut header = vec!["t".to_string()];
    header.extend((0..OBS_DIM).map(|i| format!("obs_{i}")));
    header.extend((0..ACT_DIM).map(|i| format!("act_{i}")));
    writeln!(out, "{}", header.join(","))?;
    for (t, o) in traj.obs.iter().enumerate() {
        write!(out, "{t}")?;
        for v in o {
            write!(out, ",{v}")?;
        }
        match traj.act.get(t) {
            Some(a) => a.iter().try_for_each(|v| write!(out, ",{v}"))?,
            None => (0..ACT_DIM).try_for_each(|_| write!(out, ","))?,
        }
        writeln!(out)?;
    }
    Ok(())
}

pub fn write_csv_file(path: &Path, traj: &Trajectory) -> anyhow::Result<()> {
    let file = std::fs::File::create(path).with_context(|| format!("cannot create {}", path.display()))?;
    let mut out = std::io::BufWriter::new(file);
    write_csv(&mut out, traj).and_then(|_| out.flush()).with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use shared::env::EnvName;

    #[test]
    fn csv_has_501_rows_and_empty_final_actions() {
        let traj = rollout(EnvName::AntMaze.spec(), 3, &Controller::Random).unwrap();
        let mut buf = Vec::new();
        write_csv(&mut buf, &traj).unwrap();
        let text = String::from_utf8(buf).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + EPISODE_STEPS + 1);
        assert!(lines[0].starts_with("t,obs_0,obs_1,") && lines[0].ends_with(",obs_29,act_0,act_1,act_2,act_3,act_4,act_5,act_6,act_7"));
        let row1: Vec<&str> = lines[2].split(',').collect();
        assert_eq!(row1.len(), 1 + OBS_DIM + ACT_DIM);
        assert_eq!(row1[0], "1");
        assert_eq!(row1[1].parse::<f32>().unwrap(), traj.obs[1][0]);
        assert_eq!(row1[1 + OBS_DIM].parse::<f32>().unwrap(), traj.act[1][0]);
        let last: Vec<&str> = lines[EPISODE_STEPS + 1].split(',').collect();
        assert_eq!(last[0], "500");
        assert_eq!(last[30].parse::<f32>().unwrap(), 0.5);
        assert!(last[1 + OBS_DIM..].iter().all(|f| f.is_empty()));
        // Random actions are uniform in the action box and not all equal.
        let flat: Vec<f32> = traj.act.iter().flatten().copied().collect();
        assert!(flat.iter().all(|a| a.abs() <= ACTION_BOUND));
        assert!(flat.iter().any(|a| *a > 20.0) && flat.iter().any(|a| *a < -20.0));
    }
}
