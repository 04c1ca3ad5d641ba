//! Every iceoryx2 service of a run, built in one place and sized from config, so
//! that every process opens each service with the same settings.
//!
//! Publish-subscribe topics carry the messages; event services wake a role's
//! processes when something arrived for them. Both patterns are what iceoryx2's
//! Zenoh tunnel carries between hosts.

use std::fmt::Debug;

use iceoryx2::port::listener::Listener;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;

use crate::messages::{EvalJob, Heartbeat, LearnJob, LearnResult, PopulationMember, RunControl};
use crate::slab::TrajectorySlab;
use crate::transport::TransportConfig;

/// The publish-subscribe topics of a run.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Topic {
    /// Sims -> evolver, learners, recorder: every evaluated episode.
    Slabs,
    /// Evolver -> sims: evaluation jobs, each addressed to one sim.
    Jobs,
    /// Evolver -> learners: improvement jobs, each addressed to one learner.
    LearnJobs,
    /// Learners -> evolver (and recorder): improved policies.
    LearnResults,
    /// Every worker -> evolver: alive, and how far it got.
    Heartbeats,
    /// Evolver -> everyone: alive, and whether the run goes on.
    Control,
    /// Evolver -> recorder (and tools): every generation's population, a member per message.
    Population,
}

/// Who a wake-up event is for.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Wake {
    Evolver,
    Sims,
    Learners,
    Recorder,
}

/// A message type and the topic it travels on.
pub trait Message: Debug + ZeroCopySend + Sized + 'static {
    const TOPIC: Topic;
}

impl Message for TrajectorySlab {
    const TOPIC: Topic = Topic::Slabs;
}
impl Message for EvalJob {
    const TOPIC: Topic = Topic::Jobs;
}
impl Message for LearnJob {
    const TOPIC: Topic = Topic::LearnJobs;
}
impl Message for LearnResult {
    const TOPIC: Topic = Topic::LearnResults;
}
impl Message for Heartbeat {
    const TOPIC: Topic = Topic::Heartbeats;
}
impl Message for RunControl {
    const TOPIC: Topic = Topic::Control;
}
impl Message for PopulationMember {
    const TOPIC: Topic = Topic::Population;
}

/// The settings of one publish-subscribe service.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TopicSizing {
    pub name: &'static str,
    pub max_publishers: usize,
    pub max_subscribers: usize,
    pub buffer: usize,
}

/// Population members a subscriber may fall behind before it loses the oldest.
pub const POPULATION_BUFFER: usize = 128;

/// The one place where services get their names and sizes.
pub fn topic_sizing(topic: Topic, cfg: &TransportConfig) -> TopicSizing {
    let tools = cfg.max_tools;
    let all = cfg.max_processes();
    let (name, max_publishers, max_subscribers, buffer) = match topic {
        // Replay tools may publish recorded slabs; learners and tools (recorder) read them.
        Topic::Slabs => ("nsrl/slabs", cfg.max_sims + tools, 1 + cfg.max_learners + tools, cfg.slab_buffer),
        // Jobs are broadcast and addressed: a sim's queue holds what is in flight for everyone.
        Topic::Jobs => ("nsrl/jobs", 1 + tools, cfg.max_sims + tools, 2 * cfg.max_sims * cfg.job_credits),
        Topic::LearnJobs => ("nsrl/learn-jobs", 1 + tools, cfg.max_learners + tools, 4 * cfg.max_learners.max(16)),
        Topic::LearnResults => ("nsrl/learn-results", cfg.max_learners + tools, 1 + tools, 4 * cfg.max_learners.max(16)),
        Topic::Heartbeats => ("nsrl/heartbeats", all, 1 + tools, 4 * all),
        Topic::Control => ("nsrl/control", 1 + tools, all, 16),
        // A whole generation's population fits a subscriber's queue (50 by default,
        // POPULATION_BUFFER leaves room for larger ones while the recorder writes a chunk).
        Topic::Population => ("nsrl/population", 1 + tools, 1 + tools, POPULATION_BUFFER),
    };
    TopicSizing { name, max_publishers, max_subscribers, buffer }
}

fn wake_name(wake: Wake) -> &'static str {
    match wake {
        Wake::Evolver => "nsrl/wake/evolver",
        Wake::Sims => "nsrl/wake/sims",
        Wake::Learners => "nsrl/wake/learners",
        Wake::Recorder => "nsrl/wake/recorder",
    }
}

fn service_name(name: &str) -> anyhow::Result<ServiceName> {
    ServiceName::new(name).map_err(|e| anyhow::anyhow!("bad service name {name:?}: {e:?}"))
}

pub type Pub<T> = Publisher<ipc::Service, T, ()>;
pub type Sub<T> = Subscriber<ipc::Service, T, ()>;

/// One process's access to a run's services.
pub struct Endpoint {
    pub node: Node<ipc::Service>,
    pub cfg: TransportConfig,
}

impl Endpoint {
    pub fn new(node: Node<ipc::Service>, cfg: TransportConfig) -> Endpoint {
        Endpoint { node, cfg }
    }

    /// Opens (or creates) the topic of `T`. Safe overflow everywhere: a publisher never
    /// blocks on a slow or dead subscriber; consumers count gaps in sequence numbers.
    fn topic<T: Message>(&self) -> anyhow::Result<iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, T, ()>> {
        let s = topic_sizing(T::TOPIC, &self.cfg);
        self.node
            .service_builder(&service_name(s.name)?)
            .publish_subscribe::<T>()
            .enable_safe_overflow(true)
            .max_publishers(s.max_publishers)
            .max_subscribers(s.max_subscribers)
            .subscriber_max_buffer_size(s.buffer)
            .subscriber_max_borrowed_samples(4)
            .history_size(0)
            .max_nodes(self.cfg.max_processes())
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("cannot open service {}: {e:?}", s.name))
    }

    pub fn publisher<T: Message>(&self) -> anyhow::Result<Pub<T>> {
        let topic = self.topic::<T>()?;
        topic
            .publisher_builder()
            .max_loaned_samples(2)
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create publisher on {}: {e:?}", topic_sizing(T::TOPIC, &self.cfg).name))
    }

    pub fn subscriber<T: Message>(&self) -> anyhow::Result<Sub<T>> {
        let s = topic_sizing(T::TOPIC, &self.cfg);
        self.topic::<T>()?
            .subscriber_builder()
            .buffer_size(s.buffer)
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create subscriber on {}: {e:?}", s.name))
    }

    fn wake_service(&self, wake: Wake) -> anyhow::Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>> {
        let all = self.cfg.max_processes();
        self.node
            .service_builder(&service_name(wake_name(wake))?)
            .event()
            .max_notifiers(all)
            .max_listeners(all)
            .max_nodes(all)
            .open_or_create()
            .map_err(|e| anyhow::anyhow!("cannot open event service {}: {e:?}", wake_name(wake)))
    }

    pub fn notifier(&self, wake: Wake) -> anyhow::Result<Notifier<ipc::Service>> {
        self.wake_service(wake)?
            .notifier_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create notifier on {}: {e:?}", wake_name(wake)))
    }

    pub fn listener(&self, wake: Wake) -> anyhow::Result<Listener<ipc::Service>> {
        self.wake_service(wake)?
            .listener_builder()
            .create()
            .map_err(|e| anyhow::anyhow!("cannot create listener on {}: {e:?}", wake_name(wake)))
    }
}

/// Publishes a Pod message by writing it into a loaned sample.
pub fn send<T: Message + Copy>(publisher: &Pub<T>, value: &T) -> anyhow::Result<()> {
    let sample = publisher.loan_uninit().map_err(|e| anyhow::anyhow!("loan on {:?}: {e:?}", T::TOPIC))?;
    sample.write_payload(*value).send().map_err(|e| anyhow::anyhow!("send on {:?}: {e:?}", T::TOPIC))?;
    Ok(())
}

/// Publishes a message written in place into a loaned sample: `fill` gets the
/// zeroed shared-memory sample itself, so large messages are never built elsewhere
/// and copied in.
pub fn send_in_place<T: Message + bytemuck::Pod, R>(publisher: &Pub<T>, fill: impl FnOnce(&mut T) -> R) -> anyhow::Result<R> {
    let mut sample = publisher.loan_uninit().map_err(|e| anyhow::anyhow!("loan on {:?}: {e:?}", T::TOPIC))?;
    // SAFETY: T is Pod, so all-zero bytes are a valid T; after zeroing, the
    // reference points at initialised memory for the whole of `fill`.
    let value: &mut T = unsafe {
        let ptr = sample.payload_mut().as_mut_ptr();
        std::ptr::write_bytes(ptr, 0, 1);
        &mut *ptr
    };
    let out = fill(value);
    // SAFETY: initialised above.
    let sample = unsafe { sample.assume_init() };
    sample.send().map_err(|e| anyhow::anyhow!("send on {:?}: {e:?}", T::TOPIC))?;
    Ok(out)
}

/// Wakes a role; a dead listener is not an error worth stopping for.
pub fn wake(notifier: &Notifier<ipc::Service>) {
    let _ = notifier.notify();
}

/// Waits up to `timeout` for a wake-up, then drains the pending ones.
pub fn wait_for_wake(listener: &Listener<ipc::Service>, timeout: std::time::Duration) {
    let _ = listener.timed_wait(|_| {}, timeout);
}
