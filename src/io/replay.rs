//! `dpisim replay DIR`: a finished run's MCAP recording (`DIR/run.mcap`, [`super::sinks::mcap`])
//! published again through the same sinks a live run uses, so that a dashboard or a ROS 2 node
//! sees what the live run published: the same topics, payloads and attachments.
//!
//! [`read`] turns the recording back into the run's [`Frame`]s: a frame starts at each
//! `/dpisim/status` message (its simulated time, step and wall time) and takes the messages that
//! follow at the same `log_time` (scalars, the particle cloud, events). Everything is decoded and
//! checked before anything is published, so a truncated or corrupt file is refused whole, with
//! the file and what is wrong named. [`replay`] then hands the frames to a [`SinkSet`], paced by
//! simulated time: frame k goes out at wall time (t_k - t_0) / speed after the first (absolute
//! deadlines, so sleep overshoot does not accumulate), or at once with [`Pace::AsFastAsPossible`].
//!
//! What changes on the way: the particle states were recorded as FLOAT32, so the replayed
//! positions, velocities and diameters are those f32 values (re-encoded, they are the same bytes);
//! `speed` is recomputed from the f32 velocity, within 1 f32 ulp of the live value. Every recorded
//! particle cloud is replayed (the recording's own decimation, `stream.particle_rate_hz`, stays).

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

use super::sinks::mcap::{
    self as rec, EVENTS_TOPIC, FLOAT64_TYPE, MESSAGE_ENCODING, PARTICLES_TOPIC, POINT_CLOUD2_TYPE, PROFILE, SCHEMA_ENCODING,
    STATUS_TOPIC, STATUS_TYPE, STRING_TYPE,
};
use super::sinks::{Event, Frame, ParticleStates, Quantity, Scalar, SinkError, SinkSet, cdr};
use crate::Vec3;

/// Particle frames at most this often, s of simulated time, when replaying: in effect every
/// recorded cloud goes out.
pub const REPLAY_PARTICLE_INTERVAL_S: f64 = 1e-9;

#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    #[error("{dir}: no such directory (expected the output folder of a finished `dpisim run`)")]
    NoDir { dir: PathBuf },
    #[error("{path}: not found: the run in that folder did not record MCAP (enable it with [output.mcap] enabled = true)")]
    NoRecording { path: PathBuf },
    #[error("{path}: {source}")]
    Io { path: PathBuf, source: std::io::Error },
    #[error("{path}: truncated: the file ends after {messages} readable messages without its summary and footer (the recording was not finished)")]
    Truncated { path: PathBuf, messages: u64 },
    #[error("{path}: not a valid MCAP file after {messages} readable messages: {why}")]
    Corrupt { path: PathBuf, messages: u64, why: String },
    #[error("{path}: message {index} on {topic} at log_time {log_time_ns} ns: {why}")]
    Message { path: PathBuf, index: u64, topic: String, log_time_ns: u64, why: String },
    #[error("{path}: {why}")]
    Content { path: PathBuf, why: String },
}

/// A recording read back: the run's frames in order.
#[derive(Debug, Clone)]
pub struct Recording {
    pub path: PathBuf,
    /// The run name the live run published under (`dpisim` metadata record).
    pub run_name: String,
    pub case_name: String,
    pub frames: Vec<Frame>,
    pub messages: u64,
}

/// What a channel of the recording carries.
#[derive(Debug, Clone, Copy)]
enum Topic {
    Status,
    Scalar(Quantity),
    Particles,
    Events,
}

impl Topic {
    fn of(name: &str) -> Option<(Topic, &'static str)> {
        match name {
            STATUS_TOPIC => Some((Topic::Status, STATUS_TYPE)),
            PARTICLES_TOPIC => Some((Topic::Particles, POINT_CLOUD2_TYPE)),
            EVENTS_TOPIC => Some((Topic::Events, STRING_TYPE)),
            _ => Quantity::ALL.into_iter().find(|q| rec::scalar_topic(*q) == name).map(|q| (Topic::Scalar(q), FLOAT64_TYPE)),
        }
    }
}

/// Reads and decodes `dir/run.mcap`.
pub fn read(dir: &Path) -> Result<Recording, ReplayError> {
    if !dir.is_dir() {
        return Err(ReplayError::NoDir { dir: dir.to_path_buf() });
    }
    let path = dir.join(rec::FILE_NAME);
    if !path.is_file() {
        return Err(ReplayError::NoRecording { path });
    }
    let bytes = std::fs::read(&path).map_err(|source| ReplayError::Io { path: path.clone(), source })?;
    Reader { path, schemas: Default::default(), channels: Default::default(), messages: 0 }.read(&bytes)
}

struct Reader {
    path: PathBuf,
    /// Schema id -> (name, encoding).
    schemas: std::collections::HashMap<u16, (String, String)>,
    /// Channel id -> (topic name, what it carries).
    channels: std::collections::HashMap<u16, (String, Topic)>,
    messages: u64,
}

impl Reader {
    fn content(&self, why: impl Into<String>) -> ReplayError {
        ReplayError::Content { path: self.path.clone(), why: why.into() }
    }

    fn read(mut self, bytes: &[u8]) -> Result<Recording, ReplayError> {
        use ::mcap::records::Record;
        let corrupt = |s: &Self, e: ::mcap::McapError| match e {
            ::mcap::McapError::UnexpectedEof => {
                ReplayError::Truncated { path: s.path.clone(), messages: s.messages }
            }
            e => ReplayError::Corrupt { path: s.path.clone(), messages: s.messages, why: e.to_string() },
        };
        let records = ::mcap::read::ChunkFlattener::new_with_options(bytes, ::mcap::read::Options::ValidateChunkCrcs.into())
            .map_err(|e| corrupt(&self, e))?;
        let mut frames: Vec<Frame> = Vec::new();
        let (mut names, mut profile, mut footer) = (None, None, false);
        // A message that does not decode is reported after the file has been read to its end: a
        // damaged chunk shows its CRC error only once the chunk is through, and that is the cause.
        let mut bad_message = None;
        for record in records {
            match record.map_err(|e| corrupt(&self, e))? {
                Record::Header(h) => profile = Some(h.profile),
                Record::Schema { header, .. } => {
                    self.schemas.insert(header.id, (header.name, header.encoding));
                }
                Record::Channel(c) => self.add_channel(c)?,
                Record::Message { header, data } => {
                    self.messages += 1;
                    if bad_message.is_none() {
                        bad_message = self.message(&mut frames, &header, &data).err();
                    }
                }
                Record::Metadata(m) if m.name == rec::METADATA_NAME => names = Some(m.metadata),
                Record::Footer(_) => footer = true,
                _ => {}
            }
        }
        if !footer {
            return Err(ReplayError::Truncated { path: self.path, messages: self.messages });
        }
        if let Some(e) = bad_message {
            return Err(e);
        }
        if profile.as_deref() != Some(PROFILE) {
            return Err(self.content(format!("MCAP profile {profile:?}, expected \"{PROFILE}\" (a dpisim recording)")));
        }
        let names = names.ok_or_else(|| self.content(format!("no '{}' metadata record (not a dpisim recording)", rec::METADATA_NAME)))?;
        let name = |key: &str| names.get(key).cloned().ok_or_else(|| self.content(format!("the '{}' metadata has no '{key}'", rec::METADATA_NAME)));
        let (run_name, case_name) = (name("run_name")?, name("case_name")?);
        if frames.is_empty() {
            return Err(self.content("the recording holds no frame (no /dpisim/status message)"));
        }
        Ok(Recording { path: self.path, run_name, case_name, frames, messages: self.messages })
    }

    fn add_channel(&mut self, c: ::mcap::records::Channel) -> Result<(), ReplayError> {
        let (topic, type_name) =
            Topic::of(&c.topic).ok_or_else(|| self.content(format!("channel {} has topic '{}', which this build does not record", c.id, c.topic)))?;
        let schema = self.schemas.get(&c.schema_id);
        let expected = (type_name.to_string(), SCHEMA_ENCODING.to_string());
        if schema != Some(&expected) || c.message_encoding != MESSAGE_ENCODING {
            return Err(self.content(format!(
                "channel '{}': schema {schema:?} with message encoding '{}', expected ({type_name}, {SCHEMA_ENCODING}) with '{MESSAGE_ENCODING}'",
                c.topic, c.message_encoding
            )));
        }
        self.channels.insert(c.id, (c.topic, topic));
        Ok(())
    }

    fn message(&self, frames: &mut Vec<Frame>, header: &::mcap::records::MessageHeader, data: &[u8]) -> Result<(), ReplayError> {
        let (name, topic) = self.channels.get(&header.channel_id).ok_or_else(|| {
            self.content(format!("message {} refers to channel {}, which was not declared before it", self.messages, header.channel_id))
        })?;
        let err = |why: String| ReplayError::Message {
            path: self.path.clone(),
            index: self.messages,
            topic: name.clone(),
            log_time_ns: header.log_time,
            why,
        };
        if let Topic::Status = topic {
            let (time_s, step, wall_time_s) = decode_status(data).map_err(err)?;
            if rec::time_ns(time_s) != header.log_time {
                return Err(err(format!("status time {time_s} s is not the message's log_time")));
            }
            if frames.last().is_some_and(|f| f.time_s > time_s) {
                return Err(err(format!("status time {time_s} s goes back in time")));
            }
            frames.push(Frame::new(time_s, step, wall_time_s));
            return Ok(());
        }
        let frame = match frames.last_mut() {
            Some(f) if rec::time_ns(f.time_s) == header.log_time => f,
            _ => return Err(err(format!("not in a frame: each frame starts with a {STATUS_TOPIC} message at its time"))),
        };
        match topic {
            Topic::Status => unreachable!("handled above"),
            Topic::Scalar(quantity) => frame.scalars.push(Scalar { quantity: *quantity, value: decode_float64(data).map_err(err)? }),
            Topic::Particles => frame.particles = Some(Arc::new(decode_point_cloud2(data).map_err(err)?)),
            Topic::Events => frame.events.push(decode_event(data).map_err(err)?),
        }
        Ok(())
    }
}

/// A little-endian CDR reader, the counterpart of [`cdr`]'s writer (alignment relative to the
/// end of the 4-byte header).
struct CdrReader<'a> {
    buf: &'a [u8],
    at: usize,
}

impl<'a> CdrReader<'a> {
    fn new(buf: &'a [u8]) -> Result<Self, String> {
        if buf.len() < 4 || buf[..4] != cdr::HEADER {
            return Err(format!("not a little-endian CDR payload (header {:02x?})", &buf[..buf.len().min(4)]));
        }
        Ok(Self { buf, at: 4 })
    }

    fn take(&mut self, n: usize, align: usize) -> Result<&'a [u8], String> {
        self.at += (align - (self.at - 4) % align) % align;
        let bytes = self.buf.get(self.at..self.at + n).ok_or_else(|| format!("payload ends at byte {} (wanted {n} more)", self.buf.len()))?;
        self.at += n;
        Ok(bytes)
    }

    fn u8(&mut self) -> Result<u8, String> {
        Ok(self.take(1, 1)?[0])
    }
    fn u32(&mut self) -> Result<u32, String> {
        Ok(u32::from_le_bytes(self.take(4, 4)?.try_into().map_err(|_| "u32")?))
    }
    fn i32(&mut self) -> Result<i32, String> {
        Ok(i32::from_le_bytes(self.take(4, 4)?.try_into().map_err(|_| "i32")?))
    }
    fn u64(&mut self) -> Result<u64, String> {
        Ok(u64::from_le_bytes(self.take(8, 8)?.try_into().map_err(|_| "u64")?))
    }
    fn f64(&mut self) -> Result<f64, String> {
        Ok(f64::from_le_bytes(self.take(8, 8)?.try_into().map_err(|_| "f64")?))
    }
    fn string(&mut self) -> Result<&'a str, String> {
        let n = self.u32()? as usize;
        let bytes = self.take(n, 1)?;
        match bytes.split_last() {
            Some((0, text)) => std::str::from_utf8(text).map_err(|e| format!("a string that is not UTF-8: {e}")),
            _ => Err("a string without its terminating NUL".into()),
        }
    }
    fn end(&self) -> Result<(), String> {
        if self.at == self.buf.len() { Ok(()) } else { Err(format!("{} bytes left over after the message", self.buf.len() - self.at)) }
    }
}

fn decode_status(data: &[u8]) -> Result<(f64, u64, f64), String> {
    let mut r = CdrReader::new(data)?;
    let (time_s, step, wall_time_s, _real_time_factor) = (r.f64()?, r.u64()?, r.f64()?, r.f64()?);
    r.end()?;
    if !(time_s.is_finite() && time_s >= 0.0 && wall_time_s.is_finite()) {
        return Err(format!("status with sim_time_s {time_s}, wall_time_s {wall_time_s}"));
    }
    Ok((time_s, step, wall_time_s))
}

fn decode_float64(data: &[u8]) -> Result<f64, String> {
    let mut r = CdrReader::new(data)?;
    let value = r.f64()?;
    r.end()?;
    Ok(value)
}

/// An event as [`Event::to_json`] writes it; anything else is refused (it would not replay as
/// the same bytes).
fn decode_event(data: &[u8]) -> Result<Event, String> {
    let mut r = CdrReader::new(data)?;
    let text = r.string()?;
    r.end()?;
    let v: serde_json::Value = serde_json::from_str(text).map_err(|e| format!("event '{text}' is not JSON: {e}"))?;
    let time_s = v["time_s"].as_f64();
    let event = match (v["event"].as_str(), time_s, v["step"].as_u64()) {
        (Some("dose_protector_opened"), Some(time_s), _) => Event::DoseProtectorOpened { time_s },
        (Some("run_finished"), Some(time_s), Some(step)) => Event::RunFinished { time_s, step },
        _ => return Err(format!("event '{text}' is not one this build writes")),
    };
    if event.to_json() != text {
        return Err(format!("event '{text}' does not read back as written ({})", event.to_json()));
    }
    Ok(event)
}

/// A particle cloud in the layout of [`cdr::point_cloud2`] (the field table is checked, not
/// assumed).
fn decode_point_cloud2(data: &[u8]) -> Result<ParticleStates, String> {
    let mut r = CdrReader::new(data)?;
    let (_sec, _nanosec) = (r.i32()?, r.u32()?);
    let frame_id = r.string()?;
    let (height, width) = (r.u32()?, r.u32()?);
    let n_fields = r.u32()? as usize;
    let mut fields = Vec::with_capacity(n_fields.min(64));
    for _ in 0..n_fields {
        let (name, offset, datatype, count) = (r.string()?, r.u32()?, r.u8()?, r.u32()?);
        fields.push((name, offset, datatype, count));
    }
    let expected: Vec<_> = cdr::PARTICLE_FIELDS.iter().enumerate().map(|(i, (name, dt))| (*name, 4 * i as u32, *dt, 1)).collect();
    if fields != expected {
        return Err(format!("point fields {fields:?}, expected dpisim's {expected:?}"));
    }
    let (is_bigendian, point_step, row_step) = (r.u8()?, r.u32()?, r.u32()?);
    let n = width as usize;
    let len = r.u32()? as usize;
    if frame_id != cdr::DEVICE_FRAME_ID || height != 1 || is_bigendian != 0 || point_step != cdr::PARTICLE_POINT_STEP {
        return Err(format!("a cloud with frame_id '{frame_id}', height {height}, is_bigendian {is_bigendian}, point_step {point_step}"));
    }
    if row_step as usize != n * point_step as usize || len != row_step as usize {
        return Err(format!("{width} points of {point_step} bytes but row_step {row_step} and {len} data bytes"));
    }
    let points = r.take(len, 1)?;
    let _is_dense = r.u8()?;
    r.end()?;
    let mut states = ParticleStates::default();
    for p in points.chunks_exact(cdr::PARTICLE_POINT_STEP as usize) {
        let f = |k: usize| f64::from(f32::from_le_bytes([p[4 * k], p[4 * k + 1], p[4 * k + 2], p[4 * k + 3]]));
        states.position.push(Vec3::new(f(0), f(1), f(2)));
        states.velocity.push(Vec3::new(f(3), f(4), f(5)));
        states.diameter_m.push(f(6));
        states.id.push(u64::from(u32::from_le_bytes([p[32], p[33], p[34], p[35]])));
    }
    Ok(states)
}

/// The sinks of a replay: the zenoh sink of `cfg`, publishing under `dpisim/<run_name>/` (refused,
/// by name, in a build without the `zenoh` feature).
pub fn zenoh_sinks(cfg: &crate::case::ZenohConfig, run_name: &str) -> Result<SinkSet, SinkError> {
    let mut set = SinkSet::default();
    set.add(super::sinks::open_zenoh_plain(cfg, run_name)?, REPLAY_PARTICLE_INTERVAL_S)?;
    Ok(set)
}

/// How fast a replay goes.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Pace {
    /// Simulated seconds per wall second (1 = real time); > 0.
    Speed(f64),
    AsFastAsPossible,
}

/// What a replay did.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplayReport {
    pub frames: u64,
    /// Simulated time from the first frame to the last, s.
    pub sim_span_s: f64,
    /// Wall time from the first frame handed to the sinks to the last, s.
    pub wall_s: f64,
}

/// Hands the frames to `sinks`, paced by simulated time.
pub fn replay(frames: &[Frame], sinks: &mut SinkSet, pace: Pace) -> ReplayReport {
    let t0 = frames.first().map_or(0.0, |f| f.time_s);
    let started = Instant::now();
    for frame in frames {
        if let Pace::Speed(speed) = pace {
            let due = Duration::from_secs_f64(((frame.time_s - t0) / speed).max(0.0));
            if let Some(wait) = due.checked_sub(started.elapsed()) {
                std::thread::sleep(wait);
            }
        }
        // No solver to protect: wait for the sink rather than drop (a replay loses nothing in
        // the channel; zenoh itself may still drop for a slow subscriber).
        sinks.offer_waiting(frame.clone());
    }
    ReplayReport {
        frames: frames.len() as u64,
        sim_span_s: frames.last().map_or(0.0, |f| f.time_s - t0),
        wall_s: started.elapsed().as_secs_f64(),
    }
}
