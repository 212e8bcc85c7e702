//! Live inhalation input and run control (DESIGN.md §7): a spirometer or test bench streams the
//! profile while the run goes; a monitoring tool pauses, resumes, stops or queries the run.
//!
//! ## The live input
//!
//! A *source* (a transport: zenoh here, [`zenoh::subscribe`]; a ROS 2 topic later) delivers raw
//! samples into a `std::sync::mpsc` channel as `Result<LiveSample, String>` (`Err` = a sample that
//! could not be decoded, with a description). The core, [`LiveInput`], is transport-neutral: it
//! drains the channel, validates each sample and appends the accepted ones to the drive's
//! [`LiveTrace`], which answers value(t) by linear interpolation in simulated time.
//!
//! A sample is `time_s` (s of simulated time, the inhalation's clock: t = 0 is the run's t = 0)
//! and `value`: flow rate in L/min (`quantity = "flow_rate"`) or pressure drop in Pa
//! (`quantity = "pressure_drop"`). On zenoh its payload is CDR like every other dpisim payload:
//! `00 01 00 00`, then `f64 time_s`, `f64 value`, little endian (20 bytes;
//! [`zenoh::encode_sample`]).
//!
//! Rejected (counted per reason, reported as an `input_rejected` event, the run goes on):
//! a malformed payload (wrong size or header), a non-finite time or value, a negative time, a
//! negative value, a time not after the last accepted sample, and any sample after the source
//! timed out. Accepted samples are never altered.
//!
//! Pacing (`drive.profile.pacing`): `live` — before computing time t the run waits until a
//! sample stamped >= t has arrived, so it never runs ahead of its input; `buffered` — the run
//! never waits and holds the last value past the samples it has. In both, a source silent (no
//! accepted sample) for `timeout_s` wall seconds, or whose channel closed, times out once
//! (`input_timed_out` event) and the case's `on_timeout` applies: `stop` (the run ends cleanly at
//! the last time computed), `hold` (the last value to the end), `ramp_to_zero` (linear to zero
//! over `ramp_s` of simulated time from the last sample, or from the last computed time if the
//! run was already past it).
//!
//! Lag (published in `status` and summed up in summary.json): `input_lag_s` = time of the newest
//! accepted sample minus the simulated time just computed (input seconds the run is behind; >= 0
//! in live pacing); `input_wall_lag_s` = wall seconds from the arrival of the sample that covered
//! the computed time to the moment it was computed (how late the run shows what the bench did).

pub mod control;
#[cfg(feature = "zenoh")]
pub mod feed;
pub mod link;
#[cfg(feature = "zenoh")]
pub mod zenoh;

use std::collections::VecDeque;
use std::sync::mpsc::{Receiver, RecvTimeoutError, TryRecvError};
use std::time::{Duration, Instant};

pub use control::{Control, Flow, RunState, StatusSnapshot};
pub use link::{LiveError, RunLink};

use crate::io::sinks::Event;
use crate::profile::{LiveConfig, LivePacing, LiveTimeout, LiveTrace, Quantity};

/// One time-stamped sample as a source delivers it: `time_s` in s of simulated time, `value` in
/// L/min (flow rate) or Pa (pressure drop).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveSample {
    pub time_s: f64,
    pub value: f64,
}

impl From<(f64, f64)> for LiveSample {
    fn from((time_s, value): (f64, f64)) -> Self {
        Self { time_s, value }
    }
}

/// Why a sample was rejected.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RejectReason {
    /// The source could not decode it (wrong size, header or type).
    Malformed,
    NonFiniteTime,
    NonFiniteValue,
    NegativeTime,
    NegativeValue,
    /// Its time is not after the last accepted sample's.
    TimeNotIncreasing,
    /// It arrived after the source had timed out.
    AfterTimeout,
}

impl RejectReason {
    pub const ALL: [RejectReason; 7] = [
        RejectReason::Malformed,
        RejectReason::NonFiniteTime,
        RejectReason::NonFiniteValue,
        RejectReason::NegativeTime,
        RejectReason::NegativeValue,
        RejectReason::TimeNotIncreasing,
        RejectReason::AfterTimeout,
    ];

    pub fn name(self) -> &'static str {
        match self {
            RejectReason::Malformed => "malformed",
            RejectReason::NonFiniteTime => "non_finite_time",
            RejectReason::NonFiniteValue => "non_finite_value",
            RejectReason::NegativeTime => "negative_time",
            RejectReason::NegativeValue => "negative_value",
            RejectReason::TimeNotIncreasing => "time_not_increasing",
            RejectReason::AfterTimeout => "after_timeout",
        }
    }
}

/// What the core needs of `[drive.profile]` with `kind = "live"`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LiveParams {
    pub quantity: Quantity,
    pub pacing: LivePacing,
    pub timeout: Duration,
    pub on_timeout: LiveTimeout,
    pub ramp_s: f64,
}

impl LiveParams {
    pub fn from_config(c: &LiveConfig) -> Self {
        Self {
            quantity: c.quantity,
            pacing: c.pacing,
            timeout: Duration::from_secs_f64(c.timeout_s.clamp(1e-3, 1e6)),
            on_timeout: c.on_timeout,
            ramp_s: c.ramp_s,
        }
    }
}

/// Counts and extremes of a live input, for summary.json.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LiveStats {
    pub received: u64,
    pub accepted: u64,
    /// Time of the first accepted sample, s (a late subscriber's first).
    pub first_sample_s: Option<f64>,
    /// Per [`RejectReason::ALL`], in that order.
    pub rejected: [u64; 7],
    /// The first rejection, described (sample, reason; the source's message for a malformed one).
    pub first_rejection: Option<String>,
    /// Wall time the run spent waiting for samples, s.
    pub wait_wall_time_s: f64,
    pub max_lag_s: f64,
    pub max_wall_lag_s: f64,
    /// Simulated time at which the source timed out, s.
    pub timed_out_at_s: Option<f64>,
    /// The channel closed (the source ended).
    pub source_closed: bool,
}

impl LiveStats {
    pub fn rejected_total(&self) -> u64 {
        self.rejected.iter().sum()
    }
}

/// Lag of the run behind its input at the last computed time (module doc).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Lag {
    pub lag_s: f64,
    pub wall_lag_s: f64,
}

/// What [`LiveInput::cover`] found.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Coverage {
    /// The drive can be evaluated at t.
    Ready,
    /// The source timed out with `on_timeout = "stop"`: do not compute t.
    Stop,
    /// `interrupted` said so while waiting (a control stop): do not compute t.
    Interrupted,
}

/// Rejections published as events, at most; later ones are only counted.
pub const MAX_REJECTION_EVENTS: u64 = 1000;

/// The transport-neutral core of a live input (module doc).
pub struct LiveInput {
    rx: Receiver<Result<LiveSample, String>>,
    params: LiveParams,
    /// Accepted samples not yet behind the computed time, with their arrival.
    arrivals: VecDeque<(f64, Instant)>,
    /// Start of the current silence: the last accepted sample's arrival (or the start).
    silent_since: Instant,
    /// The last time computed (the last t `cover` said Ready to), s.
    computed_s: f64,
    timed_out: bool,
    closed: bool,
    lag: Lag,
    stats: LiveStats,
    events: Vec<Event>,
}

impl LiveInput {
    pub fn new(rx: Receiver<Result<LiveSample, String>>, params: LiveParams) -> Self {
        Self {
            rx,
            params,
            arrivals: VecDeque::new(),
            silent_since: Instant::now(),
            computed_s: 0.0,
            timed_out: false,
            closed: false,
            lag: Lag::default(),
            stats: LiveStats::default(),
            events: Vec::new(),
        }
    }

    pub fn params(&self) -> &LiveParams {
        &self.params
    }

    pub fn stats(&self) -> &LiveStats {
        &self.stats
    }

    pub fn lag(&self) -> Lag {
        self.lag
    }

    /// Events since the last call (rejections, the timeout).
    pub fn take_events(&mut self) -> Vec<Event> {
        std::mem::take(&mut self.events)
    }

    /// Makes the drive ready at simulated time `t_s` (module doc): drains what has arrived into
    /// `trace`; in live pacing waits for a sample stamped >= `t_s`; detects a silent source and
    /// applies the timeout policy. `interrupted` is polled while waiting (every 20 ms).
    pub fn cover(&mut self, t_s: f64, trace: &mut LiveTrace, interrupted: &dyn Fn() -> bool) -> Coverage {
        let started = Instant::now();
        let outcome = loop {
            self.drain(t_s, trace);
            if self.timed_out {
                break if self.params.on_timeout == LiveTimeout::Stop { Coverage::Stop } else { Coverage::Ready };
            }
            let covered = trace.end_s().is_some_and(|end| end >= t_s);
            if covered || self.params.pacing == LivePacing::Buffered && !self.silent_too_long() {
                break Coverage::Ready;
            }
            if interrupted() {
                break Coverage::Interrupted;
            }
            if self.silent_too_long() || self.closed {
                self.time_out(t_s, trace);
                continue;
            }
            let left = self.params.timeout.saturating_sub(self.silent_since.elapsed());
            match self.rx.recv_timeout(left.min(Duration::from_millis(20))) {
                Ok(message) => self.accept(message, t_s, trace),
                Err(RecvTimeoutError::Timeout) => {}
                Err(RecvTimeoutError::Disconnected) => self.close(),
            }
        };
        self.stats.wait_wall_time_s += started.elapsed().as_secs_f64();
        if outcome == Coverage::Ready {
            self.computed_s = t_s;
            self.update_lag(t_s, trace);
        }
        outcome
    }

    fn silent_too_long(&self) -> bool {
        self.silent_since.elapsed() >= self.params.timeout
    }

    fn close(&mut self) {
        self.closed = true;
        self.stats.source_closed = true;
    }

    /// Takes every message that has arrived, without waiting.
    fn drain(&mut self, t_s: f64, trace: &mut LiveTrace) {
        loop {
            match self.rx.try_recv() {
                Ok(message) => self.accept(message, t_s, trace),
                Err(TryRecvError::Empty) => return,
                Err(TryRecvError::Disconnected) => return self.close(),
            }
        }
    }

    /// Validates one message; an accepted sample goes into `trace`. `t_s`: the simulated time
    /// being covered (stamps the events).
    fn accept(&mut self, message: Result<LiveSample, String>, t_s: f64, trace: &mut LiveTrace) {
        self.stats.received += 1;
        let (sample, reason) = match message {
            Err(why) => {
                let nan = LiveSample { time_s: f64::NAN, value: f64::NAN };
                self.reject(nan, RejectReason::Malformed, t_s, Some(&why));
                return;
            }
            Ok(sample) => (sample, self.check(sample, trace)),
        };
        if let Some(reason) = reason {
            return self.reject(sample, reason, t_s, None);
        }
        let value_si = match self.params.quantity {
            Quantity::FlowRate => crate::profile::lpm_to_m3_s(sample.value),
            Quantity::PressureDrop => sample.value,
        };
        if trace.push(sample.time_s, value_si) {
            let now = Instant::now();
            self.stats.accepted += 1;
            self.stats.first_sample_s.get_or_insert(sample.time_s);
            self.silent_since = now;
            self.arrivals.push_back((sample.time_s, now));
        } else {
            // `check` mirrors what the trace accepts; this is only reached if they disagree.
            self.reject(sample, RejectReason::TimeNotIncreasing, t_s, None);
        }
    }

    fn check(&self, s: LiveSample, trace: &LiveTrace) -> Option<RejectReason> {
        if self.timed_out {
            return Some(RejectReason::AfterTimeout);
        }
        if !s.time_s.is_finite() {
            return Some(RejectReason::NonFiniteTime);
        }
        if !s.value.is_finite() {
            return Some(RejectReason::NonFiniteValue);
        }
        if s.time_s < 0.0 {
            return Some(RejectReason::NegativeTime);
        }
        if s.value < 0.0 {
            return Some(RejectReason::NegativeValue);
        }
        if trace.end_s().is_some_and(|end| s.time_s <= end) {
            return Some(RejectReason::TimeNotIncreasing);
        }
        None
    }

    fn reject(&mut self, sample: LiveSample, reason: RejectReason, t_s: f64, why: Option<&str>) {
        let i = RejectReason::ALL.iter().position(|r| *r == reason).unwrap_or(0);
        self.stats.rejected[i] += 1;
        if self.stats.first_rejection.is_none() {
            let detail = why.map(|w| format!(": {w}")).unwrap_or_default();
            self.stats.first_rejection = Some(format!(
                "sample (time_s {}, value {}) rejected at t = {t_s} s: {}{detail}",
                sample.time_s,
                sample.value,
                reason.name()
            ));
        }
        if self.stats.rejected_total() <= MAX_REJECTION_EVENTS {
            self.events.push(Event::InputRejected {
                time_s: t_s,
                reason: reason.name(),
                sample_time_s: sample.time_s,
                value: sample.value,
            });
        }
    }

    /// The source is lost: once, an event, and the policy's effect on the trace.
    fn time_out(&mut self, t_s: f64, trace: &mut LiveTrace) {
        self.timed_out = true;
        self.stats.timed_out_at_s = Some(t_s);
        let policy = policy_name(self.params.on_timeout);
        self.events.push(Event::InputTimedOut { time_s: t_s, last_sample_s: trace.end_s().unwrap_or(f64::NAN), policy });
        if self.params.on_timeout == LiveTimeout::RampToZero {
            if let Some((t_last, v_last)) = trace.last() {
                // Start where the run stands if it already went past the last sample (buffered).
                let start = t_last.max(self.computed_s);
                if start > t_last {
                    trace.push(start, v_last);
                }
                trace.push(start + self.params.ramp_s, 0.0);
            }
        }
    }

    fn update_lag(&mut self, t_s: f64, trace: &LiveTrace) {
        while self.arrivals.front().is_some_and(|(time, _)| *time < t_s) {
            self.arrivals.pop_front();
        }
        let lag_s = trace.end_s().map_or(0.0, |end| end - t_s);
        let wall_lag_s = self.arrivals.front().map_or(0.0, |(_, arrived)| arrived.elapsed().as_secs_f64());
        self.lag = Lag { lag_s, wall_lag_s };
        self.stats.max_lag_s = self.stats.max_lag_s.max(lag_s);
        self.stats.max_wall_lag_s = self.stats.max_wall_lag_s.max(wall_lag_s);
    }

    /// The summary.json keys of the input.
    pub fn summarise(&self, s: &mut crate::io::Summary) {
        let st = &self.stats;
        s.set("input_samples_received", st.received);
        s.set("input_samples_accepted", st.accepted);
        s.set("input_samples_rejected", st.rejected_total());
        s.set("input_first_sample_time_s", st.first_sample_s.map_or(serde_json::Value::Null, Into::into));
        for (reason, n) in RejectReason::ALL.iter().zip(st.rejected) {
            s.set(&format!("input_rejected_{}", reason.name()), n);
        }
        s.set("input_first_rejection", st.first_rejection.clone().map_or(serde_json::Value::Null, Into::into));
        s.set("input_wait_wall_time_s", st.wait_wall_time_s);
        s.set("input_max_lag_s", st.max_lag_s);
        s.set("input_max_wall_lag_s", st.max_wall_lag_s);
        s.set("input_timed_out_at_s", st.timed_out_at_s.map_or(serde_json::Value::Null, Into::into));
        s.set("input_timeout_policy", policy_name(self.params.on_timeout));
        s.set("input_source_closed", st.source_closed);
    }
}

/// The case-file name of a timeout policy.
fn policy_name(p: LiveTimeout) -> &'static str {
    match p {
        LiveTimeout::Stop => "stop",
        LiveTimeout::Hold => "hold",
        LiveTimeout::RampToZero => "ramp_to_zero",
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::sync::mpsc::channel;

    fn params(pacing: LivePacing, on_timeout: LiveTimeout) -> LiveParams {
        LiveParams { quantity: Quantity::PressureDrop, pacing, timeout: Duration::from_millis(100), on_timeout, ramp_s: 0.1 }
    }

    #[test]
    fn bad_samples_are_rejected_counted_and_reported() {
        let (tx, rx) = channel();
        let mut input = LiveInput::new(rx, params(LivePacing::Live, LiveTimeout::Stop));
        let mut trace = LiveTrace::new(Quantity::PressureDrop);
        for m in [
            Ok((0.0, 10.0).into()),
            Ok((0.2, 30.0).into()),
            Ok((0.1, f64::NAN).into()),
            Ok((0.05, 5.0).into()),
            Ok((0.3, -1.0).into()),
            Err("payload of 12 bytes, expected 20".to_string()),
        ] {
            tx.send(m).unwrap();
        }
        assert_eq!(input.cover(0.15, &mut trace, &|| false), Coverage::Ready);
        assert_eq!(input.stats().accepted, 2);
        assert_eq!(input.stats().rejected, [1, 0, 1, 0, 1, 1, 0]);
        assert_eq!(input.take_events().len(), 4);
        // Between (0, 10) and (0.2, 30): 25 at 0.15; the rejected samples left no trace.
        assert!((trace.value_at(0.15) - 25.0).abs() < 1e-12);
        assert!((input.lag().lag_s - 0.05).abs() < 1e-12);
    }

    #[test]
    fn silent_source_ramps_to_zero_from_the_last_sample() {
        let (tx, rx) = channel();
        let mut input = LiveInput::new(rx, params(LivePacing::Live, LiveTimeout::RampToZero));
        let mut trace = LiveTrace::new(Quantity::PressureDrop);
        tx.send(Ok((0.0, 0.0).into())).unwrap();
        tx.send(Ok((0.5, 100.0).into())).unwrap();
        assert_eq!(input.cover(0.5, &mut trace, &|| false), Coverage::Ready);
        let waited = Instant::now();
        assert_eq!(input.cover(0.55, &mut trace, &|| false), Coverage::Ready);
        assert!(waited.elapsed() >= Duration::from_millis(100), "waited for the timeout");
        assert!((trace.value_at(0.55) - 50.0).abs() < 1e-9, "half way down the 0.1 s ramp");
        assert_eq!(trace.value_at(0.7), 0.0);
        drop(tx);
        timeout_is_reported_once(&mut input, &mut trace);
    }

    fn timeout_is_reported_once(input: &mut LiveInput, trace: &mut LiveTrace) {
        let events = input.take_events();
        assert!(matches!(events[..], [Event::InputTimedOut { policy: "ramp_to_zero", .. }]), "{events:?}");
        assert_eq!(input.cover(0.8, trace, &|| false), Coverage::Ready);
    }

    #[test]
    fn closed_source_with_stop_policy_stops() {
        let (tx, rx) = channel::<Result<LiveSample, String>>();
        let mut input = LiveInput::new(rx, params(LivePacing::Live, LiveTimeout::Stop));
        let mut trace = LiveTrace::new(Quantity::PressureDrop);
        drop(tx);
        assert_eq!(input.cover(0.0, &mut trace, &|| false), Coverage::Stop);
        assert!(input.stats().source_closed);
    }

    #[test]
    fn buffered_pacing_never_waits_and_holds() {
        let (tx, rx) = channel();
        let mut input = LiveInput::new(rx, params(LivePacing::Buffered, LiveTimeout::Hold));
        let mut trace = LiveTrace::new(Quantity::PressureDrop);
        tx.send(Ok((0.0, 7.0).into())).unwrap();
        let started = Instant::now();
        assert_eq!(input.cover(1.0, &mut trace, &|| false), Coverage::Ready);
        assert!(started.elapsed() < Duration::from_millis(50));
        assert_eq!(trace.value_at(1.0), 7.0);
        assert!((input.lag().lag_s + 1.0).abs() < 1e-12, "the run is 1 s ahead of its input");
    }
}
