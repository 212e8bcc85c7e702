//! The MCAP recording of the ROS 2 topics, `<out>/run.mcap` (`[output.mcap] enabled = true`).
//!
//! The file follows rosbag2's MCAP storage profile, for the standard tools (Foxglove, the `mcap`
//! CLI, rosbag2's MCAP plugin; tested here with the Python `mcap` + `mcap-ros2-support` packages
//! in tests/mcap_replay.rs, no ROS installation being available): header profile `ros2`, message encoding `cdr` (the payloads of
//! [`super::cdr`], the same bytes the zenoh sink publishes), schema encoding `ros2msg` with the
//! full `.msg` text, a dependency appended after a line of 80 `=` and `MSG: pkg/Type`, depth first
//! and in sorted order, as rosbag2's `LocalMessageDefinitionSource` writes it.
//!
//! | topic | type | unit | when |
//! | --- | --- | --- | --- |
//! | `/dpisim/status` | `dpisim_msgs/msg/Status` (`float64 sim_time_s, uint64 step, float64 wall_time_s, float64 real_time_factor`) | s, -, s, - | every frame, first |
//! | `/dpisim/pressure_drop` | `std_msgs/msg/Float64` | Pa | every frame |
//! | `/dpisim/flow_rate` | `std_msgs/msg/Float64` | m^3/s | every frame |
//! | `/dpisim/inhaled_volume` | `std_msgs/msg/Float64` | m^3 | every frame |
//! | `/dpisim/particles` | `sensor_msgs/msg/PointCloud2` (x y z vx vy vz diameter speed id) | m, m/s | frames with particles, at most `stream.particle_rate_hz` |
//! | `/dpisim/events` | `std_msgs/msg/String`, one JSON object | - | when something happens |
//!
//! One channel per topic, one per [`Quantity`] the frames carry ([`scalar_topic`]). Each frame is
//! recorded as its `/dpisim/status` message followed by the frame's other messages, all with the
//! same time: that is how `dpisim replay` ([`crate::io::replay`]) finds the frames again.
//!
//! Time: `log_time` = `publish_time` = the simulated time in ns (t = 0 at the start of the
//! inhalation), also the `header.stamp` of the particle clouds. Simulated, not wall time: the
//! recording then plays back on the simulation's own time line (`ros2 bag play`, Foxglove and
//! `dpisim replay` pace by `log_time`), two runs of one case line up, and the file does not depend
//! on how loaded the machine was. The wall time of every frame is in `/dpisim/status`.
//!
//! A metadata record `dpisim` holds `run_name` (the stream run name, `stream.run_name` else
//! `case.name`), `case_name`, `dpisim_version` and `time` (the convention above).
//!
//! Delivery is [`Delivery::Lossless`]: the solver waits for the writer rather than drop a frame.
//! Chunks are written uncompressed (the crate's lz4/zstd features build C libraries; see
//! Cargo.toml); a particle cloud costs 36 bytes per particle. A run that fails still finishes the
//! file (the sink set is finished on error too), so what was computed stays readable.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use super::{Delivery, Frame, Quantity, Sink, SinkError, cdr};

/// The recording's file name in the output folder.
pub const FILE_NAME: &str = "run.mcap";
/// MCAP header profile of rosbag2.
pub const PROFILE: &str = "ros2";
pub const MESSAGE_ENCODING: &str = "cdr";
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Name of the metadata record with the run's names.
pub const METADATA_NAME: &str = "dpisim";
pub const TIME_CONVENTION: &str = "log_time = publish_time = simulated time in ns (t = 0 at the start of the inhalation)";

pub const STATUS_TOPIC: &str = "/dpisim/status";
pub const PARTICLES_TOPIC: &str = "/dpisim/particles";
pub const EVENTS_TOPIC: &str = "/dpisim/events";

pub const FLOAT64_TYPE: &str = "std_msgs/msg/Float64";
pub const STRING_TYPE: &str = "std_msgs/msg/String";
pub const POINT_CLOUD2_TYPE: &str = "sensor_msgs/msg/PointCloud2";
/// dpisim's own status type: the layout of [`cdr::status`].
pub const STATUS_TYPE: &str = "dpisim_msgs/msg/Status";

/// The ROS 2 topic of a scalar (the names the ROS 2 sink uses, DESIGN.md §7).
pub fn scalar_topic(quantity: Quantity) -> &'static str {
    match quantity {
        Quantity::PressureDrop => "/dpisim/pressure_drop",
        Quantity::FlowRate => "/dpisim/flow_rate",
        Quantity::InhaledVolume => "/dpisim/inhaled_volume",
        Quantity::OutletMassFlow => "/dpisim/outlet_mass_flow",
        Quantity::EmittedMass => "/dpisim/emitted_mass",
    }
}

// The .msg definitions: fields (and PointField's constants) of the ROS 2 interfaces.
const FLOAT64_MSG: &str = "float64 data\n";
const STRING_MSG: &str = "string data\n";
const STATUS_MSG: &str = "# dpisim run status, SI units\n\
    float64 sim_time_s\n\
    uint64 step\n\
    float64 wall_time_s\n\
    float64 real_time_factor\n";
const POINT_CLOUD2_MSG: &str = "std_msgs/Header header\n\
    uint32 height\n\
    uint32 width\n\
    PointField[] fields\n\
    bool is_bigendian\n\
    uint32 point_step\n\
    uint32 row_step\n\
    uint8[] data\n\
    bool is_dense\n";
const POINT_FIELD_MSG: &str = "uint8 INT8 = 1\n\
    uint8 UINT8 = 2\n\
    uint8 INT16 = 3\n\
    uint8 UINT16 = 4\n\
    uint8 INT32 = 5\n\
    uint8 UINT32 = 6\n\
    uint8 FLOAT32 = 7\n\
    uint8 FLOAT64 = 8\n\
    string name\n\
    uint32 offset\n\
    uint8 datatype\n\
    uint32 count\n";
const HEADER_MSG: &str = "builtin_interfaces/Time stamp\nstring frame_id\n";
const TIME_MSG: &str = "int32 sec\nuint32 nanosec\n";

/// A `ros2msg` schema: the root definition, then each dependency after its delimiter, in the
/// order given (rosbag2: depth first, each level sorted by name).
fn ros2msg(root: &str, dependencies: &[(&str, &str)]) -> String {
    let mut text = root.to_string();
    for (name, definition) in dependencies {
        text.push('\n');
        text.push_str(&"=".repeat(80));
        text.push_str("\nMSG: ");
        text.push_str(name);
        text.push('\n');
        text.push_str(definition);
    }
    text
}

/// `(type name, ros2msg text)` of every type recorded.
pub fn schemas() -> [(&'static str, String); 4] {
    [
        (STATUS_TYPE, ros2msg(STATUS_MSG, &[])),
        (FLOAT64_TYPE, ros2msg(FLOAT64_MSG, &[])),
        (STRING_TYPE, ros2msg(STRING_MSG, &[])),
        (
            POINT_CLOUD2_TYPE,
            ros2msg(
                POINT_CLOUD2_MSG,
                &[
                    ("sensor_msgs/PointField", POINT_FIELD_MSG),
                    ("std_msgs/Header", HEADER_MSG),
                    ("builtin_interfaces/Time", TIME_MSG),
                ],
            ),
        ),
    ]
}

/// Simulated time as MCAP time, ns (the simulation starts at t = 0; a negative time saturates).
pub fn time_ns(time_s: f64) -> u64 {
    (time_s * 1e9).round() as u64
}

struct Channel {
    id: u16,
    /// Messages written on it so far (the MCAP `sequence`, per channel from 0).
    sequence: u32,
}

type Writer = ::mcap::Writer<BufWriter<File>>;

pub struct McapSink {
    path: PathBuf,
    /// None after `finish`.
    writer: Option<Writer>,
    status: Channel,
    scalars: Vec<(Quantity, Channel)>,
    particles: Channel,
    events: Channel,
}

/// The names of a run that go into the `dpisim` metadata record.
pub struct RunNames<'a> {
    pub run_name: &'a str,
    pub case_name: &'a str,
    /// The scalars the run reports: one channel each ([`Quantity::reported`]).
    pub quantities: &'a [Quantity],
}

impl McapSink {
    /// Creates `path` (replacing a previous recording) and writes the header, the schemas, one
    /// channel per topic and the metadata record.
    pub fn create(path: &Path, names: &RunNames) -> Result<Self, SinkError> {
        let err = mcap_err(path, "creating the recording");
        let file = File::create(path).map_err(|e| err(e.to_string()))?;
        let options = ::mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!("dpisim {}", env!("CARGO_PKG_VERSION")))
            .compression(None);
        let mut writer = options.create(BufWriter::new(file)).map_err(|e| err(e.to_string()))?;
        let mut schema_ids = BTreeMap::new();
        for (name, text) in schemas() {
            let id = writer.add_schema(name, SCHEMA_ENCODING, text.as_bytes()).map_err(|e| err(e.to_string()))?;
            schema_ids.insert(name, id);
        }
        let no_metadata = BTreeMap::new();
        let mut channel = |topic: &str, type_name: &str| -> Result<Channel, SinkError> {
            let id = writer.add_channel(schema_ids[type_name], topic, MESSAGE_ENCODING, &no_metadata).map_err(|e| err(e.to_string()))?;
            Ok(Channel { id, sequence: 0 })
        };
        let status = channel(STATUS_TOPIC, STATUS_TYPE)?;
        let mut scalars = Vec::with_capacity(names.quantities.len());
        for &q in names.quantities {
            scalars.push((q, channel(scalar_topic(q), FLOAT64_TYPE)?));
        }
        let particles = channel(PARTICLES_TOPIC, POINT_CLOUD2_TYPE)?;
        let events = channel(EVENTS_TOPIC, STRING_TYPE)?;
        let metadata = ::mcap::records::Metadata {
            name: METADATA_NAME.into(),
            metadata: BTreeMap::from([
                ("run_name".to_string(), names.run_name.to_string()),
                ("case_name".to_string(), names.case_name.to_string()),
                ("dpisim_version".to_string(), env!("CARGO_PKG_VERSION").to_string()),
                ("time".to_string(), TIME_CONVENTION.to_string()),
            ]),
        };
        writer.write_metadata(&metadata).map_err(|e| err(e.to_string()))?;
        Ok(Self { path: path.to_path_buf(), writer: Some(writer), status, scalars, particles, events })
    }
}

fn mcap_err(path: &Path, what: &str) -> impl Fn(String) -> SinkError + use<> {
    let (path, what) = (path.display().to_string(), what.to_string());
    move |why| SinkError::Mcap { path: path.clone(), what: what.clone(), why }
}

/// Writes one message on `channel` at `log_time_ns`.
fn put(writer: &mut Writer, channel: &mut Channel, log_time_ns: u64, data: &[u8]) -> Result<(), ::mcap::McapError> {
    let header = ::mcap::records::MessageHeader {
        channel_id: channel.id,
        sequence: channel.sequence,
        log_time: log_time_ns,
        publish_time: log_time_ns,
    };
    channel.sequence = channel.sequence.wrapping_add(1);
    writer.write_to_known_channel(&header, data)
}

impl McapSink {
    /// The frame's messages: status first, then scalars, particles, events, all at its time.
    fn record(&mut self, frame: &Frame) -> Result<(), ::mcap::McapError> {
        let Some(writer) = self.writer.as_mut() else { return Err(::mcap::McapError::AttemptedWriteAfterFailure) };
        let t = time_ns(frame.time_s);
        let status = cdr::status(frame.time_s, frame.step, frame.wall_time_s, frame.real_time_factor());
        put(writer, &mut self.status, t, &status)?;
        for scalar in &frame.scalars {
            if let Some((_, channel)) = self.scalars.iter_mut().find(|(q, _)| *q == scalar.quantity) {
                put(writer, channel, t, &cdr::float64(scalar.value))?;
            }
        }
        if let Some(particles) = &frame.particles {
            put(writer, &mut self.particles, t, &cdr::point_cloud2(particles, frame.time_s))?;
        }
        for event in &frame.events {
            put(writer, &mut self.events, t, &cdr::string(&event.to_json()))?;
        }
        Ok(())
    }
}

impl Sink for McapSink {
    fn name(&self) -> &'static str {
        "mcap"
    }

    fn delivery(&self) -> Delivery {
        Delivery::Lossless
    }

    fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
        self.record(frame).map_err(|e| {
            mcap_err(&self.path, &format!("writing the frame of step {} (t = {} s)", frame.step, frame.time_s))(e.to_string())
        })
    }

    /// Writes the summary section and footer, flushes and syncs the file.
    fn finish(&mut self) -> Result<(), SinkError> {
        let err = mcap_err(&self.path, "finishing the recording");
        let Some(mut writer) = self.writer.take() else { return Ok(()) };
        writer.finish().map_err(|e| err(e.to_string()))?;
        let file = writer.into_inner().into_inner().map_err(|e| err(e.error().to_string()))?;
        file.sync_all().map_err(|e| err(e.to_string()))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn point_cloud2_schema_lists_its_dependencies_as_rosbag2_does() {
        let text = &schemas()[3].1;
        let delimiters: Vec<&str> = text.lines().filter(|l| l.starts_with("MSG: ")).collect();
        assert_eq!(delimiters, ["MSG: sensor_msgs/PointField", "MSG: std_msgs/Header", "MSG: builtin_interfaces/Time"]);
        assert_eq!(text.lines().filter(|l| *l == "=".repeat(80)).count(), 3);
        assert!(text.starts_with("std_msgs/Header header\n"));
    }

    #[test]
    fn time_ns_rounds_to_the_nearest_nanosecond() {
        assert_eq!(time_ns(0.0), 0);
        assert_eq!(time_ns(0.001), 1_000_000);
        assert_eq!(time_ns(1.4), 1_400_000_000);
    }
}
