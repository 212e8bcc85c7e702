//! Sinks at the edge of the solver (DESIGN.md §3 step 8, §7; STYLE.md "Sinks at the edge").
//!
//! The solver knows nothing of zenoh, ROS 2 or rerun. Once per output interval it builds a
//! [`Frame`] (simulated time, step, wall time, named scalars with units, particle states when a
//! sink wants them, events) and calls [`SinkSet::offer`]. Each enabled sink runs on its own worker
//! thread, fed through a bounded channel (`std::sync::mpsc::sync_channel`, [`CHANNEL_CAPACITY`]
//! frames):
//!
//! - a visual or stream sink ([`Delivery::DropWhenFull`], e.g. zenoh) never makes the solver
//!   wait: when its channel is full the frame is dropped and counted. Events are never dropped
//!   with it: they ride on the next frame that gets through (or on the flush in
//!   [`SinkSet::finish`]);
//! - a recording sink ([`Delivery::Lossless`], e.g. an MCAP or rerun file, later) loses nothing:
//!   a full channel makes `offer` wait for the writer (disk, never a network).
//!
//! Rates: every offered frame carries the scalars (one per output interval); particle states are
//! decimated per sink to `stream.particle_rate_hz` of simulated time ([`SinkSet::wants_particles`]
//! tells the solver whether to copy them at all).
//!
//! [`SinkSet::finish`] sends what is pending, closes the channels, joins the workers and returns
//! per-sink [`SinkStats`] (frames sent, frames dropped), which the run writes into summary.json.

pub mod cdr;
pub mod mcap;
#[cfg(feature = "zenoh")]
pub mod rmw_zenoh;
pub mod ros_types;
#[cfg(feature = "rerun")]
pub mod rerun;
#[cfg(feature = "ros2")]
pub mod ros2;
#[cfg(feature = "zenoh")]
pub mod zenoh;

use std::sync::Arc;
use std::sync::mpsc::{Receiver, SyncSender, TrySendError, sync_channel};
use std::thread::JoinHandle;

use crate::Vec3;
use crate::case::Case;
use crate::dem::ParticleSet;
use crate::io::live::RunLink;

/// Frames a sink's channel holds before a stream sink drops (or a recording sink waits).
pub const CHANNEL_CAPACITY: usize = 64;

/// A scalar the solver reports, with its unit (SI, DESIGN.md §7).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Quantity {
    /// Inlet-outlet pressure drop, Pa.
    PressureDrop,
    /// Volumetric flow rate through the device, m^3/s.
    FlowRate,
    /// Volume of air drawn through the device since t = 0, m^3.
    InhaledVolume,
    /// Carrier mass emitted through the outlet in the last output interval over its length,
    /// kg/s (scenes with particles, `observe`).
    OutletMassFlow,
    /// Carrier mass emitted through the outlet since t = 0, kg (scenes with particles).
    EmittedMass,
}

impl Quantity {
    /// Name with its unit, as in summary.json.
    pub fn name(self) -> &'static str {
        match self {
            Quantity::PressureDrop => "pressure_drop_pa",
            Quantity::FlowRate => "flow_rate_m3_s",
            Quantity::InhaledVolume => "inhaled_volume_m3",
            Quantity::OutletMassFlow => "outlet_mass_flow_kg_s",
            Quantity::EmittedMass => "emitted_mass_kg",
        }
    }

    pub fn unit(self) -> &'static str {
        match self {
            Quantity::PressureDrop => "Pa",
            Quantity::FlowRate => "m^3/s",
            Quantity::InhaledVolume => "m^3",
            Quantity::OutletMassFlow => "kg/s",
            Quantity::EmittedMass => "kg",
        }
    }

    /// Topic under `dpisim/<run>/`.
    pub fn topic(self) -> &'static str {
        match self {
            Quantity::PressureDrop => "pressure_drop",
            Quantity::FlowRate => "flow_rate",
            Quantity::InhaledVolume => "inhaled_volume",
            Quantity::OutletMassFlow => "outlet/mass_flow",
            Quantity::EmittedMass => "outlet/emitted_mass",
        }
    }

    pub const ALL: [Quantity; 5] =
        [Quantity::PressureDrop, Quantity::FlowRate, Quantity::InhaledVolume, Quantity::OutletMassFlow, Quantity::EmittedMass];

    /// The scalars a case's frames carry (the sinks declare only these): the drive's, and the
    /// outlet's in a scene with particles.
    pub fn reported(case: &Case) -> Vec<Quantity> {
        let particles = case.carriers.enabled;
        Self::ALL.into_iter().filter(|q| particles || !matches!(q, Quantity::OutletMassFlow | Quantity::EmittedMass)).collect()
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Scalar {
    pub quantity: Quantity,
    pub value: f64,
}

/// Particle states of one frame (struct of arrays, SI: m, m/s).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ParticleStates {
    pub id: Vec<u64>,
    pub position: Vec<Vec3>,
    pub velocity: Vec<Vec3>,
    pub diameter_m: Vec<f64>,
}

impl ParticleStates {
    pub fn from_set(set: &ParticleSet) -> Self {
        Self {
            id: set.id.clone(),
            position: set.position.clone(),
            velocity: set.velocity.clone(),
            diameter_m: set.radius.iter().map(|r| 2.0 * r).collect(),
        }
    }

    /// The fines of a tracer set, all of `diameter_m`.
    pub fn from_tracers(set: &crate::tracers::TracerSet, diameter_m: f64) -> Self {
        Self {
            id: set.id.iter().map(|&i| u64::from(i)).collect(),
            position: set.position.clone(),
            velocity: set.velocity.clone(),
            diameter_m: vec![diameter_m; set.id.len()],
        }
    }

    pub fn len(&self) -> usize {
        self.id.len()
    }

    pub fn is_empty(&self) -> bool {
        self.id.is_empty()
    }
}

/// Something that happened during the run, published on `events`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Event {
    /// The dose protector retracted (the powder is exposed) at `time_s`; at t = 0 when the case
    /// has no dose protector.
    DoseProtectorOpened { time_s: f64 },
    /// The run reached its end time; the last frame of the run carries it.
    RunFinished { time_s: f64, step: u64 },
    /// A live-input sample was rejected (`reason`: `io::live::RejectReason::name`); `time_s` is
    /// the simulated time being computed when it arrived; NaN sample fields (a malformed
    /// payload) are written as null.
    InputRejected { time_s: f64, reason: &'static str, sample_time_s: f64, value: f64 },
    /// The live source was silent for its timeout; `policy`: stop, hold or ramp_to_zero.
    InputTimedOut { time_s: f64, last_sample_s: f64, policy: &'static str },
    /// The run ended before its end time (`reason`: input_timeout, control_stop), at the last
    /// time computed; `run_finished` follows.
    RunStopped { time_s: f64, step: u64, reason: &'static str },
}

impl Event {
    pub fn name(self) -> &'static str {
        match self {
            Event::DoseProtectorOpened { .. } => "dose_protector_opened",
            Event::RunFinished { .. } => "run_finished",
            Event::InputRejected { .. } => "input_rejected",
            Event::InputTimedOut { .. } => "input_timed_out",
            Event::RunStopped { .. } => "run_stopped",
        }
    }

    /// The event as one JSON object: `{"event": NAME, "time_s": T[, "step": N]}`.
    pub fn to_json(self) -> String {
        let value = match self {
            Event::DoseProtectorOpened { time_s } => serde_json::json!({ "event": self.name(), "time_s": time_s }),
            Event::RunFinished { time_s, step } => {
                serde_json::json!({ "event": self.name(), "time_s": time_s, "step": step })
            }
            // serde_json writes a non-finite f64 as null.
            Event::InputRejected { time_s, reason, sample_time_s, value } => serde_json::json!({
                "event": self.name(), "time_s": time_s, "reason": reason, "sample_time_s": sample_time_s, "value": value
            }),
            Event::InputTimedOut { time_s, last_sample_s, policy } => serde_json::json!({
                "event": self.name(), "time_s": time_s, "last_sample_s": last_sample_s, "policy": policy
            }),
            Event::RunStopped { time_s, step, reason } => {
                serde_json::json!({ "event": self.name(), "time_s": time_s, "step": step, "reason": reason })
            }
        };
        value.to_string()
    }
}

/// What the solver hands to the sinks once per output interval.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    /// Simulated time, s.
    pub time_s: f64,
    pub step: u64,
    /// Wall time since the run started, s.
    pub wall_time_s: f64,
    pub scalars: Vec<Scalar>,
    /// Particle states (the carriers); None when the scene has none or no sink is due for them.
    pub particles: Option<Arc<ParticleStates>>,
    /// The fines in the device, with the carriers' decimation; None as `particles`. Only the
    /// rerun recording draws them so far (`device/fines`).
    pub fines: Option<Arc<ParticleStates>>,
    /// Events since the previous frame.
    pub events: Vec<Event>,
    /// Lag behind a live input (published in `status`); None when the drive is not live.
    pub input: Option<InputLag>,
    /// The section PNGs written at this frame's time (fluid scenes: `sections/t<ms>ms_<field>.png`,
    /// already on disk); the rerun recording logs them as images.
    pub section_images: Vec<std::path::PathBuf>,
}

/// The lag of the run behind its live input at the frame's time (`io::live`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InputLag {
    /// Newest accepted sample's time minus the frame's time, s.
    pub lag_s: f64,
    /// Wall seconds from the arrival of the sample covering the frame's time to its computation.
    pub wall_lag_s: f64,
}

impl Frame {
    pub fn new(time_s: f64, step: u64, wall_time_s: f64) -> Self {
        Self { time_s, step, wall_time_s, scalars: Vec::new(), particles: None, fines: None, events: Vec::new(), input: None, section_images: Vec::new() }
    }

    pub fn with_scalar(mut self, quantity: Quantity, value: f64) -> Self {
        self.scalars.push(Scalar { quantity, value });
        self
    }

    pub fn scalar(&self, quantity: Quantity) -> Option<f64> {
        self.scalars.iter().find(|s| s.quantity == quantity).map(|s| s.value)
    }

    /// Simulated seconds per wall second (0 before any wall time has passed).
    pub fn real_time_factor(&self) -> f64 {
        if self.wall_time_s > 0.0 { self.time_s / self.wall_time_s } else { 0.0 }
    }
}

/// What a sink does when its channel is full.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Delivery {
    /// Visual and network streams: drop the frame and count it; the solver never waits.
    DropWhenFull,
    /// Recorded outputs: wait for the writer; nothing is lost.
    Lossless,
}

#[derive(Debug, thiserror::Error)]
pub enum SinkError {
    #[error("stream sink '{sink}' is not available in this build: {why}")]
    Unavailable { sink: &'static str, why: &'static str },
    #[error("stream.run_name '{run_name}' cannot be used in a zenoh key (no '*', '$', '#', '?', spaces or empty '/' segments): {why}")]
    BadRunName { run_name: String, why: String },
    #[error("zenoh: {what}: {why}")]
    Zenoh { what: String, why: String },
    #[error("MCAP recording {path}: {what}: {why}")]
    Mcap { path: String, what: String, why: String },
    #[error("ROS 2 (DDS): {what}: {why}")]
    Ros2 { what: String, why: String },
    #[error("rerun recording: {what}: {why}")]
    Rerun { what: String, why: String },
    #[error("stream sink '{sink}' worker thread could not be started: {source}")]
    Spawn { sink: &'static str, source: std::io::Error },
}

/// A sink: runs on its own worker thread, receives the frames in order.
pub trait Sink: Send {
    fn name(&self) -> &'static str;
    fn delivery(&self) -> Delivery;
    /// Publishes or records one frame. An error is counted by the worker; a stream sink goes on
    /// with the next frame.
    fn write(&mut self, frame: &Frame) -> Result<(), SinkError>;
    /// Called once after the last frame: flush and close.
    fn finish(&mut self) -> Result<(), SinkError>;
}

/// Per-sink figures for summary.json.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SinkStats {
    pub name: &'static str,
    /// Frames the sink published or recorded.
    pub frames_sent: u64,
    /// Frames dropped because the channel was full (stream sinks only).
    pub frames_dropped: u64,
    /// Frames the sink's `write` failed on (counted, not retried).
    pub write_errors: u64,
    /// Of the frames sent, those with particle states.
    pub particle_frames_sent: u64,
    /// The first error, if any (`write` or `finish`).
    pub first_error: Option<String>,
}

/// What the worker thread reports when it ends.
#[derive(Debug, Default)]
struct WorkerStats {
    frames_sent: u64,
    write_errors: u64,
    particle_frames_sent: u64,
    first_error: Option<String>,
}

fn worker(mut sink: Box<dyn Sink>, frames: Receiver<Frame>) -> WorkerStats {
    let mut stats = WorkerStats::default();
    for frame in frames {
        match sink.write(&frame) {
            Ok(()) => {
                stats.frames_sent += 1;
                stats.particle_frames_sent += u64::from(frame.particles.is_some());
            }
            Err(e) => {
                stats.write_errors += 1;
                stats.first_error.get_or_insert_with(|| e.to_string());
            }
        }
    }
    if let Err(e) = sink.finish() {
        stats.first_error.get_or_insert_with(|| e.to_string());
    }
    stats
}

/// The solver side of one sink.
struct Channel {
    name: &'static str,
    delivery: Delivery,
    tx: Option<SyncSender<Frame>>,
    thread: Option<JoinHandle<WorkerStats>>,
    /// Simulated time from which the next particle frame is due, s.
    next_particles_s: f64,
    particle_interval_s: f64,
    /// Events of dropped frames, sent with the next frame that gets through.
    pending_events: Vec<Event>,
    dropped: u64,
}

impl Channel {
    fn particles_due(&self, time_s: f64) -> bool {
        // A relative tolerance so that t = k / rate lands on its own slot despite rounding.
        time_s >= self.next_particles_s - 1e-9 * self.particle_interval_s
    }

    fn offer(&mut self, frame: &Frame, wait: bool) {
        let Some(tx) = &self.tx else { return };
        let with_particles = (frame.particles.is_some() || frame.fines.is_some()) && self.particles_due(frame.time_s);
        let mut events = std::mem::take(&mut self.pending_events);
        events.extend_from_slice(&frame.events);
        let own = Frame {
            time_s: frame.time_s,
            step: frame.step,
            wall_time_s: frame.wall_time_s,
            scalars: frame.scalars.clone(),
            particles: if with_particles { frame.particles.clone() } else { None },
            fines: if with_particles { frame.fines.clone() } else { None },
            events,
            input: frame.input,
            section_images: frame.section_images.clone(),
        };
        let sent = match self.delivery {
            Delivery::Lossless => tx.send(own).map_err(|e| e.0),
            Delivery::DropWhenFull if wait => tx.send(own).map_err(|e| e.0),
            Delivery::DropWhenFull => match tx.try_send(own) {
                Ok(()) => Ok(()),
                Err(TrySendError::Full(own)) => {
                    self.dropped += 1;
                    Err(own)
                }
                Err(TrySendError::Disconnected(own)) => Err(own),
            },
        };
        match sent {
            Ok(()) if with_particles => {
                let k = (frame.time_s / self.particle_interval_s + 1e-9).floor() + 1.0;
                self.next_particles_s = k * self.particle_interval_s;
            }
            Ok(()) => {}
            Err(own) => self.pending_events = own.events,
        }
    }

    fn finish(mut self, last: Option<&Frame>) -> SinkStats {
        // The flush may wait: the run is over, and the events must go out.
        if let (Some(tx), Some(last), false) = (&self.tx, last, self.pending_events.is_empty()) {
            let events = std::mem::take(&mut self.pending_events);
            let _ = tx.send(Frame { scalars: Vec::new(), particles: None, fines: None, events, section_images: Vec::new(), ..last.clone() });
        }
        drop(self.tx.take());
        let worker = match self.thread.take().map(JoinHandle::join) {
            Some(Ok(stats)) => stats,
            Some(Err(_)) => WorkerStats { first_error: Some("the worker thread panicked".into()), ..Default::default() },
            None => WorkerStats::default(),
        };
        SinkStats {
            name: self.name,
            frames_sent: worker.frames_sent,
            frames_dropped: self.dropped,
            write_errors: worker.write_errors,
            particle_frames_sent: worker.particle_frames_sent,
            first_error: worker.first_error,
        }
    }
}

#[cfg(feature = "zenoh")]
fn open_zenoh(stream: &crate::case::StreamConfig, run_name: &str, link: &RunLink, quantities: &[Quantity]) -> Result<Box<dyn Sink>, SinkError> {
    let sink = match link.session() {
        Some(session) => zenoh::ZenohSink::on_session(session.clone(), run_name)?,
        None => zenoh::ZenohSink::open(&stream.zenoh, run_name)?,
    }
    .only(quantities);
    if stream.rmw_zenoh { Ok(Box::new(sink.with_rmw_zenoh(stream.ros2.domain_id)?)) } else { Ok(Box::new(sink)) }
}

#[cfg(not(feature = "zenoh"))]
fn open_zenoh(_stream: &crate::case::StreamConfig, _run_name: &str, _link: &RunLink, _quantities: &[Quantity]) -> Result<Box<dyn Sink>, SinkError> {
    Err(SinkError::Unavailable { sink: "zenoh", why: "dpisim was built without the `zenoh` cargo feature" })
}

/// A zenoh sink on a session of its own (`dpisim replay`: no run link, no ROS 2 layout).
#[cfg(feature = "zenoh")]
pub(crate) fn open_zenoh_plain(cfg: &crate::case::ZenohConfig, run_name: &str) -> Result<Box<dyn Sink>, SinkError> {
    Ok(Box::new(zenoh::ZenohSink::open(cfg, run_name)?))
}

#[cfg(not(feature = "zenoh"))]
pub(crate) fn open_zenoh_plain(_cfg: &crate::case::ZenohConfig, _run_name: &str) -> Result<Box<dyn Sink>, SinkError> {
    Err(SinkError::Unavailable { sink: "zenoh", why: "dpisim was built without the `zenoh` cargo feature" })
}

#[cfg(feature = "rerun")]
fn open_rerun(case: &Case, base_dir: &std::path::Path, out_dir: &std::path::Path, quantities: &[Quantity]) -> Result<Vec<Box<dyn Sink>>, SinkError> {
    self::rerun::open(case, base_dir, out_dir, quantities)
}

#[cfg(not(feature = "rerun"))]
fn open_rerun(_case: &Case, _base_dir: &std::path::Path, _out_dir: &std::path::Path, _quantities: &[Quantity]) -> Result<Vec<Box<dyn Sink>>, SinkError> {
    Err(SinkError::Unavailable { sink: "rerun", why: "dpisim was built without the `rerun` cargo feature" })
}

#[cfg(feature = "ros2")]
fn open_ros2(cfg: &crate::case::Ros2Config, quantities: &[Quantity]) -> Result<Box<dyn Sink>, SinkError> {
    Ok(Box::new(ros2::Ros2Sink::open(cfg, quantities)?))
}

#[cfg(not(feature = "ros2"))]
fn open_ros2(_cfg: &crate::case::Ros2Config, _quantities: &[Quantity]) -> Result<Box<dyn Sink>, SinkError> {
    Err(SinkError::Unavailable { sink: "ros2", why: "dpisim was built without the `ros2` cargo feature" })
}

/// The enabled sinks of a run, one worker thread each.
#[derive(Default)]
pub struct SinkSet {
    channels: Vec<Channel>,
    /// The last frame offered (its time and step stamp the final flush).
    last: Option<Frame>,
}

impl SinkSet {
    /// The sinks the case enables (`[stream.zenoh]`, `[stream.ros2]`, `[output.mcap]` and
    /// `[output.rerun]`, recorded into `out`); none when nothing is enabled. A sink this build
    /// lacks (zenoh, ROS 2 or rerun built without their cargo feature) is refused here, before
    /// anything is computed. `base_dir` is the case file's folder (the rerun sink builds the
    /// device mesh from the geometry); the zenoh sink publishes on the run's session when `link`
    /// has one (the session the live input and the control queryable share).
    pub fn from_case(case: &Case, base_dir: &std::path::Path, out: &crate::io::OutputDir, link: &RunLink) -> Result<Self, SinkError> {
        let stream = &case.stream;
        let particle_interval_s = 1.0 / stream.particle_rate_hz;
        let mut set = Self::default();
        let quantities = Quantity::reported(case);
        if stream.zenoh.enabled {
            set.add(open_zenoh(stream, crate::io::live::link::run_name(case), link, &quantities)?, particle_interval_s)?;
        }
        if case.output.mcap.enabled {
            let names = mcap::RunNames { run_name: crate::io::live::link::run_name(case), case_name: &case.case.name, quantities: &quantities };
            set.add(Box::new(mcap::McapSink::create(&out.file(mcap::FILE_NAME), &names)?), particle_interval_s)?;
        }
        if stream.ros2.enabled {
            let rate_hz = stream.ros2.particle_rate_hz.unwrap_or(stream.particle_rate_hz);
            set.add(open_ros2(&stream.ros2, &quantities)?, 1.0 / rate_hz)?;
        }
        if case.output.rerun.enabled {
            for sink in open_rerun(case, base_dir, &out.path, &quantities)? {
                set.add(sink, case.output.rerun.particle_interval_s)?;
            }
        }
        Ok(set)
    }

    /// Adds a sink with its own worker thread; particle frames at most one per slot
    /// `[k, k + 1) * particle_interval_s` of simulated time. A lossy sink that dropped a slot's
    /// first frame sends the next one that gets through in that slot.
    pub fn add(&mut self, sink: Box<dyn Sink>, particle_interval_s: f64) -> Result<(), SinkError> {
        let name = sink.name();
        let delivery = sink.delivery();
        let (tx, rx) = sync_channel(CHANNEL_CAPACITY);
        let thread = std::thread::Builder::new()
            .name(format!("sink-{name}"))
            .spawn(move || worker(sink, rx))
            .map_err(|source| SinkError::Spawn { sink: name, source })?;
        self.channels.push(Channel {
            name,
            delivery,
            tx: Some(tx),
            thread: Some(thread),
            next_particles_s: f64::NEG_INFINITY,
            particle_interval_s,
            pending_events: Vec::new(),
            dropped: 0,
        });
        Ok(())
    }

    pub fn is_empty(&self) -> bool {
        self.channels.is_empty()
    }

    /// Whether any sink takes particle states at `time_s`: the solver copies them only then.
    pub fn wants_particles(&self, time_s: f64) -> bool {
        self.channels.iter().any(|c| c.particles_due(time_s))
    }

    /// Hands a frame to every sink. Never waits on a stream sink: a full channel drops the frame
    /// (counted); only a [`Delivery::Lossless`] sink may make it wait for its writer.
    pub fn offer(&mut self, frame: Frame) {
        self.offer_as(frame, false);
    }

    /// As [`SinkSet::offer`], but waits for room in every channel, stream sinks too: for a
    /// producer with no solver to keep going (`dpisim replay`), so nothing is lost in the channel.
    pub fn offer_waiting(&mut self, frame: Frame) {
        self.offer_as(frame, true);
    }

    fn offer_as(&mut self, frame: Frame, wait: bool) {
        if self.channels.is_empty() {
            return;
        }
        for channel in &mut self.channels {
            channel.offer(&frame, wait);
        }
        self.last = Some(frame);
    }

    /// Sends pending events, closes every channel, joins the workers; per-sink figures.
    pub fn finish(mut self) -> Vec<SinkStats> {
        let last = self.last.take();
        std::mem::take(&mut self.channels).into_iter().map(|c| c.finish(last.as_ref())).collect()
    }
}

impl Drop for SinkSet {
    /// A set dropped without `finish` (a panic unwinding) still closes and joins its workers.
    fn drop(&mut self) {
        let last = self.last.take();
        for channel in std::mem::take(&mut self.channels) {
            channel.finish(last.as_ref());
        }
    }
}

#[cfg(test)]
mod tests {
    //! The channel contract with an in-process sink that records what it gets (the zenoh sink
    //! itself is tested against a real Python peer in tests/stream.rs).
    use super::*;
    use std::sync::{Barrier, Mutex};

    struct Recorder {
        delivery: Delivery,
        got: Arc<Mutex<Vec<Frame>>>,
        /// Before its first write the worker meets the test at the first barrier, then waits at
        /// the second: the channel fills while it is held.
        gate: Option<(Arc<Barrier>, Arc<Barrier>)>,
    }

    impl Sink for Recorder {
        fn name(&self) -> &'static str {
            "recorder"
        }
        fn delivery(&self) -> Delivery {
            self.delivery
        }
        fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
            if let Some((entered, release)) = self.gate.take() {
                entered.wait();
                release.wait();
            }
            self.got.lock().unwrap().push(frame.clone());
            Ok(())
        }
        fn finish(&mut self) -> Result<(), SinkError> {
            Ok(())
        }
    }

    fn frame(step: u64) -> Frame {
        Frame::new(step as f64 * 1e-3, step, 0.0).with_scalar(Quantity::PressureDrop, step as f64)
    }

    /// Law: a stream sink's channel holds CHANNEL_CAPACITY frames; beyond that `offer` drops
    /// (and counts) instead of waiting, and an event on a dropped frame is delivered anyway.
    /// Fails if `offer` blocks (the test hangs), if drops are miscounted, or if events are lost.
    #[test]
    fn a_full_stream_channel_drops_and_counts_but_keeps_events() {
        let got = Arc::new(Mutex::new(Vec::new()));
        let (entered, release) = (Arc::new(Barrier::new(2)), Arc::new(Barrier::new(2)));
        let mut set = SinkSet::default();
        let gate = Some((entered.clone(), release.clone()));
        set.add(Box::new(Recorder { delivery: Delivery::DropWhenFull, got: got.clone(), gate }), 1.0).unwrap();
        set.offer(frame(0));
        entered.wait(); // the worker holds frame 0 and is parked
        let n = CHANNEL_CAPACITY as u64 + 50;
        for step in 1..n {
            let mut f = frame(step);
            if step == n - 10 {
                f.events.push(Event::DoseProtectorOpened { time_s: 0.5 });
            }
            set.offer(f);
        }
        release.wait();
        let stats = set.finish();
        let got = got.lock().unwrap();
        let s = &stats[0];
        assert_eq!(s.frames_sent, got.len() as u64);
        // Frame 0, a full channel, then the flush frame of `finish` carrying the pending event.
        assert_eq!(s.frames_sent, 1 + CHANNEL_CAPACITY as u64 + 1, "{s:?}");
        assert_eq!(s.frames_dropped, n - 1 - CHANNEL_CAPACITY as u64, "{s:?}");
        let events: Vec<_> = got.iter().flat_map(|f| f.events.clone()).collect();
        assert_eq!(events, vec![Event::DoseProtectorOpened { time_s: 0.5 }], "the dropped frame's event still arrives");
        let steps: Vec<u64> = got.iter().map(|f| f.step).collect();
        assert!(steps.windows(2).all(|w| w[0] <= w[1]), "frames arrive in order: {steps:?}");
    }

    #[test]
    fn a_lossless_sink_gets_every_frame() {
        let got = Arc::new(Mutex::new(Vec::new()));
        let mut set = SinkSet::default();
        set.add(Box::new(Recorder { delivery: Delivery::Lossless, got: got.clone(), gate: None }), 1.0).unwrap();
        let n = 10 * CHANNEL_CAPACITY as u64;
        for step in 0..n {
            set.offer(frame(step));
        }
        let stats = set.finish();
        assert_eq!((stats[0].frames_sent, stats[0].frames_dropped), (n, 0));
        let steps: Vec<u64> = got.lock().unwrap().iter().map(|f| f.step).collect();
        assert_eq!(steps, (0..n).collect::<Vec<_>>());
    }

    #[test]
    fn particle_frames_are_decimated_to_the_rate() {
        let got = Arc::new(Mutex::new(Vec::new()));
        let mut set = SinkSet::default();
        // 250 Hz of simulated time; frames every 1 ms: every 4th frame carries particles.
        set.add(Box::new(Recorder { delivery: Delivery::Lossless, got: got.clone(), gate: None }), 1.0 / 250.0).unwrap();
        let states = Arc::new(ParticleStates { id: vec![0], position: vec![Vec3::zeros()], velocity: vec![Vec3::zeros()], diameter_m: vec![3e-4] });
        for step in 0..=20u64 {
            let mut f = frame(step);
            if set.wants_particles(f.time_s) {
                f.particles = Some(states.clone());
            }
            set.offer(f);
        }
        set.finish();
        let with: Vec<u64> = got.lock().unwrap().iter().filter(|f| f.particles.is_some()).map(|f| f.step).collect();
        assert_eq!(with, vec![0, 4, 8, 12, 16, 20]);
    }
}
