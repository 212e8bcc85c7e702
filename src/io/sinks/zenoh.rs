//! The zenoh sink (zenoh 1.x, peer mode, no router needed; DESIGN.md §7).
//!
//! Session: mode `peer`; `listen/endpoints` and `connect/endpoints` from `[stream.zenoh]`
//! (default: listen on `tcp/127.0.0.1:0`, connect to nothing); multicast scouting from
//! `stream.zenoh.multicast_scouting` (default off); gossip scouting off, so the session only ever
//! talks to the endpoints the case names. With connect endpoints, `zenoh::open` waits at most
//! zenoh's `scouting/delay` (500 ms) for the peers' declarations, then goes on; a missing peer is
//! retried in the background and never stalls the run.
//!
//! Keys under `dpisim/<run>/` (`<run>` = `stream.run_name`, else `case.name`); payloads are CDR,
//! little endian ([`super::cdr`]), SI units:
//!
//! | key | payload | when |
//! | --- | --- | --- |
//! | `pressure_drop` | `std_msgs/Float64`, Pa | every frame (output interval) |
//! | `flow_rate` | `std_msgs/Float64`, m^3/s | every frame |
//! | `inhaled_volume` | `std_msgs/Float64`, m^3 | every frame |
//! | `state/particles` | `sensor_msgs/PointCloud2` (x y z vx vy vz diameter speed id) | frames with particles, at most `stream.particle_rate_hz` |
//! | `events` | `std_msgs/String` holding one JSON object `{"event": ..., "time_s": ...}` | when something happens |
//! | `status` | `sim_time_s f64, step u64, wall_time_s f64, real_time_factor f64` (+ `input_lag_s f64, input_wall_lag_s f64` with a live input) | every frame |
//!
//! Every sample carries a 16-byte attachment: the frame's `step` (u64 LE) then its simulated time
//! `time_s` (f64 LE), so a subscriber can line samples up with series.csv.
//!
//! QoS: events are sent with congestion control `Block` (they must arrive; this blocks the sink's
//! worker thread, never the solver); everything else with `Drop` (a slow link loses samples, the
//! worker goes on). The kernel send buffer of each TCP link is `stream.zenoh.send_buffer_bytes`
//! (so a slow subscriber is dropped to, not queued for, by megabytes), and a session with peers
//! stays open `stream.zenoh.close_linger_s` before it closes ([`close_session`]): zenoh closes a
//! link without reading it first, so a peer's keep-alive arriving then draws a TCP reset that
//! discards all that peer had not read yet (measured: the tail of the stream and `run_finished`,
//! in 2 of 4 runs of a slow Python subscriber at load 8, `TcpExtTCPAbortOnData` counting one
//! reset per loss).

use zenoh::Wait;
use zenoh::pubsub::Publisher;
use zenoh::qos::CongestionControl;

use super::{Delivery, Frame, Quantity, Sink, SinkError, cdr};
use crate::case::ZenohConfig;

/// Bytes of the attachment on every sample: step (u64 LE), time_s (f64 LE).
pub const ATTACHMENT_LEN: usize = 16;

pub fn attachment(step: u64, time_s: f64) -> [u8; ATTACHMENT_LEN] {
    let mut a = [0u8; ATTACHMENT_LEN];
    a[..8].copy_from_slice(&step.to_le_bytes());
    a[8..].copy_from_slice(&time_s.to_le_bytes());
    a
}

pub struct ZenohSink {
    /// Held for the publishers' lifetime; closed in `finish` when the sink opened it.
    session: zenoh::Session,
    /// Some(`stream.zenoh.close_linger_s`) when the sink opened the session (and so closes it);
    /// None on a session the run shares.
    close_linger_s: Option<f64>,
    prefix: String,
    scalars: Vec<(Quantity, Publisher<'static>)>,
    particles: Publisher<'static>,
    events: Publisher<'static>,
    status: Publisher<'static>,
    /// The same topics on the rmw_zenoh key layout (`stream.rmw_zenoh`).
    rmw: Option<super::rmw_zenoh::RmwZenoh>,
}

fn zerr(what: impl Into<String>) -> impl FnOnce(zenoh::Error) -> SinkError {
    let what = what.into();
    move |e| SinkError::Zenoh { what, why: e.to_string() }
}

/// The zenoh session configuration of `[stream.zenoh]`.
pub fn session_config(cfg: &ZenohConfig) -> Result<zenoh::Config, SinkError> {
    // JSON text of a value: serialising a &str, a bool or a Vec<String> cannot fail.
    fn json<T: serde::Serialize>(value: &T) -> String {
        serde_json::to_string(value).unwrap_or_default()
    }
    let mut config = zenoh::Config::default();
    let settings = [
        ("mode", json(&"peer")),
        ("listen/endpoints", json(&cfg.listen)),
        ("connect/endpoints", json(&cfg.connect)),
        ("scouting/multicast/enabled", json(&cfg.multicast_scouting)),
        ("scouting/gossip/enabled", json(&false)),
    ];
    let send_buffer = (cfg.send_buffer_bytes > 0).then(|| ("transport/link/tcp/so_sndbuf", json(&cfg.send_buffer_bytes)));
    for (key, value) in settings.into_iter().chain(send_buffer) {
        config.insert_json5(key, &value).map_err(zerr(format!("config {key} = {value}")))?;
    }
    Ok(config)
}

/// Closes `session`, first waiting `linger_s` if it has peers (`stream.zenoh.close_linger_s`:
/// a subscriber still reading the tail of the stream gets it before the links close).
pub fn close_session(session: &zenoh::Session, linger_s: f64) -> Result<(), zenoh::Error> {
    if linger_s > 0.0 && session.info().peers_zid().wait().next().is_some() {
        std::thread::sleep(std::time::Duration::from_secs_f64(linger_s));
    }
    session.close().wait()
}

pub fn check_run_name(run_name: &str) -> Result<(), SinkError> {
    let bad = |why: &str| Err(SinkError::BadRunName { run_name: run_name.into(), why: why.into() });
    if run_name.is_empty() {
        return bad("it is empty");
    }
    if let Some(c) = run_name.chars().find(|c| matches!(c, '*' | '$' | '#' | '?') || c.is_whitespace()) {
        return bad(&format!("it contains '{c}'"));
    }
    if run_name.split('/').any(str::is_empty) {
        return bad("it has an empty '/' segment");
    }
    Ok(())
}

impl ZenohSink {
    /// Opens a peer session from `[stream.zenoh]` and declares the publishers under
    /// `dpisim/<run_name>/`.
    pub fn open(cfg: &ZenohConfig, run_name: &str) -> Result<Self, SinkError> {
        check_run_name(run_name)?;
        let session = zenoh::open(session_config(cfg)?).wait().map_err(zerr("opening the peer session"))?;
        Ok(Self { close_linger_s: Some(cfg.close_linger_s), ..Self::on_session(session, run_name)? })
    }

    /// Declares the publishers on a session the run shares (`io::live::RunLink`); `finish`
    /// leaves it open.
    pub fn on_session(session: zenoh::Session, run_name: &str) -> Result<Self, SinkError> {
        check_run_name(run_name)?;
        let prefix = format!("dpisim/{run_name}");
        let declare = |topic: &str, congestion: CongestionControl| {
            let key = format!("{prefix}/{topic}");
            session.declare_publisher(key.clone()).congestion_control(congestion).wait().map_err(zerr(format!("declaring {key}")))
        };
        let mut scalars = Vec::with_capacity(Quantity::ALL.len());
        for q in Quantity::ALL {
            scalars.push((q, declare(q.topic(), CongestionControl::Drop)?));
        }
        let particles = declare("state/particles", CongestionControl::Drop)?;
        let events = declare("events", CongestionControl::Block)?;
        let status = declare("status", CongestionControl::Drop)?;
        Ok(Self { session, close_linger_s: None, prefix, scalars, particles, events, status, rmw: None })
    }

    /// Keeps the publishers of `quantities` only (the scalars the run reports,
    /// [`Quantity::reported`]); the others are undeclared.
    pub fn only(mut self, quantities: &[Quantity]) -> Self {
        self.scalars.retain(|(q, _)| quantities.contains(q));
        self
    }

    /// Also publishes on the rmw_zenoh key layout of ROS domain `domain_id`
    /// ([`super::rmw_zenoh`]), the same scalars as this sink.
    pub fn with_rmw_zenoh(mut self, domain_id: u16) -> Result<Self, SinkError> {
        let quantities: Vec<Quantity> = self.scalars.iter().map(|(q, _)| *q).collect();
        self.rmw = Some(super::rmw_zenoh::RmwZenoh::declare(&self.session, domain_id, &quantities)?);
        Ok(self)
    }

    /// `dpisim/<run>`.
    pub fn prefix(&self) -> &str {
        &self.prefix
    }
}

impl Sink for ZenohSink {
    fn name(&self) -> &'static str {
        "zenoh"
    }

    fn delivery(&self) -> Delivery {
        Delivery::DropWhenFull
    }

    fn write(&mut self, frame: &Frame) -> Result<(), SinkError> {
        let att = attachment(frame.step, frame.time_s);
        let put = |publisher: &Publisher<'static>, payload: Vec<u8>| {
            publisher.put(payload).attachment(att.to_vec()).wait().map_err(zerr(format!("put on {}", publisher.key_expr())))
        };
        for scalar in &frame.scalars {
            if let Some((_, publisher)) = self.scalars.iter().find(|(q, _)| *q == scalar.quantity) {
                put(publisher, cdr::float64(scalar.value))?;
            }
        }
        if let Some(particles) = &frame.particles {
            put(&self.particles, cdr::point_cloud2(particles, frame.time_s))?;
        }
        let status = match frame.input {
            None => cdr::status(frame.time_s, frame.step, frame.wall_time_s, frame.real_time_factor()),
            Some(lag) => cdr::status_with_input(frame.time_s, frame.step, frame.wall_time_s, frame.real_time_factor(), lag),
        };
        put(&self.status, status)?;
        for event in &frame.events {
            put(&self.events, cdr::string(&event.to_json()))?;
        }
        if let Some(rmw) = &mut self.rmw {
            rmw.write(frame)?;
        }
        Ok(())
    }

    fn finish(&mut self) -> Result<(), SinkError> {
        let Some(linger_s) = self.close_linger_s else { return Ok(()) };
        close_session(&self.session, linger_s).map_err(zerr("closing the session"))
    }
}
