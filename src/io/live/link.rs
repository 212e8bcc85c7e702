//! The run's link to the network: one zenoh session per run, shared by the zenoh sink, the live
//! input's subscriber and the control queryable, so that one listen endpoint serves all three.
//!
//! The session is opened from `[stream.zenoh]` (endpoints, scouting; see `io::sinks::zenoh`)
//! when the run streams on zenoh or takes its drive from a zenoh source; otherwise there is none
//! and nothing touches the network.

use super::{Control, LiveInput, LiveParams};
use crate::case::Case;
use crate::profile::{LiveSource, ProfileConfig};

#[derive(Debug, thiserror::Error)]
pub enum LiveError {
    #[error("drive.profile.source = \"{name}\": not in this build ({why})")]
    Unavailable { name: &'static str, why: &'static str },
    #[error("zenoh: {what}: {why}")]
    Zenoh { what: String, why: String },
    #[error(transparent)]
    Sink(#[from] crate::io::sinks::SinkError),
}

/// `stream.run_name`, else `case.name`: the `<run>` of `dpisim/<run>/...`.
pub fn run_name(case: &Case) -> &str {
    if case.stream.run_name.is_empty() { &case.case.name } else { &case.stream.run_name }
}

/// The key a live profile reads: `drive.profile.key`, else `dpisim/<run>/input/<quantity>`.
pub fn input_key(case: &Case) -> Option<String> {
    let ProfileConfig::Live(c) = &case.drive.profile else { return None };
    let topic = match c.quantity {
        crate::profile::Quantity::FlowRate => "flow_rate",
        crate::profile::Quantity::PressureDrop => "pressure_drop",
    };
    Some(c.key.clone().unwrap_or_else(|| format!("dpisim/{}/input/{topic}", run_name(case))))
}

/// The ROS 2 topic of a `source = "ros2"` live profile: `/` + `drive.profile.key` when given,
/// else `/dpisim/input/flow_rate` or `/dpisim/input/pressure_drop` (messages
/// `std_msgs/Float64MultiArray`, `data = [time_s, value]`).
pub fn input_topic(case: &Case) -> String {
    let ProfileConfig::Live(c) = &case.drive.profile else { return String::new() };
    let topic = match c.quantity {
        crate::profile::Quantity::FlowRate => "flow_rate",
        crate::profile::Quantity::PressureDrop => "pressure_drop",
    };
    match &c.key {
        Some(key) => format!("/{key}"),
        None => format!("/dpisim/input/{topic}"),
    }
}

/// The run's zenoh session, if it needs one.
pub struct RunLink {
    run_name: String,
    #[cfg(feature = "zenoh")]
    session: Option<::zenoh::Session>,
    /// `stream.zenoh.close_linger_s`, for `close`.
    #[cfg(feature = "zenoh")]
    close_linger_s: f64,
    /// The DDS subscriber of a `source = "ros2"` live input (stopped by `close`).
    #[cfg(feature = "ros2")]
    ros2_input: Option<crate::io::sinks::ros2::InputSource>,
    /// `[stream.ros2]` when it is enabled: the control is also served as ROS 2 services.
    #[cfg_attr(not(feature = "ros2"), allow(dead_code))]
    ros2: Option<crate::case::Ros2Config>,
    /// The ROS 2 control services (stopped by `close`).
    #[cfg(feature = "ros2")]
    ros2_control: Option<crate::io::sinks::ros2::ControlServices>,
}

impl RunLink {
    /// No network at all.
    pub fn none() -> Self {
        Self {
            run_name: String::new(),
            #[cfg(feature = "zenoh")]
            session: None,
            #[cfg(feature = "zenoh")]
            close_linger_s: 0.0,
            #[cfg(feature = "ros2")]
            ros2_input: None,
            ros2: None,
            #[cfg(feature = "ros2")]
            ros2_control: None,
        }
    }

    /// Opens the session when the case streams on zenoh or reads a zenoh live input.
    pub fn open(case: &Case) -> Result<Self, LiveError> {
        let live_zenoh = matches!(&case.drive.profile, ProfileConfig::Live(c) if c.source == LiveSource::Zenoh);
        if let ProfileConfig::Live(c) = &case.drive.profile {
            if c.source == LiveSource::Ros2 && !cfg!(feature = "ros2") {
                return Err(LiveError::Unavailable { name: "ros2", why: "dpisim was built without the `ros2` cargo feature" });
            }
        }
        let needed = live_zenoh || case.stream.zenoh.enabled;
        let mut link = Self::none();
        link.run_name = run_name(case).to_string();
        link.ros2 = case.stream.ros2.enabled.then(|| case.stream.ros2.clone());
        if !needed {
            return Ok(link);
        }
        #[cfg(feature = "zenoh")]
        {
            use ::zenoh::Wait;
            crate::io::sinks::zenoh::check_run_name(&link.run_name)?;
            let config = crate::io::sinks::zenoh::session_config(&case.stream.zenoh)?;
            let session = ::zenoh::open(config)
                .wait()
                .map_err(|e| LiveError::Zenoh { what: "opening the peer session".into(), why: e.to_string() })?;
            link.session = Some(session);
            link.close_linger_s = case.stream.zenoh.close_linger_s;
            Ok(link)
        }
        #[cfg(not(feature = "zenoh"))]
        {
            Err(LiveError::Unavailable { name: "zenoh", why: "dpisim was built without the `zenoh` cargo feature" })
        }
    }

    #[cfg(feature = "zenoh")]
    pub fn session(&self) -> Option<&::zenoh::Session> {
        self.session.as_ref()
    }

    /// The control queryable on `dpisim/<run>/control` when there is a session; else a control
    /// that nobody can reach (its checks cost a lock each). With `[stream.ros2]` enabled the
    /// same control is also served as the ROS 2 services `/dpisim/pause`, `/dpisim/resume`,
    /// `/dpisim/stop`, `/dpisim/status` (`io::sinks::ros2::serve_control`).
    pub fn control(&mut self) -> Result<Control, LiveError> {
        #[cfg(feature = "zenoh")]
        let control = match &self.session {
            Some(session) => Control::declare(session, &self.run_name)?,
            None => Control::none(),
        };
        #[cfg(not(feature = "zenoh"))]
        let control = Control::none();
        #[cfg(feature = "ros2")]
        if let Some(cfg) = &self.ros2 {
            let served = control.clone();
            let services = crate::io::sinks::ros2::serve_control(cfg, move |command| served.command(command).map(|r| r.to_string()))?;
            self.ros2_control = Some(services);
        }
        Ok(control)
    }

    /// The live input of a `kind = "live"` drive, subscribed to its zenoh key or ROS 2 topic
    /// ([`input_topic`]); None for other drives.
    pub fn live_input(&mut self, case: &Case) -> Result<Option<LiveInput>, LiveError> {
        let ProfileConfig::Live(c) = &case.drive.profile else { return Ok(None) };
        let params = LiveParams::from_config(c);
        if c.source == LiveSource::Ros2 {
            #[cfg(feature = "ros2")]
            {
                let (tx, rx) = std::sync::mpsc::channel();
                let source = crate::io::sinks::ros2::spawn_input_source(&case.stream.ros2, &input_topic(case), tx)?;
                self.ros2_input = Some(source);
                return Ok(Some(LiveInput::new(rx, params)));
            }
            #[cfg(not(feature = "ros2"))]
            return Err(LiveError::Unavailable { name: "ros2", why: "dpisim was built without the `ros2` cargo feature" });
        }
        #[cfg(feature = "zenoh")]
        if let (Some(session), Some(key)) = (&self.session, input_key(case)) {
            let rx = super::zenoh::subscribe(session, &key)?;
            return Ok(Some(LiveInput::new(rx, params)));
        }
        let _ = params;
        Err(LiveError::Unavailable { name: "zenoh", why: "dpisim was built without the `zenoh` cargo feature" })
    }

    /// Closes the session (after the sinks have finished).
    pub fn close(self) {
        #[cfg(feature = "ros2")]
        if let Some(source) = self.ros2_input {
            source.stop();
        }
        #[cfg(feature = "ros2")]
        if let Some(services) = self.ros2_control {
            services.stop();
        }
        #[cfg(feature = "zenoh")]
        if let Some(session) = self.session {
            let _ = crate::io::sinks::zenoh::close_session(&session, self.close_linger_s);
        }
    }
}
