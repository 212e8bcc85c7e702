//! The ROS 2 topics on the rmw_zenoh key layout, published by the zenoh sink beside its own keys
//! (`stream.rmw_zenoh`, default on), so that a ROS 2 node using rmw_zenoh (Jazzy or later)
//! can receive them with no bridge.
//!
//! Key (ros2/rmw_zenoh docs/design.md, "Topic and Service name mapping"):
//! `<domain_id>/<topic without its leading '/'>/<DDS type name>/<RIHS01 type hash>`, the domain
//! being `stream.ros2.domain_id` and the hash the REP-2016 one computed in [`super::ros_types`]:
//!
//! | key (domain 0) | ROS 2 type | payload |
//! | --- | --- | --- |
//! | `0/dpisim/pressure_drop/std_msgs::msg::dds_::Float64_/RIHS01_705b...` | std_msgs/msg/Float64 | Pa |
//! | `0/dpisim/flow_rate/...Float64_/...` | std_msgs/msg/Float64 | m^3/s |
//! | `0/dpisim/inhaled_volume/...Float64_/...` | std_msgs/msg/Float64 | m^3 |
//! | `0/dpisim/particles/sensor_msgs::msg::dds_::PointCloud2_/RIHS01_9198...` | sensor_msgs/msg/PointCloud2 | as `state/particles` |
//! | `0/dpisim/events/std_msgs::msg::dds_::String_/RIHS01_df66...` | std_msgs/msg/String | as `events` |
//!
//! Payloads are the same CDR bytes as on the `dpisim/<run>/...` keys. The attachment is what
//! rmw_zenoh's `AttachmentData` reads (ros2/rmw_zenoh rmw_zenoh_cpp/src/detail/
//! attachment_helpers.cpp, commit 534747dc): zenoh-ext serialised `int64 sequence_number`,
//! `int64 source_timestamp` (ns since the UNIX epoch, wall clock), `std::array<uint8_t, 16>
//! source_gid`; zenoh-ext writes an i64 as 8 bytes little endian and an array as a sequence (a
//! LEB128 length, 0x10, then the 16 bytes): 33 bytes in all. Sequence numbers start at 1 per
//! publisher; the GID is the session's zenoh id with the publisher's entity id XORed into its
//! last four bytes.
//!
//! Liveliness (the graph: `ros2 topic list` on an rmw_zenoh machine): a node token
//! `@ros2_lv/<domain>/<zid>/0/0/NN/%/%dpisim/sim` and one publisher token per topic,
//! `@ros2_lv/<domain>/<zid>/0/<entity id>/MP/%/%dpisim/sim/<topic, '/' as '%'>/<DDS type>/
//! <hash>/::,10:,:,:,,` (QoS: defaults, keep-last 10), in the format of rmw_zenoh Jazzy as
//! ZettaScale's rmw_zenoh interoperability examples write it. Not covered: the tokens were not
//! checked against a running ROS 2 graph here (no ROS install); services, subscriptions of ROS 2
//! topics (the live input has its own key) and the `status` message (no standard type).

use std::time::{SystemTime, UNIX_EPOCH};

use zenoh::Wait;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

use super::ros_types::{FLOAT64, POINT_CLOUD2, STRING_MSG, TypeDescription};
use super::{Frame, Quantity, SinkError, cdr};

/// The node the topics belong to: `/dpisim/sim`.
pub const NODE_NAMESPACE: &str = "/dpisim";
pub const NODE_NAME: &str = "sim";
/// Liveliness QoS of every publisher: reliability, durability, history defaults, depth 10.
pub const QOS_KEY: &str = "::,10:,:,:,,";

/// `<domain>/<topic without '/'>/<DDS type>/<RIHS01 hash>`.
pub fn topic_key(domain_id: u16, topic: &str, t: &'static TypeDescription) -> String {
    format!("{domain_id}/{}/{}/{}", topic.trim_start_matches('/'), t.dds_type_name(), t.rihs01())
}

/// The rmw_zenoh attachment (module doc): 33 bytes.
pub fn attachment(sequence_number: i64, source_timestamp_ns: i64, gid: &[u8; 16]) -> Vec<u8> {
    let mut a = Vec::with_capacity(33);
    a.extend_from_slice(&sequence_number.to_le_bytes());
    a.extend_from_slice(&source_timestamp_ns.to_le_bytes());
    a.push(16); // LEB128 sequence length
    a.extend_from_slice(gid);
    a
}

struct RmwPublisher {
    publisher: Publisher<'static>,
    sequence_number: i64,
    gid: [u8; 16],
}

impl RmwPublisher {
    fn put(&mut self, payload: Vec<u8>) -> Result<(), SinkError> {
        self.sequence_number += 1;
        let now_ns = SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_nanos() as i64);
        self.publisher
            .put(payload)
            .attachment(attachment(self.sequence_number, now_ns, &self.gid))
            .wait()
            .map_err(|e| SinkError::Zenoh { what: format!("put on {}", self.publisher.key_expr()), why: e.to_string() })
    }
}

/// The publishers and liveliness tokens of the rmw_zenoh layout on one session.
pub struct RmwZenoh {
    scalars: Vec<(Quantity, RmwPublisher)>,
    particles: RmwPublisher,
    events: RmwPublisher,
    /// Held for the run: dropping a token withdraws it from the ROS graph.
    _tokens: Vec<LivelinessToken>,
}

impl RmwZenoh {
    /// The publishers (and liveliness tokens) of the topics: `quantities`' scalars on their
    /// ROS 2 names (as the DDS sink: `/dpisim/outlet_mass_flow`, ...), particles and events.
    pub fn declare(session: &zenoh::Session, domain_id: u16, quantities: &[Quantity]) -> Result<Self, SinkError> {
        let zerr = |what: String| move |e: zenoh::Error| SinkError::Zenoh { what, why: e.to_string() };
        let zid = session.zid();
        let zid_bytes = zid.to_le_bytes();
        let node = format!("@ros2_lv/{domain_id}/{zid}/0/0/NN/%/{}/{NODE_NAME}", NODE_NAMESPACE.replace('/', "%"));
        let mut tokens = vec![session.liveliness().declare_token(node.clone()).wait().map_err(zerr(format!("liveliness token {node}")))?];
        let mut entity = 0u32;
        let mut declare = |topic: String, t: &'static TypeDescription, congestion: CongestionControl| {
            entity += 1;
            let key = topic_key(domain_id, &topic, t);
            let token = format!(
                "@ros2_lv/{domain_id}/{zid}/0/{entity}/MP/%/{}/{NODE_NAME}/{}/{}/{}/{QOS_KEY}",
                NODE_NAMESPACE.replace('/', "%"),
                topic.replace('/', "%"),
                t.dds_type_name(),
                t.rihs01()
            );
            tokens.push(session.liveliness().declare_token(token.clone()).wait().map_err(zerr(format!("liveliness token {token}")))?);
            let publisher = session.declare_publisher(key.clone()).congestion_control(congestion).wait().map_err(zerr(format!("declaring {key}")))?;
            let mut gid = zid_bytes;
            for (g, e) in gid[12..].iter_mut().zip(entity.to_le_bytes()) {
                *g ^= e;
            }
            Ok::<_, SinkError>(RmwPublisher { publisher, sequence_number: 0, gid })
        };
        let mut scalars = Vec::with_capacity(quantities.len());
        for &q in quantities {
            scalars.push((q, declare(super::mcap::scalar_topic(q).to_string(), &FLOAT64, CongestionControl::Drop)?));
        }
        let particles = declare(format!("{NODE_NAMESPACE}/particles"), &POINT_CLOUD2, CongestionControl::Drop)?;
        let events = declare(format!("{NODE_NAMESPACE}/events"), &STRING_MSG, CongestionControl::Block)?;
        Ok(Self { scalars, particles, events, _tokens: tokens })
    }

    /// Publishes a frame's scalars, particles and events (not its status).
    pub fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
        for scalar in &frame.scalars {
            if let Some((_, p)) = self.scalars.iter_mut().find(|(q, _)| *q == scalar.quantity) {
                p.put(cdr::float64(scalar.value))?;
            }
        }
        if let Some(particles) = &frame.particles {
            self.particles.put(cdr::point_cloud2(particles, frame.time_s))?;
        }
        for event in &frame.events {
            self.events.put(cdr::string(&event.to_json()))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn topic_key_and_attachment_follow_rmw_zenoh() {
        assert_eq!(
            topic_key(0, "/dpisim/pressure_drop", &FLOAT64),
            "0/dpisim/pressure_drop/std_msgs::msg::dds_::Float64_/RIHS01_705ba9c3d1a09df43737eb67095534de36fd426c0587779bda2bc51fe790182a"
        );
        let a = attachment(5, 7, &[9; 16]);
        assert_eq!(a.len(), 33);
        assert_eq!(&a[..8], &5i64.to_le_bytes());
        assert_eq!(a[16], 16);
    }
}
