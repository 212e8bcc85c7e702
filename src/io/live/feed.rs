//! `dpisim feed`: publishes a profile as live samples in real time (or `speed` times faster), as
//! a test bench would: sample k at t_k = k / rate_hz of the profile's time, sent when
//! t_k / speed wall seconds have passed since the first, the last one at the duration exactly.
//! The values come from the drive ([`crate::profile::Drive`]): flow rate in L/min or pressure
//! drop in Pa (the quantity the profile does not give through the lumped device model), in the
//! payload of [`super::zenoh::encode_sample`]. Samples are sent reliably with congestion control
//! `Block`: a slow subscriber delays the feed, it does not lose samples.

use std::time::{Duration, Instant};

use zenoh::Wait;
use zenoh::qos::CongestionControl;

use super::{LiveError, LiveSample};
use crate::case::ZenohConfig;
use crate::profile::{Drive, Quantity};

#[derive(Debug, Clone)]
pub struct FeedOptions {
    pub key: String,
    pub quantity: Quantity,
    /// Profile seconds per wall second (1 = real time).
    pub speed: f64,
    pub rate_hz: f64,
    pub duration_s: f64,
    /// Session endpoints (peer mode, scouting off).
    pub session: ZenohConfig,
    /// How long to wait for a subscriber before the first sample.
    pub wait_for_subscriber: Duration,
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeedReport {
    pub samples: u64,
    pub wall_time_s: f64,
    /// Whether a subscriber was there when the first sample went out.
    pub subscriber_matched: bool,
}

/// The samples of a feed: (t_k, value at t_k).
pub fn samples(drive: &Drive, quantity: Quantity, rate_hz: f64, duration_s: f64) -> Vec<LiveSample> {
    let n = (duration_s * rate_hz).ceil().max(1.0) as u64;
    (0..=n)
        .map(|k| {
            let t = (k as f64 / rate_hz).min(duration_s);
            let value = match quantity {
                Quantity::FlowRate => drive.flow_rate_lpm(t),
                Quantity::PressureDrop => drive.pressure_drop_pa(t),
            };
            LiveSample { time_s: t, value }
        })
        .collect()
}

pub fn feed(drive: &Drive, opts: &FeedOptions) -> Result<FeedReport, LiveError> {
    let zerr = |what: String| move |e: zenoh::Error| LiveError::Zenoh { what, why: e.to_string() };
    let config = crate::io::sinks::zenoh::session_config(&opts.session)?;
    let session = zenoh::open(config).wait().map_err(zerr("opening the peer session".into()))?;
    let publisher = session
        .declare_publisher(opts.key.clone())
        .congestion_control(CongestionControl::Block)
        .wait()
        .map_err(zerr(format!("declaring {}", opts.key)))?;
    let waiting = Instant::now();
    let mut matched = false;
    while !matched && waiting.elapsed() < opts.wait_for_subscriber {
        matched = publisher.matching_status().wait().map(|m| m.matching()).unwrap_or(false);
        if !matched {
            std::thread::sleep(Duration::from_millis(10));
        }
    }
    let (n, wall_time_s) = paced(drive, opts, |s| {
        publisher.put(super::zenoh::encode_sample(s)).wait().map_err(zerr(format!("put on {}", opts.key)))
    })?;
    drop(publisher);
    crate::io::sinks::zenoh::close_session(&session, opts.session.close_linger_s).map_err(zerr("closing the session".into()))?;
    Ok(FeedReport { samples: n, wall_time_s, subscriber_matched: matched })
}

/// The feed over ROS 2 (DDS): `std_msgs/Float64MultiArray` `[time_s, value]` on `topic`
/// (`opts.key`), participant as `cfg` (domain, loopback only); `opts.session` is not used.
#[cfg(feature = "ros2")]
pub fn feed_ros2(drive: &Drive, opts: &FeedOptions, cfg: &crate::case::Ros2Config) -> Result<FeedReport, LiveError> {
    let publisher = crate::io::sinks::ros2::InputPublisher::open(cfg, &opts.key)?;
    let matched = publisher.wait_for_subscriber(opts.wait_for_subscriber);
    let (n, wall_time_s) = paced(drive, opts, |s| Ok(publisher.publish(s.time_s, s.value)?))?;
    publisher.finish();
    Ok(FeedReport { samples: n, wall_time_s, subscriber_matched: matched })
}

/// Sends the samples of the feed through `put`, sample k once t_k / speed wall seconds have
/// passed since the first; (samples sent, wall seconds).
fn paced(drive: &Drive, opts: &FeedOptions, mut put: impl FnMut(LiveSample) -> Result<(), LiveError>) -> Result<(u64, f64), LiveError> {
    let samples = samples(drive, opts.quantity, opts.rate_hz, opts.duration_s);
    let started = Instant::now();
    for s in &samples {
        let due = Duration::from_secs_f64(s.time_s / opts.speed);
        if let Some(wait) = due.checked_sub(started.elapsed()) {
            std::thread::sleep(wait);
        }
        put(*s)?;
    }
    Ok((samples.len() as u64, started.elapsed().as_secs_f64()))
}
