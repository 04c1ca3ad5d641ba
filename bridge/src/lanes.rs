//! One lane per publish-subscribe topic of the run: what local processes publish
//! goes out on the topic's Zenoh key, once per host whatever the number of remote
//! consumers; what other hosts' bridges put on that key is published into the local
//! iceoryx2 domain, and the roles that consume the topic are woken, as the original
//! sender wakes them on its own host.
//!
//! On the wire a payload is the message's own `#[repr(C)]` bytes; its attachment
//! names the type and size ([`WireTag`]), checked on arrival as iceoryx2 checks a
//! service's type, so a bridge of another build cannot feed a mismatched layout in.
//! Loops are cut at the source: a lane never sends out what its own local publisher
//! published (iceoryx2 names every sample's publisher), and its Zenoh subscriber
//! takes only other sessions' puts.
//!
//! A bridge subscribes on Zenoh only to the topics its host's roles consume (a host
//! of sims: jobs and control), and Zenoh sends a put only to sessions subscribed to
//! its key, so a topic crosses to a host only if something there reads it.
//!
//! Every put carries the sending bridge's Zenoh timestamp (its clock when it took
//! the sample out of shared memory); the receiving bridge keeps, per lane, how long
//! each sample took to be published on its side (bridge to bridge: the network, both
//! Zenoh sessions, the receiver's polling). Across hosts that figure holds only as
//! far as their clocks agree (NTP); on one host it is exact.

use std::marker::PhantomData;

use anyhow::Context;
use iceoryx2::port::notifier::Notifier;
use iceoryx2::identifiers::UniquePublisherId;
use iceoryx2::prelude::*;
use shared::messages::{EvalJob, Heartbeat, LearnJob, LearnResult, PopulationMember, RunControl};
use shared::services::{self, topic_sizing, Endpoint, Message, Pub, Sub, Topic, Wake};
use shared::slab::TrajectorySlab;
use shared::transport::RunId;
use zenoh::handlers::FifoChannelHandler;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::{Locality, Sample};
use zenoh::{Session, Wait};

/// What moved through a lane, both ways, and what arrived malformed.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct LaneCounts {
    pub sent: u64,
    pub sent_bytes: u64,
    pub received: u64,
    pub received_bytes: u64,
    /// Payloads from the network whose tag or size is not this build's message.
    pub refused: u64,
    /// Bridge-to-bridge latency of the received samples, microseconds (None: none timed).
    pub latency_p50_us: Option<f64>,
    pub latency_p99_us: Option<f64>,
}

/// Latencies kept per lane at most (a long run's slabs): past it, the newest replace
/// the oldest, so the percentiles describe the recent part of the run.
const MAX_LATENCIES: usize = 1 << 20;

/// Received samples' latencies, for their percentiles.
#[derive(Default)]
struct Latencies {
    us: Vec<f64>,
    next: usize,
}

impl Latencies {
    fn add(&mut self, us: f64) {
        if self.us.len() < MAX_LATENCIES {
            self.us.push(us);
        } else {
            self.us[self.next] = us;
            self.next = (self.next + 1) % MAX_LATENCIES;
        }
    }

    /// The `q` quantile (0..=1), nearest rank.
    fn quantile(&self, q: f64) -> Option<f64> {
        if self.us.is_empty() {
            return None;
        }
        let mut sorted = self.us.clone();
        sorted.sort_by(f64::total_cmp);
        let rank = ((q * sorted.len() as f64).ceil() as usize).clamp(1, sorted.len());
        Some(sorted[rank - 1])
    }
}

/// Microseconds from a sample's Zenoh timestamp to now (0 where the sender's clock
/// is ahead); None for a sample without one.
fn age_us(sample: &Sample) -> Option<f64> {
    let sent = sample.timestamp()?.get_time().to_system_time();
    Some(std::time::SystemTime::now().duration_since(sent).unwrap_or_default().as_secs_f64() * 1e6)
}

/// The roles that consume a topic, woken when it arrives from another host.
pub fn consumers(topic: Topic) -> &'static [Wake] {
    match topic {
        Topic::Slabs => &[Wake::Evolver, Wake::Learners, Wake::Recorder],
        Topic::Jobs => &[Wake::Sims],
        Topic::LearnJobs => &[Wake::Learners],
        Topic::LearnResults => &[Wake::Evolver, Wake::Recorder],
        Topic::Heartbeats => &[Wake::Evolver],
        Topic::Control => &[Wake::Sims, Wake::Learners, Wake::Recorder],
        Topic::Population => &[Wake::Recorder],
    }
}

/// The Zenoh key of a run's topic: `nsrl/<run id>/<topic>`.
pub fn key(run: RunId, topic: Topic, ep: &Endpoint) -> String {
    let name = topic_sizing(topic, &ep.cfg).name;
    format!("nsrl/{}/{}", run.hex(), name.trim_start_matches("nsrl/"))
}

/// The attachment of every payload: the message's iceoryx2 type name and size.
#[derive(Debug, PartialEq, Eq)]
pub struct WireTag(String);

impl WireTag {
    pub fn of<T: Message>() -> WireTag {
        // SAFETY: type_name only reads the name the derive gave the type.
        let name = unsafe { <T as ZeroCopySend>::type_name() };
        WireTag(format!("{name}:{}", std::mem::size_of::<T>()))
    }

    pub fn as_bytes(&self) -> &[u8] {
        self.0.as_bytes()
    }
}

/// A lane of one message type, in both directions.
pub trait Lane {
    fn topic(&self) -> Topic;
    /// Local samples to the network; how many went.
    fn outbound(&mut self) -> anyhow::Result<usize>;
    /// Network samples into the local domain (and the wake-ups); how many came.
    fn inbound(&mut self) -> anyhow::Result<usize>;
    fn counts(&self) -> LaneCounts;
    /// The last [`RunControl`] that crossed, for the bridge to know when the run ends.
    fn last_control(&self) -> Option<RunControl> {
        None
    }
}

struct TypedLane<T: Message + bytemuck::Pod> {
    topic: Topic,
    local_in: Sub<T>,
    local_out: Pub<T>,
    own: UniquePublisherId,
    net_out: Publisher<'static>,
    /// None where no role of this host consumes the topic.
    net_in: Option<Subscriber<FifoChannelHandler<Sample>>>,
    session: Session,
    latencies: Latencies,
    wakes: Vec<Notifier<ipc::Service>>,
    tag: WireTag,
    counts: LaneCounts,
    last_control: Option<RunControl>,
    _message: PhantomData<T>,
}

impl<T: Message + bytemuck::Pod> TypedLane<T> {
    fn open(ep: &Endpoint, session: &Session, run: RunId, here: &[Wake]) -> anyhow::Result<TypedLane<T>> {
        let topic = T::TOPIC;
        let key = key(run, topic, ep);
        let local_out = ep.publisher::<T>()?;
        let own = local_out.id();
        // Block rather than drop: a slow link slows the bridge down, it does not lose
        // episodes the run would have to re-issue.
        let net_out = session
            .declare_publisher(key.clone())
            .congestion_control(CongestionControl::Block)
            .allowed_destination(Locality::Remote)
            .wait()
            .map_err(|e| anyhow::anyhow!("cannot declare the Zenoh publisher {key}: {e}"))?;
        let consumed_here = consumers(topic).iter().any(|w| here.contains(w));
        let net_in = consumed_here
            .then(|| {
                session
                    .declare_subscriber(key.clone())
                    .allowed_origin(Locality::Remote)
                    .wait()
                    .map_err(|e| anyhow::anyhow!("cannot declare the Zenoh subscriber {key}: {e}"))
            })
            .transpose()?;
        let wakes = consumers(topic).iter().map(|&w| ep.notifier(w)).collect::<anyhow::Result<Vec<_>>>()?;
        Ok(TypedLane {
            topic,
            local_in: ep.subscriber::<T>()?,
            local_out,
            own,
            net_out,
            net_in,
            session: session.clone(),
            latencies: Latencies::default(),
            wakes,
            tag: WireTag::of::<T>(),
            counts: LaneCounts::default(),
            last_control: None,
            _message: PhantomData,
        })
    }
}

/// The run's state in a payload of `topic`, when it is the control topic's.
fn control_in(topic: Topic, bytes: &[u8]) -> Option<RunControl> {
    (topic == Topic::Control && bytes.len() == std::mem::size_of::<RunControl>()).then(|| bytemuck::pod_read_unaligned(bytes))
}

impl<T: Message + bytemuck::Pod> Lane for TypedLane<T> {
    fn topic(&self) -> Topic {
        self.topic
    }

    fn outbound(&mut self) -> anyhow::Result<usize> {
        let mut sent = 0;
        while let Some(sample) = self.local_in.receive().map_err(|e| anyhow::anyhow!("receive on {:?}: {e:?}", self.topic))? {
            if sample.header().publisher_id() == self.own {
                continue;
            }
            let bytes = bytemuck::bytes_of(sample.payload());
            self.last_control = control_in(self.topic, bytes).or(self.last_control);
            // No other host reads this topic now: Zenoh would not send it; counted as not sent.
            if !self.net_out.matching_status().wait().map_or(true, |m| m.matching()) {
                continue;
            }
            self.net_out.put(bytes).attachment(self.tag.as_bytes()).timestamp(self.session.new_timestamp()).wait().map_err(|e| anyhow::anyhow!("Zenoh put on {:?}: {e}", self.topic))?;
            self.counts.sent += 1;
            self.counts.sent_bytes += bytes.len() as u64;
            sent += 1;
        }
        Ok(sent)
    }

    fn inbound(&mut self) -> anyhow::Result<usize> {
        let mut came = 0;
        let Some(net_in) = &self.net_in else { return Ok(0) };
        while let Ok(Some(sample)) = net_in.try_recv() {
            let tagged = sample.attachment().is_some_and(|a| a.to_bytes().as_ref() == self.tag.as_bytes());
            let bytes = sample.payload().to_bytes();
            if !tagged || bytes.len() != std::mem::size_of::<T>() {
                self.counts.refused += 1;
                if self.counts.refused == 1 {
                    tracing::warn!("bridge: refused a {}-byte payload on {:?} not tagged {:?} (later ones are counted, not logged)", bytes.len(), self.topic, self.tag.0);
                }
                continue;
            }
            services::send_in_place(&self.local_out, |m: &mut T| bytemuck::bytes_of_mut(m).copy_from_slice(&bytes))
                .with_context(|| format!("publish what came on {:?}", self.topic))?;
            if let Some(us) = age_us(&sample) {
                self.latencies.add(us);
            }
            self.counts.received += 1;
            self.counts.received_bytes += bytes.len() as u64;
            self.last_control = control_in(self.topic, &bytes).or(self.last_control);
            came += 1;
        }
        if came > 0 {
            self.wakes.iter().for_each(services::wake);
        }
        Ok(came)
    }

    fn counts(&self) -> LaneCounts {
        LaneCounts { latency_p50_us: self.latencies.quantile(0.5), latency_p99_us: self.latencies.quantile(0.99), ..self.counts }
    }

    fn last_control(&self) -> Option<RunControl> {
        self.last_control
    }
}

/// A lane for every topic of the run, taking from the network what the roles
/// `here` (this host's) consume.
pub fn open_all(ep: &Endpoint, session: &Session, run: RunId, here: &[Wake]) -> anyhow::Result<Vec<Box<dyn Lane>>> {
    Ok(vec![
        Box::new(TypedLane::<TrajectorySlab>::open(ep, session, run, here)?),
        Box::new(TypedLane::<EvalJob>::open(ep, session, run, here)?),
        Box::new(TypedLane::<LearnJob>::open(ep, session, run, here)?),
        Box::new(TypedLane::<LearnResult>::open(ep, session, run, here)?),
        Box::new(TypedLane::<Heartbeat>::open(ep, session, run, here)?),
        Box::new(TypedLane::<RunControl>::open(ep, session, run, here)?),
        Box::new(TypedLane::<PopulationMember>::open(ep, session, run, here)?),
    ])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tags_name_the_type_and_its_size() {
        let tag = WireTag::of::<RunControl>();
        assert_eq!(tag.0, format!("nsrl.RunControl.v1:{}", std::mem::size_of::<RunControl>()));
        assert_ne!(WireTag::of::<Heartbeat>(), tag);
    }

    #[test]
    fn latency_quantiles_are_nearest_rank_and_keep_the_newest() {
        let mut l = Latencies::default();
        assert_eq!(l.quantile(0.5), None);
        for us in (1..=100).rev() {
            l.add(f64::from(us));
        }
        assert_eq!(l.quantile(0.5), Some(50.0));
        assert_eq!(l.quantile(0.99), Some(99.0));
        assert_eq!(l.quantile(1.0), Some(100.0));
        assert_eq!(l.quantile(0.0), Some(1.0));
    }

    #[test]
    fn every_topic_wakes_someone() {
        for topic in [Topic::Slabs, Topic::Jobs, Topic::LearnJobs, Topic::LearnResults, Topic::Heartbeats, Topic::Control, Topic::Population] {
            assert!(!consumers(topic).is_empty(), "{topic:?}");
        }
    }
}
