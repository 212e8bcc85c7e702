//! Control of a running simulation: pause, resume, stop (every output written) and a status
//! query, served by a zenoh queryable on `dpisim/<run>/control` and checked by the simulation
//! loop between steps.
//!
//! A query's command is its payload (UTF-8: `pause`, `resume`, `stop`, `status`), or, without a
//! payload, the selector parameter `cmd` (`dpisim/<run>/control?cmd=status`). The reply is one
//! JSON object: the status after the command,
//!
//! ```json
//! {"command": "pause", "state": "paused", "sim_time_s": 0.42, "step": 420, "end_time_s": 1.4,
//!  "wall_time_s": 3.1, "real_time_factor": 0.135,
//!  "input": {"lag_s": 0.0, "wall_lag_s": 0.001, "accepted": 421, "rejected": 0}}
//! ```
//!
//! (`input` is null without a live input). An unknown command, or one the state does not allow
//! (`resume` of a running run, anything but `status` once finished), gets an error reply naming
//! the command and the state. `stop` ends the run before its next step: series.csv and
//! summary.json are complete up to the last time computed, summary.json has
//! `status = "stopped"`, `stop_reason = "control_stop"`. While paused the run computes nothing
//! and publishes nothing; the queryable keeps answering.

use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use serde_json::json;

/// Where the run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    Running,
    Paused,
    /// A stop was asked for; the run ends before its next step.
    Stopping,
    Finished,
}

impl RunState {
    pub fn name(self) -> &'static str {
        match self {
            RunState::Running => "running",
            RunState::Paused => "paused",
            RunState::Stopping => "stopping",
            RunState::Finished => "finished",
        }
    }
}

/// The numbers a status reply carries, updated by the loop between steps.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct StatusSnapshot {
    pub sim_time_s: f64,
    pub step: u64,
    pub end_time_s: f64,
    /// (lag_s, wall_lag_s, accepted, rejected) of a live input.
    pub input: Option<(f64, f64, u64, u64)>,
}

/// What the loop does next.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    Continue,
    Stop,
}

struct Inner {
    state: RunState,
    status: StatusSnapshot,
}

struct Shared {
    inner: Mutex<Inner>,
    changed: Condvar,
    /// Wall time of a reply is measured from here (the run's start), also while paused.
    started: Instant,
}

/// The run's side of the control (cheap to clone; the queryable holds a clone).
#[derive(Clone)]
pub struct Control {
    shared: Arc<Shared>,
}

impl Default for Control {
    fn default() -> Self {
        Self::none()
    }
}

impl Control {
    /// A control nobody can reach (no session): the loop's checks still work.
    pub fn none() -> Self {
        let inner = Inner { state: RunState::Running, status: StatusSnapshot::default() };
        Self { shared: Arc::new(Shared { inner: Mutex::new(inner), changed: Condvar::new(), started: Instant::now() }) }
    }

    /// Declares the queryable `dpisim/<run_name>/control` on `session`; it lives until the
    /// session closes.
    #[cfg(feature = "zenoh")]
    pub fn declare(session: &::zenoh::Session, run_name: &str) -> Result<Self, super::LiveError> {
        use ::zenoh::Wait;
        let control = Self::none();
        let served = control.clone();
        let key = format!("dpisim/{run_name}/control");
        session
            .declare_queryable(key.clone())
            .callback(move |query| {
                let payload = query.payload().map(|p| String::from_utf8_lossy(&p.to_bytes()).trim().to_string());
                let command = match payload.filter(|p| !p.is_empty()) {
                    Some(p) => p,
                    None => query.parameters().get("cmd").unwrap_or(query.parameters().as_str()).trim().to_string(),
                };
                // A reply that cannot be sent (the querier left) has nobody to tell.
                let _ = match served.command(&command) {
                    Ok(reply) => query.reply(query.key_expr().clone(), reply.to_string()).wait(),
                    Err(e) => query.reply_err(e).wait(),
                };
            })
            .background()
            .wait()
            .map_err(|e| super::LiveError::Zenoh { what: format!("declaring the queryable {key}"), why: e.to_string() })?;
        Ok(control)
    }

    fn lock(&self) -> MutexGuard<'_, Inner> {
        // The lock guards plain numbers: a panic elsewhere cannot leave them inconsistent.
        self.shared.inner.lock().unwrap_or_else(|e| e.into_inner())
    }

    /// Applies a command and returns the status reply (module doc).
    pub fn command(&self, command: &str) -> Result<serde_json::Value, String> {
        let mut inner = self.lock();
        let state = inner.state;
        let refuse = || Err(format!("command '{command}' not possible: the run is {}", state.name()));
        inner.state = match (command, state) {
            ("status", s) => s,
            (_, RunState::Finished) => return refuse(),
            ("pause", RunState::Running | RunState::Paused) => RunState::Paused,
            ("resume", RunState::Paused) => RunState::Running,
            ("stop", RunState::Running | RunState::Paused | RunState::Stopping) => RunState::Stopping,
            ("pause" | "resume", _) => return refuse(),
            _ => return Err(format!("unknown command '{command}': expected pause, resume, stop or status")),
        };
        self.shared.changed.notify_all();
        let mut reply = status_json(inner.state, &inner.status, self.shared.started.elapsed().as_secs_f64());
        reply["command"] = command.into();
        Ok(reply)
    }

    pub fn state(&self) -> RunState {
        self.lock().state
    }

    pub fn stop_requested(&self) -> bool {
        self.lock().state == RunState::Stopping
    }

    /// Between two steps: records the status, waits while paused; Stop once a stop was asked.
    pub fn between_steps(&self, status: StatusSnapshot) -> Flow {
        let mut inner = self.lock();
        inner.status = status;
        while inner.state == RunState::Paused {
            inner = match self.shared.changed.wait_timeout(inner, Duration::from_millis(100)) {
                Ok((guard, _)) => guard,
                Err(e) => e.into_inner().0,
            };
        }
        if inner.state == RunState::Stopping { Flow::Stop } else { Flow::Continue }
    }

    /// The run is over: only `status` is answered from now on.
    pub fn finish(&self, status: StatusSnapshot) {
        let mut inner = self.lock();
        inner.status = status;
        inner.state = RunState::Finished;
    }
}

fn status_json(state: RunState, s: &StatusSnapshot, wall_time_s: f64) -> serde_json::Value {
    let rtf = if wall_time_s > 0.0 { s.sim_time_s / wall_time_s } else { 0.0 };
    let input = s.input.map(|(lag_s, wall_lag_s, accepted, rejected)| {
        json!({ "lag_s": lag_s, "wall_lag_s": wall_lag_s, "accepted": accepted, "rejected": rejected })
    });
    json!({
        "state": state.name(),
        "sim_time_s": s.sim_time_s,
        "step": s.step,
        "end_time_s": s.end_time_s,
        "wall_time_s": wall_time_s,
        "real_time_factor": rtf,
        "input": input,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn commands_follow_the_run_states() {
        let c = Control::none();
        assert_eq!(c.command("status").unwrap()["state"], "running");
        assert!(c.command("resume").is_err(), "resume of a running run");
        assert_eq!(c.command("pause").unwrap()["state"], "paused");
        let waiter = {
            let c = c.clone();
            std::thread::spawn(move || c.between_steps(StatusSnapshot::default()))
        };
        std::thread::sleep(Duration::from_millis(50));
        assert!(!waiter.is_finished(), "the loop waits while paused");
        assert_eq!(c.command("resume").unwrap()["state"], "running");
        assert_eq!(waiter.join().unwrap(), Flow::Continue);
        assert_eq!(c.command("stop").unwrap()["state"], "stopping");
        assert_eq!(c.between_steps(StatusSnapshot::default()), Flow::Stop);
        assert!(c.command("jump").unwrap_err().contains("unknown command 'jump'"));
        c.finish(StatusSnapshot::default());
        assert!(c.command("pause").is_err());
        assert_eq!(c.command("status").unwrap()["state"], "finished");
    }
}
