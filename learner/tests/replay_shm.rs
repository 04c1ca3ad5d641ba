//! The learner's replay fed from real iceoryx2 shared memory: a test publisher
//! plays the sims, the learner's own ingestion code reads the slabs in place.
//! Each test has its own run (RunId::random) and builds the run's iceoryx2 config
//! in memory, since a process can load only one global config.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use shared::config::{Algo, Preset, RunConfig, RunSection};
use shared::env::{EnvName, ACT_DIM, EPISODE_STEPS, OBS_DIM};
use shared::services::{send_in_place, Endpoint, Pub};
use shared::slab::{JobKind, SlabHeader, TrajectorySlab};
use shared::transport::{self, RunId};
use tch::Device;

use learner::serve::Learner;

fn run_config(run: RunId) -> RunConfig {
    let section = RunSection {
        run_id: run.hex(),
        env: EnvName::AntMaze,
        algo: Algo::NsRl,
        preset: String::new(),
        seed: 11,
        generations: 1,
        success_threshold: 5.0,
        stop_at_goal: false,
        checkpoint_every: 1,
    };
    RunConfig::from_preset(section, Preset::Paper)
}

/// A run's learner and a publisher playing its sims, on one in-memory config.
struct Bench {
    run: RunId,
    iox: iceoryx2::config::Config,
    learner: Option<Learner>,
    publisher: Option<(Endpoint, Pub<TrajectorySlab>)>,
}

impl Bench {
    fn new() -> Bench {
        tch::set_num_threads(1);
        let run = RunId::random();
        let cfg = run_config(run);
        let iox = transport::iceoryx_config(run).unwrap();
        let learner = Learner::new(&cfg, &iox, 3, Device::Cpu).unwrap();
        let ep = Endpoint::new(transport::create_node(&iox, "fake-sims").unwrap(), cfg.transport.clone());
        let publisher = ep.publisher::<TrajectorySlab>().unwrap();
        Bench { run, iox, learner: Some(learner), publisher: Some((ep, publisher)) }
    }

    fn learner(&mut self) -> &mut Learner {
        self.learner.as_mut().unwrap()
    }

    /// Publishes a slab written in place; returns copies of its obs and act rows.
    fn publish(&self, run_id: u64, sim_id: u32, sequence: u64, job_id: u64, steps: usize, rng: &mut ChaCha8Rng) -> (Vec<[f32; OBS_DIM]>, Vec<[f32; ACT_DIM]>) {
        let (_, publisher) = self.publisher.as_ref().unwrap();
        send_in_place(publisher, |slab: &mut TrajectorySlab| {
            // Any finite bit pattern (non-finite ones are refused), actions within
            // the motors' range: the replay must move bits, not values.
            let finite = |rng: &mut ChaCha8Rng, bound: f32| loop {
                let v = f32::from_bits(rng.gen());
                if v.is_finite() && v.abs() <= bound {
                    return v;
                }
            };
            for row in slab.obs.iter_mut() {
                row.iter_mut().for_each(|v| *v = finite(rng, f32::MAX));
            }
            for row in slab.act.iter_mut() {
                row.iter_mut().for_each(|v| *v = finite(rng, shared::env::ACTION_BOUND));
            }
            slab.header = SlabHeader {
                run_id,
                job_id,
                policy_id: 1,
                episode_seed: 0,
                sequence,
                generation: 0,
                job_kind: JobKind::Population as u32,
                env: 1,
                steps: steps as u32,
                sim_id,
                success: 0,
                final_bc: [0.0; 2],
                final_torso_z: 0.0,
                goal_distance: 0.0,
                sim_seconds: 0.0,
                reserved: 0,
            };
            (slab.obs[..=steps].to_vec(), slab.act[..steps].to_vec())
        })
        .unwrap()
    }
}

impl Drop for Bench {
    fn drop(&mut self) {
        // Ports and nodes first, then what iceoryx2 keeps per prefix.
        self.learner.take();
        self.publisher.take();
        let _ = transport::remove_run_leftovers(&self.iox, self.run);
    }
}

fn bits<const N: usize>(row: &[f32; N]) -> [u32; N] {
    row.map(f32::to_bits)
}

#[test]
fn replay_holds_exactly_the_published_transitions() {
    let mut bench = Bench::new();
    let run_id = bench.run.0;
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    // Two sims interleaved and finishing out of job order, one partial episode,
    // and a slab of another run.
    let mut expected = vec![Default::default(); 5];
    for (sim, seq, job, steps) in [(0, 0, 1, EPISODE_STEPS), (1, 0, 0, EPISODE_STEPS), (0, 1, 2, 123), (1, 1, 4, EPISODE_STEPS), (0, 2, 3, 1)] {
        expected[job as usize] = bench.publish(run_id, sim, seq, job, steps, &mut rng);
        if sim == 1 && seq == 0 {
            bench.publish(run_id ^ 1, 0, 0, 0, EPISODE_STEPS, &mut rng);
        }
    }
    assert_eq!(bench.learner().drain_slabs().unwrap(), 5);
    let learner = bench.learner();
    let total: usize = expected.iter().map(|(_, act)| act.len()).sum();
    assert_eq!(total, 3 * EPISODE_STEPS + 124);
    let replay = learner.ddpg().replay();
    assert_eq!(replay.len(), total);
    assert_eq!(replay.seen(), total as u64);
    // Below its capacity the paper's keep-all replay holds transitions in job order.
    let mut held = replay.iter();
    for (e, (obs, act)) in expected.iter().enumerate() {
        for i in 0..act.len() {
            let t = held.next().expect("a transition per published step");
            assert_eq!(bits(t.obs), bits(&obs[i]), "episode {e} step {i}: s");
            assert_eq!(bits(t.act), bits(&act[i]), "episode {e} step {i}: a");
            assert_eq!(bits(t.next_obs), bits(&obs[i + 1]), "episode {e} step {i}: s'");
            assert_eq!(t.last, i + 1 == act.len(), "episode {e} step {i}: last");
        }
    }
    assert!(held.next().is_none());
    drop(held);
    assert_eq!((learner.ingest().slabs(), learner.ingest().lost()), (5, 0));
    // Nothing left to read.
    assert_eq!(learner.drain_slabs().unwrap(), 0);
}

#[test]
fn a_learner_that_falls_behind_loses_the_oldest_slabs_and_counts_them() {
    let mut bench = Bench::new();
    let run_id = bench.run.0;
    let buffer = run_config(bench.run).transport.slab_buffer;
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    // The sim's first slab is where its sequence starts for this learner.
    bench.publish(run_id, 4, 0, 0, 10, &mut rng);
    assert_eq!(bench.learner().drain_slabs().unwrap(), 1);
    let extra = 5;
    let mut sent = Vec::new();
    for seq in 1..=(buffer + extra) as u64 {
        sent.push(bench.publish(run_id, 4, seq, seq, 10, &mut rng));
    }
    // Safe overflow: the subscriber's buffer kept the newest `buffer` slabs.
    assert_eq!(bench.learner().drain_slabs().unwrap(), buffer);
    assert_eq!(bench.learner().ingest().lost(), extra as u64);
    let first_kept = &sent[extra].0[0];
    let replay = bench.learner().ddpg().replay();
    assert_eq!(bits(replay.get(10).obs), bits(first_kept), "the oldest slabs were the ones dropped");
    // A gap inside a sim's sequence counts too; a restarted sim (sequence 0 again) does not.
    let next = (buffer + extra + 1) as u64;
    bench.publish(run_id, 4, (buffer + extra + 3) as u64, next, 10, &mut rng);
    bench.publish(run_id, 4, 0, next + 1, 10, &mut rng);
    assert_eq!(bench.learner().drain_slabs().unwrap(), 2);
    assert_eq!(bench.learner().ingest().lost(), extra as u64 + 2);
    assert_eq!(bench.learner().ddpg().replay().len(), (1 + buffer + 2) * 10);
}
