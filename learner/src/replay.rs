//! The replay buffer: transitions (s, a, s', last) in flat contiguous arrays,
//! filled from whole episodes, sampled uniformly with a seeded RNG into reusable
//! tensors. Two RNGs: the reservoir's (KeepAll once full), consumed only by pushes,
//! so the same episodes pushed in the same order give the same buffer; and the
//! sampler's, which a learn job seeds afresh ([`ReplayBuffer::reseed_sampling`]). Rewards are not stored: they depend on the goal, which changes every
//! generation, so the update computes them from s' (docs/reference.md#ddpg).
//!
//! With hindsight relabelling on (`ddpg.hindsight` > 0) each transition also keeps a
//! goal its episode reached later: the torso (x, y) of a step drawn uniformly from
//! the ones after it, by a third RNG consumed only by pushes (so the buffer is still
//! a function of the episodes pushed, in order).

use anyhow::ensure;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::env::{ACT_DIM, OBS_DIM};
use tch::{Device, Kind, Tensor};

use crate::critic::GOAL_DIM;
use shared::config::{DdpgConfig, ReplayKind};

/// Storage grows in steps of at least this many transitions (then doubling, up to
/// the capacity), so a 2,000,000-transition buffer is not allocated up front.
const MIN_GROWTH: usize = 4096;
/// Keeps the reservoir's stream apart from the sampler's default one.
const RESERVOIR_STREAM_TAG: u64 = 0x7265_7365_7276_6f69;
/// Keeps the hindsight goals' stream apart from the other two.
const HINDSIGHT_STREAM_TAG: u64 = 0x6869_6e64_7369_6768;

/// One stored transition, borrowed from the buffer.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Transition<'a> {
    pub obs: &'a [f32; OBS_DIM],
    pub act: &'a [f32; ACT_DIM],
    pub next_obs: &'a [f32; OBS_DIM],
    /// The episode's last transition (the paper's i + 1 = T).
    pub last: bool,
}

pub struct ReplayBuffer {
    capacity: usize,
    kind: ReplayKind,
    reservoir_rng: ChaCha8Rng,
    sample_rng: ChaCha8Rng,
    /// Row i of each array is transition i: obs/next_obs OBS_DIM floats, act
    /// ACT_DIM, last one float (1.0 at an episode's end), ready to copy into tensors.
    obs: Vec<f32>,
    act: Vec<f32>,
    next_obs: Vec<f32>,
    last: Vec<f32>,
    /// Hindsight only (else None): per slot, a torso position its episode reached
    /// after it, and the RNG that draws which.
    later_goals: Option<(Vec<f32>, ChaCha8Rng)>,
    /// FIFO only: the slot of the oldest transition, overwritten next once full.
    head: usize,
    seen: u64,
    evicted: u64,
    skipped: u64,
}

impl ReplayBuffer {
    pub fn new(capacity: usize, kind: ReplayKind, seed: u64) -> ReplayBuffer {
        ReplayBuffer::with_hindsight(capacity, kind, seed, false)
    }

    /// `hindsight`: keep a later goal per transition for [`ReplayBuffer::sample_relabelled_into`].
    pub fn with_hindsight(capacity: usize, kind: ReplayKind, seed: u64, hindsight: bool) -> ReplayBuffer {
        assert!(capacity > 0, "a replay buffer needs a capacity > 0");
        ReplayBuffer {
            capacity,
            kind,
            // Apart from the sampler's, so sampling never shifts what pushes draw.
            reservoir_rng: ChaCha8Rng::seed_from_u64(seed ^ RESERVOIR_STREAM_TAG),
            sample_rng: ChaCha8Rng::seed_from_u64(seed),
            obs: Vec::new(),
            act: Vec::new(),
            next_obs: Vec::new(),
            last: Vec::new(),
            later_goals: hindsight.then(|| (Vec::new(), ChaCha8Rng::seed_from_u64(seed ^ HINDSIGHT_STREAM_TAG))),
            head: 0,
            seen: 0,
            evicted: 0,
            skipped: 0,
        }
    }

    pub fn from_config(config: &DdpgConfig, seed: u64) -> ReplayBuffer {
        ReplayBuffer::with_hindsight(config.replay_capacity, config.replay_kind, seed, config.hindsight > 0.0)
    }

    /// Whether transitions keep later goals to relabel with.
    pub fn keeps_later_goals(&self) -> bool {
        self.later_goals.is_some()
    }

    /// Adds a whole episode: `obs` has one row more than `act` (obs[i] -> act[i]
    /// -> obs[i + 1]); its final transition is marked last. Each transition is
    /// copied once, straight into the buffer's arrays.
    pub fn push_episode(&mut self, obs: &[[f32; OBS_DIM]], act: &[[f32; ACT_DIM]]) -> anyhow::Result<()> {
        ensure!(obs.len() == act.len() + 1, "an episode of {} actions needs {} observations, got {}", act.len(), act.len() + 1, obs.len());
        for (i, a) in act.iter().enumerate() {
            // Drawn whether or not the reservoir keeps the transition: the draws
            // depend only on the episodes pushed.
            let later = self.later_goals.as_mut().map(|(_, rng)| {
                let j = rng.gen_range(i + 1..obs.len());
                [obs[j][0], obs[j][1]]
            });
            self.push(&obs[i], a, &obs[i + 1], i + 1 == act.len(), later);
        }
        Ok(())
    }

    fn push(&mut self, obs: &[f32; OBS_DIM], act: &[f32; ACT_DIM], next_obs: &[f32; OBS_DIM], last: bool, later: Option<[f32; GOAL_DIM]>) {
        self.seen += 1;
        let len = self.len();
        let slot = if len < self.capacity {
            len
        } else {
            match self.kind {
                ReplayKind::Fifo => {
                    let slot = self.head;
                    self.head = (self.head + 1) % self.capacity;
                    slot
                }
                // Reservoir sampling (Algorithm R): the n-th transition replaces a
                // random slot with probability capacity / n, so every transition
                // seen so far is held with the same probability.
                ReplayKind::KeepAll => {
                    let j = self.reservoir_rng.gen_range(0..self.seen);
                    if j >= self.capacity as u64 {
                        self.skipped += 1;
                        return;
                    }
                    j as usize
                }
            }
        };
        if slot == len {
            let capacity = self.capacity;
            append(&mut self.obs, obs, capacity);
            append(&mut self.act, act, capacity);
            append(&mut self.next_obs, next_obs, capacity);
            append(&mut self.last, &[f32::from(u8::from(last))], capacity);
            if let (Some((goals, _)), Some(g)) = (self.later_goals.as_mut(), later) {
                append(goals, &g, capacity);
            }
        } else {
            self.evicted += 1;
            self.obs[slot * OBS_DIM..][..OBS_DIM].copy_from_slice(obs);
            self.act[slot * ACT_DIM..][..ACT_DIM].copy_from_slice(act);
            self.next_obs[slot * OBS_DIM..][..OBS_DIM].copy_from_slice(next_obs);
            self.last[slot] = f32::from(u8::from(last));
            if let (Some((goals, _)), Some(g)) = (self.later_goals.as_mut(), later) {
                goals[slot * GOAL_DIM..][..GOAL_DIM].copy_from_slice(&g);
            }
        }
    }

    /// Hindsight only: the later goal kept for the transition in `slot`.
    pub fn later_goal(&self, slot: usize) -> Option<[f32; GOAL_DIM]> {
        let (goals, _) = self.later_goals.as_ref()?;
        assert!(slot < self.len(), "slot {slot} of {}", self.len());
        Some([goals[slot * GOAL_DIM], goals[slot * GOAL_DIM + 1]])
    }

    /// Minibatch draws from here on come from `seed` (the reservoir is not touched).
    pub fn reseed_sampling(&mut self, seed: u64) {
        self.sample_rng = ChaCha8Rng::seed_from_u64(seed);
    }

    /// Transitions held now.
    pub fn len(&self) -> usize {
        self.last.len()
    }

    pub fn is_empty(&self) -> bool {
        self.last.is_empty()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    pub fn kind(&self) -> ReplayKind {
        self.kind
    }

    /// Transitions ever pushed.
    pub fn seen(&self) -> u64 {
        self.seen
    }

    /// Transitions stored and later overwritten.
    pub fn evicted(&self) -> u64 {
        self.evicted
    }

    /// KeepAll once full: transitions that reservoir sampling did not store.
    pub fn skipped(&self) -> u64 {
        self.skipped
    }

    /// The transition in storage slot `slot` (< len()).
    pub fn get(&self, slot: usize) -> Transition<'_> {
        assert!(slot < self.len(), "slot {slot} of {}", self.len());
        Transition {
            obs: self.obs[slot * OBS_DIM..][..OBS_DIM].try_into().expect("row length"),
            act: self.act[slot * ACT_DIM..][..ACT_DIM].try_into().expect("row length"),
            next_obs: self.next_obs[slot * OBS_DIM..][..OBS_DIM].try_into().expect("row length"),
            last: self.last[slot] != 0.0,
        }
    }

    /// Every held transition; for a FIFO, oldest first.
    pub fn iter(&self) -> impl Iterator<Item = Transition<'_>> + '_ {
        let start = if self.kind == ReplayKind::Fifo { self.head } else { 0 };
        (0..self.len()).map(move |k| self.get((start + k) % self.len()))
    }

    /// Fills `batch` with batch.size() transitions drawn uniformly with
    /// replacement (as the authors' code does).
    ///
    /// # Panics
    /// If the buffer is empty.
    pub fn sample_into(&mut self, batch: &mut Batch) {
        self.fill(batch, None);
    }

    /// [`ReplayBuffer::sample_into`], and each row's goal into `batch.goal()`: with
    /// probability `share` the transition's later goal, else `goal`. The transitions
    /// drawn are not those `sample_into` would draw from the same seed (each row
    /// draws its coin too).
    ///
    /// # Panics
    /// If the buffer is empty or keeps no later goals.
    pub fn sample_relabelled_into(&mut self, batch: &mut Batch, goal: [f32; GOAL_DIM], share: f64) {
        assert!(self.keeps_later_goals(), "a buffer made without hindsight has no later goals");
        self.fill(batch, Some((goal, share)));
    }

    fn fill(&mut self, batch: &mut Batch, relabel: Option<([f32; GOAL_DIM], f64)>) {
        assert!(!self.is_empty(), "cannot sample from an empty replay buffer");
        let len = self.len();
        let [obs, act, next_obs, last, goals] = batch.host_rows();
        for b in 0..last.len() {
            let i = self.sample_rng.gen_range(0..len);
            obs[b * OBS_DIM..][..OBS_DIM].copy_from_slice(&self.obs[i * OBS_DIM..][..OBS_DIM]);
            act[b * ACT_DIM..][..ACT_DIM].copy_from_slice(&self.act[i * ACT_DIM..][..ACT_DIM]);
            next_obs[b * OBS_DIM..][..OBS_DIM].copy_from_slice(&self.next_obs[i * OBS_DIM..][..OBS_DIM]);
            last[b] = self.last[i];
            if let Some((goal, share)) = relabel {
                let later = self.sample_rng.gen_bool(share);
                let g = if later { self.later_goal(i).expect("checked: later goals kept") } else { goal };
                goals[b * GOAL_DIM..][..GOAL_DIM].copy_from_slice(&g);
            }
        }
        batch.upload();
    }
}

/// Appends one row, growing the allocation by doubling but never past the
/// buffer's capacity (a plain Vec would round 2,000,000 rows up to 2^21).
fn append(v: &mut Vec<f32>, row: &[f32], capacity_rows: usize) {
    if v.len() == v.capacity() {
        let rows = v.len() / row.len();
        let grow = rows.max(MIN_GROWTH).min(capacity_rows - rows);
        v.reserve_exact(grow * row.len());
    }
    v.extend_from_slice(row);
}

/// One minibatch as tensors, allocated once and refilled by
/// [`ReplayBuffer::sample_into`]: obs [B, OBS_DIM], act [B, ACT_DIM],
/// next_obs [B, OBS_DIM], last [B, 1] (1.0 at an episode's last transition), and
/// goal [B, GOAL_DIM] (written by [`ReplayBuffer::sample_relabelled_into`] only).
pub struct Batch {
    /// On the training device.
    device_tensors: [Tensor; 5],
    /// Contiguous CPU f32 tensors the sampler writes into; the same storage as
    /// `device_tensors` on CPU, a staging copy otherwise.
    host_tensors: [Tensor; 5],
    on_cpu: bool,
}

impl Batch {
    pub fn new(size: usize, device: Device) -> Batch {
        assert!(size > 0, "a batch needs at least one row");
        let b = size as i64;
        let shapes = [[b, OBS_DIM as i64], [b, ACT_DIM as i64], [b, OBS_DIM as i64], [b, 1], [b, GOAL_DIM as i64]];
        let host_tensors = shapes.map(|s| Tensor::zeros(s, (Kind::Float, Device::Cpu)));
        let on_cpu = device == Device::Cpu;
        let device_tensors = if on_cpu {
            host_tensors.each_ref().map(Tensor::shallow_clone)
        } else {
            shapes.map(|s| Tensor::zeros(s, (Kind::Float, device)))
        };
        Batch { device_tensors, host_tensors, on_cpu }
    }

    pub fn size(&self) -> usize {
        self.host_tensors[3].size()[0] as usize
    }

    pub fn obs(&self) -> &Tensor {
        &self.device_tensors[0]
    }

    pub fn act(&self) -> &Tensor {
        &self.device_tensors[1]
    }

    pub fn next_obs(&self) -> &Tensor {
        &self.device_tensors[2]
    }

    pub fn last(&self) -> &Tensor {
        &self.device_tensors[3]
    }

    /// Each row's goal, from the last [`ReplayBuffer::sample_relabelled_into`].
    pub fn goal(&self) -> &Tensor {
        &self.device_tensors[4]
    }

    /// The host tensors' storage as slices, to be filled in place (no per-batch
    /// allocation, no extra copy on CPU).
    fn host_rows(&mut self) -> [&mut [f32]; 5] {
        self.host_tensors.each_mut().map(|t| {
            assert!(t.device() == Device::Cpu && t.kind() == Kind::Float && t.is_contiguous());
            let n = t.numel();
            // SAFETY: `t` is a contiguous CPU f32 tensor of n elements created by
            // Batch::new and never resized. The storage is shared only with the
            // matching device tensor (on CPU), which is read by torch ops between
            // samples, never concurrently with this write: the &mut self borrow
            // covers the slice's whole life, and the previous update's autograd
            // graph has been consumed by its backward passes before the next sample.
            unsafe { std::slice::from_raw_parts_mut(t.data_ptr() as *mut f32, n) }
        })
    }

    /// Moves freshly written host rows to the device (nothing to do on CPU).
    fn upload(&mut self) {
        if !self.on_cpu {
            for (d, h) in self.device_tensors.iter_mut().zip(&self.host_tensors) {
                d.copy_(h);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::HashMap;

    /// Episode `e` of `n` transitions; obs[i][0] = 1000 e + i identifies the
    /// state, the other entries are derived from it so a mixed-up row shows.
    fn episode(e: usize, n: usize) -> (Vec<[f32; OBS_DIM]>, Vec<[f32; ACT_DIM]>) {
        let obs = (0..=n).map(|i| std::array::from_fn(|k| (1000 * e + i) as f32 + k as f32 * 0.001)).collect();
        let act = (0..n).map(|i| std::array::from_fn(|k| -((1000 * e + i) as f32) - k as f32 * 0.01)).collect();
        (obs, act)
    }

    fn id(t: &Transition) -> usize {
        t.obs[0] as usize
    }

    #[test]
    fn fifo_evicts_oldest_first_and_keeps_capacity() {
        let mut r = ReplayBuffer::new(7, ReplayKind::Fifo, 0);
        for e in 0..3 {
            let (o, a) = episode(e, 4);
            r.push_episode(&o, &a).unwrap();
        }
        assert_eq!((r.len(), r.seen(), r.evicted(), r.skipped()), (7, 12, 5, 0));
        // The last 7 of the 12 pushed, oldest first: episode 1's steps 1..4, episode 2's 0..4.
        let ids: Vec<usize> = r.iter().map(|t| id(&t)).collect();
        assert_eq!(ids, [1001, 1002, 1003, 2000, 2001, 2002, 2003]);
        let lasts: Vec<bool> = r.iter().map(|t| t.last).collect();
        assert_eq!(lasts, [false, false, true, false, false, false, true]);
    }

    #[test]
    fn transitions_are_stored_whole() {
        let mut r = ReplayBuffer::new(100, ReplayKind::KeepAll, 0);
        let (o, a) = episode(3, 5);
        r.push_episode(&o, &a).unwrap();
        assert_eq!(r.len(), 5);
        for (i, t) in r.iter().enumerate() {
            assert_eq!((t.obs, t.act, t.next_obs, t.last), (&o[i], &a[i], &o[i + 1], i == 4));
        }
        let err = r.push_episode(&o[..3], &a).unwrap_err().to_string();
        assert!(err.contains("needs 6 observations, got 3"), "{err}");
    }

    #[test]
    fn keep_all_stays_at_capacity_and_samples_every_episode_alike() {
        let cap = 2000;
        let mut r = ReplayBuffer::new(cap, ReplayKind::KeepAll, 1);
        let episodes = 20;
        let steps = 500;
        for e in 0..episodes {
            let (o, a) = episode(e, steps);
            r.push_episode(&o, &a).unwrap();
        }
        let seen = (episodes * steps) as u64;
        assert_eq!(r.len(), cap);
        assert_eq!(r.seen(), seen);
        assert_eq!(r.evicted() + r.skipped(), seen - cap as u64);
        // A uniform sample of all 10,000: each episode holds ~cap / 20 = 100.
        // A FIFO (only the last 4 episodes) or a drop-when-full buffer (only the
        // first 4) would fail this.
        let mut per_episode: HashMap<usize, usize> = HashMap::new();
        for t in r.iter() {
            *per_episode.entry(id(&t) / 1000).or_default() += 1;
        }
        for e in 0..episodes {
            let n = per_episode.get(&e).copied().unwrap_or(0);
            assert!((60..=140).contains(&n), "episode {e} holds {n} of {cap}");
        }
    }

    #[test]
    fn samples_are_exactly_pushed_transitions() {
        let mut r = ReplayBuffer::new(50, ReplayKind::Fifo, 42);
        let mut pushed = HashMap::new();
        for e in 0..4 {
            let (o, a) = episode(e, 20);
            r.push_episode(&o, &a).unwrap();
            for i in 0..20 {
                pushed.insert(1000 * e + i, (o[i], a[i], o[i + 1], i == 19));
            }
        }
        let held: std::collections::HashSet<usize> = r.iter().map(|t| id(&t)).collect();
        let mut batch = Batch::new(64, Device::Cpu);
        let mut drawn = std::collections::HashSet::new();
        for _ in 0..20 {
            r.sample_into(&mut batch);
            let obs: Vec<f32> = Vec::try_from(&batch.obs().reshape([-1])).unwrap();
            let act: Vec<f32> = Vec::try_from(&batch.act().reshape([-1])).unwrap();
            let next: Vec<f32> = Vec::try_from(&batch.next_obs().reshape([-1])).unwrap();
            let last: Vec<f32> = Vec::try_from(&batch.last().reshape([-1])).unwrap();
            for b in 0..64 {
                let k = obs[b * OBS_DIM] as usize;
                assert!(held.contains(&k), "sampled {k}, which the FIFO no longer holds");
                let (o, a, o2, l) = &pushed[&k];
                assert_eq!(&obs[b * OBS_DIM..][..OBS_DIM], o);
                assert_eq!(&act[b * ACT_DIM..][..ACT_DIM], a);
                assert_eq!(&next[b * OBS_DIM..][..OBS_DIM], o2);
                assert_eq!(last[b] == 1.0, *l);
                drawn.insert(k);
            }
        }
        // 1280 draws from 50 held: uniform sampling reaches (nearly) all of them.
        assert!(drawn.len() >= 45, "only {} of 50 transitions ever drawn", drawn.len());
    }

    #[test]
    fn sampling_is_seeded() {
        let draw = |seed| {
            let mut r = ReplayBuffer::new(100, ReplayKind::KeepAll, seed);
            let (o, a) = episode(0, 100);
            r.push_episode(&o, &a).unwrap();
            let mut batch = Batch::new(16, Device::Cpu);
            r.sample_into(&mut batch);
            Vec::<f32>::try_from(&batch.obs().reshape([-1])).unwrap()
        };
        assert_eq!(draw(5), draw(5));
        assert_ne!(draw(5), draw(6));
    }

    #[test]
    fn reseeded_sampling_repeats_its_draws_and_leaves_the_reservoir_alone() {
        let fill = |r: &mut ReplayBuffer, from: usize| {
            for e in from..from + 5 {
                let (o, a) = episode(e, 100);
                r.push_episode(&o, &a).unwrap();
            }
        };
        let draw = |r: &mut ReplayBuffer| {
            let mut batch = Batch::new(16, Device::Cpu);
            r.sample_into(&mut batch);
            Vec::<f32>::try_from(&batch.obs().reshape([-1])).unwrap()
        };
        // Two buffers of one seed, one sampled in between: after the same pushes
        // they hold the same transitions (sampling never moves the reservoir) ...
        let (mut a, mut b) = (ReplayBuffer::new(300, ReplayKind::KeepAll, 1), ReplayBuffer::new(300, ReplayKind::KeepAll, 1));
        fill(&mut a, 0);
        fill(&mut b, 0);
        draw(&mut a);
        fill(&mut a, 5);
        fill(&mut b, 5);
        assert!(a.skipped() > 0, "the reservoir never had to choose");
        assert!(a.iter().eq(b.iter()));
        // ... and reseeded alike they draw alike, whatever each drew before.
        a.reseed_sampling(9);
        b.reseed_sampling(9);
        assert_eq!(draw(&mut a), draw(&mut b));
        a.reseed_sampling(9);
        let again = draw(&mut a);
        b.reseed_sampling(10);
        assert_ne!(again, draw(&mut b));
    }

    #[test]
    fn later_goals_are_positions_the_same_episode_reached_after_the_transition() {
        // Capacity below the pushes: the reservoir evicts, and goals move with their slots.
        let mut r = ReplayBuffer::with_hindsight(150, ReplayKind::KeepAll, 3, true);
        for e in 1..5 {
            let (o, a) = episode(e, 50);
            r.push_episode(&o, &a).unwrap();
        }
        assert!(r.evicted() > 0);
        let mut steps_ahead = std::collections::BTreeSet::new();
        for slot in 0..r.len() {
            let t = r.get(slot);
            let [x, y] = r.later_goal(slot).unwrap();
            let (state, later) = (id(&t), x as usize);
            assert_eq!(later / 1000, state / 1000, "slot {slot}: goal from another episode");
            assert!(later > state && later <= state / 1000 * 1000 + 50, "slot {slot}: state {state}, goal {later}");
            assert_eq!(y, x + 0.001, "the goal is obs[0..2] of one step");
            steps_ahead.insert(later - state);
        }
        assert!(steps_ahead.contains(&1) && steps_ahead.len() > 20, "{steps_ahead:?}");
        assert_eq!(ReplayBuffer::new(10, ReplayKind::Fifo, 3).later_goal(0), None);
    }

    #[test]
    fn relabelled_batches_take_the_later_goal_at_the_given_share() {
        let goal = [-7.0, -8.0];
        let share_of_later = |share: f64| {
            let mut r = ReplayBuffer::with_hindsight(1000, ReplayKind::Fifo, 4, true);
            let (o, a) = episode(1, 200);
            r.push_episode(&o, &a).unwrap();
            let mut batch = Batch::new(4000, Device::Cpu);
            r.sample_relabelled_into(&mut batch, goal, share);
            let obs = Vec::<f32>::try_from(&batch.obs().select(1, 0)).unwrap();
            let goals = Vec::<f32>::try_from(&batch.goal().reshape([-1])).unwrap();
            let mut later = 0;
            for (s, g) in obs.iter().zip(goals.chunks(2)) {
                if g == goal {
                    continue;
                }
                // Not the job's goal: a later position of the row's own episode.
                assert!(g[0] > *s && g[0] <= 1200.0 && g[1] == g[0] + 0.001, "state {s}, goal {g:?}");
                later += 1;
            }
            later as f64 / obs.len() as f64
        };
        assert_eq!(share_of_later(0.0), 0.0);
        assert_eq!(share_of_later(1.0), 1.0);
        // 4000 rows at 0.5: the standard error is 0.008.
        let half = share_of_later(0.5);
        assert!((half - 0.5).abs() < 0.04, "{half}");
    }

    #[test]
    fn later_goals_depend_only_on_the_episodes_pushed() {
        let goals = |sample_between: bool| {
            let mut r = ReplayBuffer::with_hindsight(500, ReplayKind::Fifo, 8, true);
            let mut batch = Batch::new(8, Device::Cpu);
            for e in 0..3 {
                let (o, a) = episode(e, 100);
                r.push_episode(&o, &a).unwrap();
                if sample_between {
                    r.sample_relabelled_into(&mut batch, [0.0, 0.0], 0.5);
                }
            }
            (0..r.len()).map(|s| r.later_goal(s).unwrap()).collect::<Vec<_>>()
        };
        assert_eq!(goals(false), goals(true));
    }
}
