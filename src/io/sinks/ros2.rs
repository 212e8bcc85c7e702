//! ROS 2 over DDS (crate `ros2-client` on RustDDS; no ROS installation needed; DESIGN.md §7).
//!
//! The sink is the node `/dpisim/sim` (namespace `/dpisim`, name `sim`) on domain
//! `stream.ros2.domain_id`. On DDS a ROS 2 topic `/a/b` is `rt/a/b` and a type `pkg/msg/T` is
//! `pkg::msg::dds_::T_`; payloads are CDR (XCDR1), the types "final", fields in .msg order.
//!
//! | topic | type | QoS | when |
//! | --- | --- | --- | --- |
//! | `/dpisim/pressure_drop` | `std_msgs/Float64`, Pa | data | every frame (output interval) |
//! | `/dpisim/flow_rate` | `std_msgs/Float64`, m^3/s | data | every frame |
//! | `/dpisim/inhaled_volume` | `std_msgs/Float64`, m^3 | data | every frame |
//! | `/dpisim/outlet_mass_flow` | `std_msgs/Float64`, kg/s: carrier mass through the outlet in the output interval over its length | data | every frame of a scene with particles |
//! | `/dpisim/emitted_mass` | `std_msgs/Float64`, kg: carrier mass through the outlet since t = 0 | data | every frame of a scene with particles |
//! | `/dpisim/particles` | `sensor_msgs/PointCloud2`: the cloud of [`cdr::point_cloud2`] (x y z vx vy vz diameter speed as FLOAT32, id as UINT32, frame `device`, stamp = simulated time) | particles | at most `stream.ros2.particle_rate_hz` |
//! | `/dpisim/events` | `std_msgs/String` holding one JSON object `{"event": ..., "time_s": ...}` | events | when something happens |
//!
//! Every scalar the run reports ([`Quantity::reported`]) gets its topic (the zenoh keys
//! `outlet/mass_flow`, `outlet/emitted_mass` are `/dpisim/outlet_mass_flow`,
//! `/dpisim/emitted_mass` here); a scene without particles has no outlet topics.
//!
//! QoS, chosen so that any ROS 2 subscriber matches (a reliable writer serves reliable and
//! best-effort readers alike; volatile serves volatile readers):
//! - data ([`SCALAR_QOS`]): reliable, volatile, keep last 1000 — the default QoS of a ROS 2
//!   subscriber (reliable, volatile) and the sensor-data QoS (best effort) both match; the depth
//!   holds a burst of a fast scene (a drive-only run writes thousands of frames a second) until a
//!   slow reader has acknowledged it (with 100, a loaded reader lost samples);
//! - particles ([`PARTICLE_QOS`]): reliable, volatile, keep last 5 (a cloud of 1000 carriers is
//!   36 kB; only the newest few are worth repairing);
//! - events ([`EVENTS_QOS`]): reliable, transient local, keep last 100 — "latched": a subscriber
//!   that asks for transient local receives the past events when it joins.
//!
//! A reliable writer whose send window is full (a slow reader) makes `publish` wait at most
//! 100 ms (events: 1 s), on the sink's worker thread, never the solver's: meanwhile the sink's
//! channel fills and frames are dropped and counted.
//!
//! Discovery: with `stream.ros2.loopback_only` (the default) the participant advertises and
//! uses only 127.0.0.1 (RustDDS `with_only_networks`; the loopback interface has no multicast,
//! so no multicast is sent) and finds peers by unicast SPDP to the well-known ports on
//! 127.0.0.1. `stream.ros2.wait_for_subscribers_s` makes `open` wait (bounded) for a subscriber
//! on every topic before the run starts (then [`DISCOVERY_SETTLE`], for them to match the
//! writers in turn). DDS has no flush: `finish` lingers [`FINISH_LINGER`]
//! when someone subscribes, so the last samples (and their repairs) go out before the
//! participant closes.
//!
//! The live input ([`spawn_input_source`]) and its publisher for `dpisim feed`
//! ([`InputPublisher`]) use `std_msgs/Float64MultiArray` with `data = [time_s, value]` on
//! [`INPUT_FLOW_RATE_TOPIC`] (or a topic the caller names): a standard type that
//! `ros2 topic pub` can send, simulated time in s, the value in the unit the live input
//! declares (L/min for a flow rate, Pa for a pressure drop).

use std::net::Ipv4Addr;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::Sender;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ros2_client::dds::rustdds::{DomainParticipantBuilder, mio1};
use ros2_client::dds::{Context, Node, Publisher, Subscription};
use ros2_client::qos::{Durability, History, WhenFull};
use ros2_client::{MessageTypeName, Name, NodeName, NodeOptions, QosProfile};

use super::{Delivery, Frame, Quantity, Sink, SinkError, cdr};
use crate::case::Ros2Config;

/// The node's namespace and name: `/dpisim/sim`.
pub const NAMESPACE: &str = "/dpisim";
pub const NODE_NAME: &str = "sim";
/// The default live-input topic: `std_msgs/Float64MultiArray`, `data = [time_s, flow_rate_lpm]`.
pub const INPUT_FLOW_RATE_TOPIC: &str = "/dpisim/input/flow_rate";

/// Scalars: reliable, volatile, keep last 1000; `publish` waits at most 100 ms for window space.
pub const SCALAR_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Wait(Duration::from_millis(100)))
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 1000 });
/// Particle clouds: reliable, volatile, keep last 5.
pub const PARTICLE_QOS: QosProfile = SCALAR_QOS.history(History::KeepLast { depth: 5 });
/// Events: reliable, transient local ("latched"), keep last 100; waits at most 1 s.
pub const EVENTS_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Wait(Duration::from_secs(1)))
    .durability(Durability::TransientLocal)
    .history(History::KeepLast { depth: 100 });
/// Live input: reliable, volatile, keep last 1000 (no sample of a breath should be lost).
pub const INPUT_QOS: QosProfile = SCALAR_QOS;

/// How long a writer waits after it sees its subscribers, for them to match it in turn (the
/// sink's `wait_for_subscribers_s`, the feed publisher): discovery is two one-way handshakes, and
/// a reader that has not matched a volatile writer yet never gets what it wrote before.
pub const DISCOVERY_SETTLE: Duration = Duration::from_secs(1);

/// How long `finish` keeps the participant up after the last sample when a subscriber was seen.
pub const FINISH_LINGER: Duration = Duration::from_secs(1);

/// The ROS 2 message types used here, as serde structs: CDR is positional, so the fields are in
/// the order of the .msg files.
pub mod msg {
    use serde::{Deserialize, Serialize};

    /// `std_msgs/msg/Float64`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct Float64 {
        pub data: f64,
    }

    /// `std_msgs/msg/String`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct StringMsg {
        pub data: String,
    }

    /// `builtin_interfaces/msg/Time`.
    #[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
    pub struct Time {
        pub sec: i32,
        pub nanosec: u32,
    }

    /// `std_msgs/msg/Header`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct Header {
        pub stamp: Time,
        pub frame_id: String,
    }

    /// `sensor_msgs/msg/PointField`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct PointField {
        pub name: String,
        pub offset: u32,
        pub datatype: u8,
        pub count: u32,
    }

    /// `sensor_msgs/msg/PointCloud2`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct PointCloud2 {
        pub header: Header,
        pub height: u32,
        pub width: u32,
        pub fields: Vec<PointField>,
        pub is_bigendian: bool,
        pub point_step: u32,
        pub row_step: u32,
        pub data: Vec<u8>,
        pub is_dense: bool,
    }

    /// `std_msgs/msg/MultiArrayDimension`.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct MultiArrayDimension {
        pub label: String,
        pub size: u32,
        pub stride: u32,
    }

    /// `std_msgs/msg/MultiArrayLayout`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct MultiArrayLayout {
        pub dim: Vec<MultiArrayDimension>,
        pub data_offset: u32,
    }

    /// `std_msgs/msg/Float64MultiArray`.
    #[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
    pub struct Float64MultiArray {
        pub layout: MultiArrayLayout,
        pub data: Vec<f64>,
    }

    /// `std_srvs/srv/Trigger` request: no fields (the IDL's placeholder byte).
    #[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
    pub struct TriggerRequest {
        pub structure_needs_at_least_one_member: u8,
    }
    impl ros2_client::Message for TriggerRequest {}

    /// `std_srvs/srv/Trigger` response.
    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    pub struct TriggerResponse {
        pub success: bool,
        pub message: String,
    }
    impl ros2_client::Message for TriggerResponse {}
}

fn rerr(what: impl Into<String>) -> impl FnOnce(String) -> SinkError {
    let what = what.into();
    move |why| SinkError::Ros2 { what, why }
}

/// A DDS participant on `cfg.domain_id` (restricted to 127.0.0.1 with `cfg.loopback_only`),
/// wrapped as a ros2-client context.
fn context(cfg: &Ros2Config) -> Result<Context, SinkError> {
    let mut builder = DomainParticipantBuilder::new(cfg.domain_id);
    if cfg.loopback_only {
        builder = builder.with_only_networks([Ipv4Addr::LOCALHOST]);
    }
    let participant =
        builder.build().map_err(|e| e.to_string()).map_err(rerr(format!("creating a participant on domain {}", cfg.domain_id)))?;
    Context::from_domain_participant(participant).map_err(|e| e.to_string()).map_err(rerr("creating the ros2-client context"))
}

/// The node `<namespace>/<name>` without rosout or parameter services (they need a spinner).
fn node(context: &Context, namespace: &str, name: &str) -> Result<Node, SinkError> {
    let node_name = NodeName::new(namespace, name).map_err(|e| format!("{e:?}")).map_err(rerr(format!("node name {namespace}/{name}")))?;
    context
        .new_node(node_name, NodeOptions::new().enable_rosout(false).start_parameter_services(false))
        .map_err(|e| format!("{e:?}"))
        .map_err(rerr(format!("creating the node {namespace}/{name}")))
}

/// A topic by its absolute ROS 2 name (`/dpisim/pressure_drop`).
fn topic(node: &Node, name: &str, package: &str, type_name: &str, qos: &QosProfile) -> Result<ros2_client::dds::rustdds::Topic, SinkError> {
    let ros_name = Name::parse(name).map_err(|e| format!("{e:?}")).map_err(rerr(format!("topic name '{name}'")))?;
    node.create_topic(&ros_name, MessageTypeName::new(package, type_name), qos)
        .map_err(|e| e.to_string())
        .map_err(rerr(format!("creating the topic {name} ({package}/msg/{type_name})")))
}

fn publisher<M: serde::Serialize>(node: &mut Node, name: &str, package: &str, type_name: &str, qos: &QosProfile) -> Result<Publisher<M>, SinkError> {
    let topic = topic(node, name, package, type_name, qos)?;
    node.create_publisher(&topic, Some(qos.clone())).map_err(|e| e.to_string()).map_err(rerr(format!("creating the publisher on {name}")))
}

/// The ROS 2 topic of a scalar (DESIGN.md §7; one table for DDS, rmw_zenoh and MCAP:
/// [`super::mcap::scalar_topic`]).
pub fn scalar_topic(quantity: Quantity) -> String {
    super::mcap::scalar_topic(quantity).to_string()
}

/// The `sensor_msgs/PointCloud2` of a frame's particles: the CDR of [`cdr::point_cloud2`] read
/// back into the message struct, so both streams carry one layout.
pub fn point_cloud(particles: &super::ParticleStates, time_s: f64) -> Result<msg::PointCloud2, SinkError> {
    use ros2_client::dds::rustdds::no_key::DeserializerAdapter;
    use ros2_client::dds::rustdds::{CDRDeserializerAdapter, RepresentationIdentifier};
    let bytes = cdr::point_cloud2(particles, time_s);
    CDRDeserializerAdapter::<msg::PointCloud2>::from_bytes(&bytes[cdr::HEADER.len()..], RepresentationIdentifier::CDR_LE)
        .map_err(|e| SinkError::Ros2 { what: "encoding the particle cloud".into(), why: e.to_string() })
}

pub struct Ros2Sink {
    // Dropped in this order: the writers, then the node, then the participant.
    scalars: Vec<(Quantity, String, Publisher<msg::Float64>)>,
    particles: Publisher<msg::PointCloud2>,
    events: Publisher<msg::StringMsg>,
    topics: Vec<String>,
    node: Node,
    _context: Context,
}

const PARTICLES_TOPIC: &str = "/dpisim/particles";
const EVENTS_TOPIC: &str = "/dpisim/events";

impl Ros2Sink {
    /// Creates the node `/dpisim/sim` and its publishers (one per scalar of `quantities`, the
    /// run's [`Quantity::reported`]); with `cfg.wait_for_subscribers_s > 0` waits (at most that
    /// long) until every topic has a subscriber, then [`DISCOVERY_SETTLE`].
    pub fn open(cfg: &Ros2Config, quantities: &[Quantity]) -> Result<Self, SinkError> {
        let context = context(cfg)?;
        let mut node = node(&context, NAMESPACE, NODE_NAME)?;
        let mut scalars = Vec::with_capacity(quantities.len());
        for &q in quantities {
            let name = scalar_topic(q);
            let p = publisher(&mut node, &name, "std_msgs", "Float64", &SCALAR_QOS)?;
            scalars.push((q, name, p));
        }
        let particles = publisher(&mut node, PARTICLES_TOPIC, "sensor_msgs", "PointCloud2", &PARTICLE_QOS)?;
        let events = publisher(&mut node, EVENTS_TOPIC, "std_msgs", "String", &EVENTS_QOS)?;
        let mut topics: Vec<String> = scalars.iter().map(|(_, name, _)| name.clone()).collect();
        topics.extend([PARTICLES_TOPIC.to_string(), EVENTS_TOPIC.to_string()]);
        let sink = Self { scalars, particles, events, topics, node, _context: context };
        if cfg.wait_for_subscribers_s > 0.0 && sink.wait_for_subscribers(Duration::from_secs_f64(cfg.wait_for_subscribers_s)) {
            std::thread::sleep(DISCOVERY_SETTLE);
        }
        Ok(sink)
    }

    /// Topics that have at least one discovered subscriber.
    pub fn subscribed_topics(&self) -> usize {
        self.topics.iter().filter(|t| self.node.subscription_count(t) > 0).count()
    }

    /// Waits (polling discovery every 10 ms) until every topic has a subscriber or `timeout`
    /// passes; true when all have one.
    pub fn wait_for_subscribers(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        loop {
            if self.subscribed_topics() == self.topics.len() {
                return true;
            }
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

impl Sink for Ros2Sink {
    fn name(&self) -> &'static str {
        "ros2"
    }

    fn delivery(&self) -> Delivery {
        Delivery::DropWhenFull
    }

    /// Publishes every topic of the frame; the first failure is returned after the others have
    /// been tried.
    fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
        let mut first: Option<SinkError> = None;
        let mut note = |topic: &str, r: Result<(), String>| {
            if let Err(why) = r {
                first.get_or_insert(SinkError::Ros2 { what: format!("publishing on {topic}"), why });
            }
        };
        for scalar in &frame.scalars {
            if let Some((_, name, p)) = self.scalars.iter().find(|(q, _, _)| *q == scalar.quantity) {
                note(name, p.publish(msg::Float64 { data: scalar.value }).map_err(|e| e.to_string()));
            }
        }
        if let Some(particles) = &frame.particles {
            match point_cloud(particles, frame.time_s) {
                Ok(cloud) => note(PARTICLES_TOPIC, self.particles.publish(cloud).map_err(|e| e.to_string())),
                Err(e) => note(PARTICLES_TOPIC, Err(e.to_string())),
            }
        }
        for event in &frame.events {
            note(EVENTS_TOPIC, self.events.publish(msg::StringMsg { data: event.to_json() }).map_err(|e| e.to_string()));
        }
        first.map_or(Ok(()), Err)
    }

    /// DDS has no flush: with a subscriber present, keep the participant up [`FINISH_LINGER`]
    /// so the last samples and their repairs go out; then the writers, node and participant
    /// close (on drop).
    fn finish(&mut self) -> Result<(), SinkError> {
        if self.subscribed_topics() > 0 {
            std::thread::sleep(FINISH_LINGER);
        }
        Ok(())
    }
}

/// Splits and checks an input sample: `data[data_offset..]` must be `[time_s, value]`.
pub fn input_sample(topic: &str, m: &msg::Float64MultiArray) -> Result<(f64, f64), String> {
    let values = m.data.get(m.layout.data_offset as usize..).unwrap_or(&[]);
    match values {
        [time_s, value] => Ok((*time_s, *value)),
        _ => Err(format!(
            "{topic}: expected std_msgs/Float64MultiArray data = [time_s, value] (from data_offset {}), found {} values {:?}",
            m.layout.data_offset,
            values.len(),
            values
        )),
    }
}

/// A running live-input subscriber (see [`spawn_input_source`]); stopped on [`InputSource::stop`]
/// or drop.
pub struct InputSource {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl InputSource {
    /// Stops the subscriber thread and closes its participant.
    pub fn stop(mut self) {
        self.halt();
    }

    /// Whether the subscriber thread still runs (it ends when the receiver is dropped).
    pub fn is_running(&self) -> bool {
        self.thread.as_ref().is_some_and(|t| !t.is_finished())
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for InputSource {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Subscribes to `topic` (`std_msgs/Float64MultiArray`, `data = [time_s, value]`, QoS
/// [`INPUT_QOS`]) as the node `/dpisim/input` on `cfg.domain_id` (loopback only with
/// `cfg.loopback_only`), and sends each sample received into `tx` on a thread of its own:
/// `Ok((time_s, value).into())` as published (range checks are the live input's; `S` is
/// `(f64, f64)` or the live input's `LiveSample`), `Err(description)`
/// for a sample that is not two values or cannot be decoded. The thread ends when stopped or when
/// the receiver is dropped.
pub fn spawn_input_source<S: From<(f64, f64)> + Send + 'static>(
    cfg: &Ros2Config,
    topic: &str,
    tx: Sender<Result<S, String>>,
) -> Result<InputSource, SinkError> {
    let context = context(cfg)?;
    let mut node = node(&context, NAMESPACE, "input")?;
    let t = self::topic(&node, topic, "std_msgs", "Float64MultiArray", &INPUT_QOS)?;
    let mut subscription: Subscription<msg::Float64MultiArray> = node
        .create_subscription(&t, Some(INPUT_QOS))
        .map_err(|e| e.to_string())
        .map_err(rerr(format!("creating the subscription on {topic}")))?;
    let mut poll = mio1::Poll::new().map_err(|e| e.to_string()).map_err(rerr("creating the poll"))?;
    poll.registry()
        .register(&mut subscription, mio1::Token(0), mio1::Interest::READABLE)
        .map_err(|e| e.to_string())
        .map_err(rerr(format!("registering the subscription on {topic}")))?;
    let stop = Arc::new(AtomicBool::new(false));
    let stopped = stop.clone();
    let topic = topic.to_string();
    let thread = std::thread::Builder::new()
        .name("ros2-input".into())
        .spawn(move || {
            // Held for the thread's lifetime.
            let _keep = (&context, &node);
            let mut events = mio1::Events::with_capacity(4);
            while !stopped.load(Ordering::Relaxed) {
                // A timeout so that `stop` is seen; edge-triggered, so read until empty.
                if poll.poll(&mut events, Some(Duration::from_millis(50))).is_err() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                loop {
                    let sample = match subscription.take() {
                        Ok(Some((m, _info))) => input_sample(&topic, &m).map(S::from),
                        Ok(None) => break,
                        Err(e) => Err(format!("{topic}: a sample that is not a std_msgs/Float64MultiArray: {e}")),
                    };
                    if tx.send(sample).is_err() {
                        return; // nobody listens any more
                    }
                }
            }
        })
        .map_err(|source| SinkError::Spawn { sink: "ros2-input", source })?;
    Ok(InputSource { stop, thread: Some(thread) })
}

/// Publishes live-input samples (`[time_s, value]` as `std_msgs/Float64MultiArray`, QoS
/// [`INPUT_QOS`]) as the node `/dpisim/feed`: what `dpisim feed --ros2` does.
pub struct InputPublisher {
    publisher: Publisher<msg::Float64MultiArray>,
    topic: String,
    node: Node,
    _context: Context,
}

impl InputPublisher {
    pub fn open(cfg: &Ros2Config, topic: &str) -> Result<Self, SinkError> {
        let context = context(cfg)?;
        let mut node = node(&context, NAMESPACE, "feed")?;
        let publisher = publisher(&mut node, topic, "std_msgs", "Float64MultiArray", &INPUT_QOS)?;
        Ok(Self { publisher, topic: topic.into(), node, _context: context })
    }

    /// Waits (polling discovery every 10 ms) until the topic has a subscriber or `timeout`
    /// passes; true when it has one. Then waits [`DISCOVERY_SETTLE`] more: discovery is two
    /// one-way handshakes, and a reader that has not yet matched this writer drops its first
    /// samples (seen in CI: 0 of 20 arrived when publishing at once).
    pub fn wait_for_subscriber(&self, timeout: Duration) -> bool {
        let deadline = Instant::now() + timeout;
        while self.node.subscription_count(&self.topic) == 0 {
            if Instant::now() >= deadline {
                return false;
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        std::thread::sleep(DISCOVERY_SETTLE);
        true
    }

    pub fn publish(&self, time_s: f64, value: f64) -> Result<(), SinkError> {
        let m = msg::Float64MultiArray { layout: msg::MultiArrayLayout::default(), data: vec![time_s, value] };
        self.publisher.publish(m).map_err(|e| SinkError::Ros2 { what: format!("publishing on {}", self.topic), why: e.to_string() })
    }

    /// Keeps the participant up [`FINISH_LINGER`] when someone subscribes (DDS has no flush),
    /// then closes it.
    pub fn finish(self) {
        if self.node.subscription_count(&self.topic) > 0 {
            std::thread::sleep(FINISH_LINGER);
        }
    }
}

/// The control services, `std_srvs/srv/Trigger` each: `/dpisim/<command>` for these commands.
pub const CONTROL_COMMANDS: [&str; 4] = ["pause", "resume", "stop", "status"];

/// QoS of the control services: the ROS 2 services default (reliable, volatile, keep last 10).
pub const SERVICE_QOS: QosProfile = QosProfile::publisher_default()
    .reliability_reliable(WhenFull::Wait(Duration::from_millis(100)))
    .durability(Durability::Volatile)
    .history(History::KeepLast { depth: 10 });

/// The service mapping of rmw_cyclonedds (the ROS 2 default RMW since Galactic, and the one a
/// plain Cyclone DDS peer can speak): request and reply carry a 16-byte header before the
/// message, the client's 8-byte id and an i64 sequence number, echoed in the reply.
pub const CONTROL_SERVICE_MAPPING: ros2_client::dds::ServiceMapping = ros2_client::dds::ServiceMapping::Cyclone;

/// The running control services (see [`serve_control`]); stopped on [`ControlServices::stop`]
/// or drop.
pub struct ControlServices {
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl ControlServices {
    pub fn stop(mut self) {
        self.halt();
    }

    fn halt(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

impl Drop for ControlServices {
    fn drop(&mut self) {
        self.halt();
    }
}

/// Serves `/dpisim/pause`, `/dpisim/resume`, `/dpisim/stop` and `/dpisim/status`
/// (`std_srvs/srv/Trigger`, [`CONTROL_SERVICE_MAPPING`], QoS [`SERVICE_QOS`]) as the node
/// `/dpisim/control` on `cfg.domain_id` (loopback only with `cfg.loopback_only`), on a thread of
/// its own. Each request calls `handle(command)`: `Ok(json)` is answered `success = true`,
/// `message = json`; `Err(why)` is `success = false`, `message = why`.
pub fn serve_control(
    cfg: &Ros2Config,
    handle: impl Fn(&str) -> Result<String, String> + Send + 'static,
) -> Result<ControlServices, SinkError> {
    let context = context(cfg)?;
    let mut node = node(&context, NAMESPACE, "control")?;
    let mut poll = mio1::Poll::new().map_err(|e| e.to_string()).map_err(rerr("creating the poll"))?;
    let mut servers = Vec::with_capacity(CONTROL_COMMANDS.len());
    for (k, command) in CONTROL_COMMANDS.iter().enumerate() {
        let name = format!("{NAMESPACE}/{command}");
        let ros_name = Name::parse(&name).map_err(|e| format!("{e:?}")).map_err(rerr(format!("service name '{name}'")))?;
        let mut server = node
            .create_server::<msg::TriggerRequest, msg::TriggerResponse>(
                CONTROL_SERVICE_MAPPING,
                &ros_name,
                &ros2_client::ServiceTypeName::new("std_srvs", "Trigger"),
                SERVICE_QOS,
                SERVICE_QOS,
            )
            .map_err(|e| format!("{e:?}"))
            .map_err(rerr(format!("creating the service {name} (std_srvs/srv/Trigger)")))?;
        poll.registry()
            .register(&mut server, mio1::Token(k), mio1::Interest::READABLE)
            .map_err(|e| e.to_string())
            .map_err(rerr(format!("registering the service {name}")))?;
        servers.push((*command, server));
    }
    let stop = Arc::new(AtomicBool::new(false));
    let stopped = stop.clone();
    let thread = std::thread::Builder::new()
        .name("ros2-control".into())
        .spawn(move || {
            let _keep = (&context, &node);
            let mut events = mio1::Events::with_capacity(8);
            while !stopped.load(Ordering::Relaxed) {
                if poll.poll(&mut events, Some(Duration::from_millis(50))).is_err() {
                    std::thread::sleep(Duration::from_millis(50));
                }
                // Edge-triggered: answer everything that has arrived, on every service.
                for (command, server) in &servers {
                    while let Ok(Some((id, _request))) = server.receive_request() {
                        let response = match handle(command) {
                            Ok(message) => msg::TriggerResponse { success: true, message },
                            Err(message) => msg::TriggerResponse { success: false, message },
                        };
                        // A reply that cannot be sent (the client left) has nobody to tell.
                        let _ = server.send_response(id, response);
                    }
                }
            }
        })
        .map_err(|source| SinkError::Spawn { sink: "ros2-control", source })?;
    Ok(ControlServices { stop, thread: Some(thread) })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Vec3;
    use crate::io::sinks::ParticleStates;

    /// The ROS 2 cloud is the zenoh cloud: the CDR of `cdr::point_cloud2` decodes into the
    /// PointCloud2 struct with the documented fields, and every point's bytes are kept.
    #[test]
    fn point_cloud_has_the_zenoh_layout() {
        let p = ParticleStates {
            id: vec![3, 9],
            position: vec![Vec3::new(1e-3, 2e-3, 3e-3), Vec3::new(-1e-3, 0.0, 5e-2)],
            velocity: vec![Vec3::new(0.0, 3.0, 4.0), Vec3::zeros()],
            diameter_m: vec![3e-4, 2.5e-4],
        };
        let c = point_cloud(&p, 1.25).unwrap();
        assert_eq!((c.header.stamp.sec, c.header.stamp.nanosec), (1, 250_000_000));
        assert_eq!(c.header.frame_id, cdr::DEVICE_FRAME_ID);
        assert_eq!((c.height, c.width, c.point_step, c.row_step), (1, 2, 36, 72));
        let names: Vec<&str> = c.fields.iter().map(|f| f.name.as_str()).collect();
        assert_eq!(names, ["x", "y", "z", "vx", "vy", "vz", "diameter", "speed", "id"]);
        assert!(!c.is_bigendian && c.is_dense);
        let f32_at = |i: usize, k: usize| f32::from_le_bytes(c.data[36 * i + 4 * k..][..4].try_into().unwrap());
        assert_eq!(f32_at(0, 7), 5.0, "speed of (0, 3, 4)");
        assert_eq!(f32_at(1, 6), 2.5e-4_f32);
        assert_eq!(u32::from_le_bytes(c.data[36 + 32..][..4].try_into().unwrap()), 9);
    }

    #[test]
    fn input_sample_takes_exactly_two_values_from_the_offset() {
        let m = |data: Vec<f64>, data_offset| msg::Float64MultiArray { layout: msg::MultiArrayLayout { dim: vec![], data_offset }, data };
        assert_eq!(input_sample("t", &m(vec![0.5, 30.0], 0)), Ok((0.5, 30.0)));
        assert_eq!(input_sample("t", &m(vec![9.0, 0.5, 30.0], 1)), Ok((0.5, 30.0)));
        for bad in [m(vec![0.5], 0), m(vec![0.5, 1.0, 2.0], 0), m(vec![0.5, 1.0], 5)] {
            let e = input_sample("/dpisim/input/flow_rate", &bad).unwrap_err();
            assert!(e.contains("/dpisim/input/flow_rate") && e.contains("[time_s, value]"), "{e}");
        }
    }

    #[test]
    fn scalar_topics_are_under_the_namespace() {
        assert_eq!(scalar_topic(Quantity::PressureDrop), "/dpisim/pressure_drop");
        assert_eq!(scalar_topic(Quantity::InhaledVolume), "/dpisim/inhaled_volume");
        // DESIGN.md §7 names these two (not the zenoh key with '/' made '_').
        assert_eq!(scalar_topic(Quantity::OutletMassFlow), "/dpisim/outlet_mass_flow");
        assert_eq!(scalar_topic(Quantity::EmittedMass), "/dpisim/emitted_mass");
    }
}
