//! The simulation step as a list of named stages (DESIGN.md §3).
//!
//! A scene switches off what it does not need; the [`Schedule`] of a case lists the stages it
//! needs, in step order. `dpisim run` refuses a case whose schedule contains a stage that is not
//! implemented yet, naming each missing stage: it never produces a partial result that looks like
//! a whole one.

use std::fmt;

use crate::case::{Case, CouplingMode};

/// The stages of one step, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Stage {
    /// Boundary value at t from the profile or the live input; dose-protector state.
    Drive,
    /// Momentum predictor, pressure projection, turbulence update.
    Fluid,
    /// Fluid quantities at the particles; drag, lift, pressure-gradient and viscous forces.
    CouplingToParticles,
    /// DEM sub-steps: neighbour search, contacts, integration, collision statistics.
    Dem,
    /// Particle volume and momentum deposited on the grid, smoothed (4-way only).
    CouplingToFluid,
    /// Fine tracers with drag, gravity, stochastic dispersion and wall rebound.
    Tracers,
    /// Outlet crossings, emitted mass, pressure drop, flow rate, probes.
    Observe,
    /// A frame handed to the enabled sinks through a bounded channel.
    Publish,
}

impl Stage {
    pub fn name(self) -> &'static str {
        match self {
            Stage::Drive => "drive",
            Stage::Fluid => "fluid",
            Stage::CouplingToParticles => "coupling_to_particles",
            Stage::Dem => "dem",
            Stage::CouplingToFluid => "coupling_to_fluid",
            Stage::Tracers => "tracers",
            Stage::Observe => "observe",
            Stage::Publish => "publish",
        }
    }

    /// Whether the stage exists in this build; the ones that do not say which work item adds
    /// them.
    pub fn availability(self) -> Availability {
        match self {
            // Publish: the sinks a build lacks (ROS 2, rerun) are refused by `SinkSet::from_case`.
            Stage::Drive | Stage::Observe | Stage::Publish => Availability::Implemented,
            Stage::Fluid => Availability::Missing("the fluid solver (RANS k-omega SST) is not implemented yet"),
            Stage::CouplingToParticles | Stage::CouplingToFluid => {
                Availability::Missing("fluid-particle coupling is not implemented yet")
            }
            Stage::Dem => Availability::Missing("the DEM stage is not wired into `dpisim run` yet"),
            Stage::Tracers => Availability::Missing("the fine-particle tracers are not implemented yet"),
        }
    }
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Availability {
    Implemented,
    Missing(&'static str),
}

/// The stages a case needs, in step order.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Schedule {
    pub stages: Vec<Stage>,
}

impl Schedule {
    pub fn for_case(case: &Case) -> Self {
        let fluid = case.fluid.enabled;
        let carriers = case.carriers.enabled;
        let streaming = case.stream.zenoh.enabled || case.stream.ros2.enabled || case.output.rerun;
        let mut stages = vec![Stage::Drive];
        if fluid {
            stages.push(Stage::Fluid);
        }
        if fluid && carriers {
            stages.push(Stage::CouplingToParticles);
        }
        if carriers {
            stages.push(Stage::Dem);
        }
        if fluid && carriers && case.coupling.mode == CouplingMode::FourWay {
            stages.push(Stage::CouplingToFluid);
        }
        if fluid && case.fines.enabled {
            stages.push(Stage::Tracers);
        }
        stages.push(Stage::Observe);
        if streaming {
            stages.push(Stage::Publish);
        }
        Self { stages }
    }

    /// The stages this build cannot run yet, with the reason.
    pub fn missing(&self) -> Vec<(Stage, &'static str)> {
        self.stages
            .iter()
            .filter_map(|s| match s.availability() {
                Availability::Missing(why) => Some((*s, why)),
                Availability::Implemented => None,
            })
            .collect()
    }
}

/// Wall time spent in each stage, s (STYLE.md: each stage timed).
#[derive(Debug, Clone, Default)]
pub struct StageTimers {
    totals: Vec<(Stage, f64)>,
}

impl StageTimers {
    fn add(&mut self, stage: Stage, seconds: f64) {
        match self.totals.iter_mut().find(|(s, _)| *s == stage) {
            Some((_, total)) => *total += seconds,
            None => self.totals.push((stage, seconds)),
        }
    }

    pub fn totals(&self) -> &[(Stage, f64)] {
        &self.totals
    }
}

/// The simulated clock.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Clock {
    pub time_s: f64,
    pub step: u64,
}

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("this build lacks stages the case needs: {}", .0.iter().map(|(s, why)| format!("{s} ({why})")).collect::<Vec<_>>().join("; "))]
    MissingStages(Vec<(Stage, &'static str)>),
    #[error(transparent)]
    Profile(#[from] crate::profile::ProfileError),
    #[error(transparent)]
    Output(#[from] crate::io::OutputError),
    #[error(transparent)]
    Sinks(#[from] crate::io::sinks::SinkError),
}

/// What the drive and observe stages know at the current time.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DriveState {
    pub pressure_drop_pa: f64,
    pub flow_rate_m3_s: f64,
    /// Time the dose protector opened, s; None while closed (or when the case has none, the
    /// powder is exposed from t = 0 and this is Some(0)).
    pub dose_protector_opened_s: Option<f64>,
}

/// Running diagnostics of the observe stage.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Observed {
    /// Volume of air drawn through the device so far, m^3 (trapezoidal in the step).
    pub inhaled_volume_m3: f64,
    pub peak_pressure_drop_pa: f64,
    pub peak_flow_rate_m3_s: f64,
}

/// A simulation: plain state (clock, drive state, diagnostics) and the case it runs.
///
/// Only the stages that exist in this build can be scheduled: [`Simulation::new`] refuses a case
/// whose [`Schedule`] holds a missing one. Today that leaves the drive-only scene (fluid,
/// carriers and fines off): the device is the lumped model dp = (R Q)^2 (+ I dQ/dt).
pub struct Simulation {
    case: Case,
    schedule: Schedule,
    drive: crate::profile::Drive,
    pub clock: Clock,
    pub state: DriveState,
    pub observed: Observed,
    pub timers: StageTimers,
}

impl Simulation {
    pub fn new(case: &Case, base_dir: &std::path::Path) -> Result<Self, SimError> {
        let schedule = Schedule::for_case(case);
        let missing = schedule.missing();
        if !missing.is_empty() {
            return Err(SimError::MissingStages(missing));
        }
        let mut drive = crate::profile::build(&case.drive, base_dir)?;
        drive.extend_horizon(case.case.end_time_s);
        let mut sim = Self {
            case: case.clone(),
            schedule,
            drive,
            clock: Clock::default(),
            state: DriveState::default(),
            observed: Observed::default(),
            timers: StageTimers::default(),
        };
        sim.drive_stage();
        sim.observe_stage(0.0, DriveState::default());
        Ok(sim)
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Advances the clock by `dt_s`, running the scheduled stages in order, each timed.
    pub fn step(&mut self, dt_s: f64) {
        let before = self.state;
        self.clock.time_s += dt_s;
        self.clock.step += 1;
        for stage in self.schedule.stages.clone() {
            let started = std::time::Instant::now();
            match stage {
                Stage::Drive => self.drive_stage(),
                Stage::Observe => self.observe_stage(dt_s, before),
                // The frame is offered by `run` once per output interval (the sinks belong to
                // the run); that time is booked under this stage there.
                Stage::Publish => continue,
                // `new` refuses schedules with stages this build lacks.
                _ => unreachable!("stage {stage} is not available and was refused at construction"),
            }
            self.timers.add(stage, started.elapsed().as_secs_f64());
        }
    }

    /// Stage 1: the boundary value at t and the dose-protector state. The opening instant is
    /// found exactly (bisection on the profile), not at step resolution.
    fn drive_stage(&mut self) {
        let t = self.clock.time_s;
        self.state.pressure_drop_pa = self.drive.pressure_drop_pa(t);
        self.state.flow_rate_m3_s = self.drive.flow_rate_m3_s(t);
        let protector = &self.case.dose_protector;
        if self.state.dose_protector_opened_s.is_none() {
            if !protector.enabled {
                self.state.dose_protector_opened_s = Some(0.0);
            } else if self.state.pressure_drop_pa >= protector.trigger_pressure_drop_pa {
                self.state.dose_protector_opened_s = self.drive.trigger_time_s(protector.trigger_pressure_drop_pa, t);
            }
        }
    }

    /// Stage 7: integrals and extremes of the drive.
    fn observe_stage(&mut self, dt_s: f64, before: DriveState) {
        let o = &mut self.observed;
        o.inhaled_volume_m3 += 0.5 * dt_s * (before.flow_rate_m3_s + self.state.flow_rate_m3_s);
        o.peak_pressure_drop_pa = o.peak_pressure_drop_pa.max(self.state.pressure_drop_pa);
        o.peak_flow_rate_m3_s = o.peak_flow_rate_m3_s.max(self.state.flow_rate_m3_s);
    }

    /// The series.csv columns this scene writes, and the row of the current state.
    pub const SERIES_COLUMNS: [&'static str; 5] =
        ["time_s", "pressure_drop_pa", "flow_rate_lpm", "inhaled_volume_l", "dose_protector_open"];

    pub fn series_row(&self) -> [f64; 5] {
        let open = self.state.dose_protector_opened_s.is_some();
        [
            self.clock.time_s,
            self.state.pressure_drop_pa,
            crate::profile::m3_s_to_lpm(self.state.flow_rate_m3_s),
            crate::profile::m3_to_l(self.observed.inhaled_volume_m3),
            if open { 1.0 } else { 0.0 },
        ]
    }

    /// Runs to `case.end_time_s`, one step per output interval (the drive-only scene has no
    /// solver step of its own), writing series.csv as it goes and summary.json at the end.
    pub fn run(&mut self, out: &crate::io::OutputDir) -> Result<crate::io::Summary, SimError> {
        let wall = std::time::Instant::now();
        // Sinks first: one this build lacks is refused before anything is written.
        let mut sinks = crate::io::sinks::SinkSet::from_case(&self.case)?;
        let stepped = self.run_steps(out, wall, &mut sinks);
        // Finished also on error: the workers flush and join, and what was sent stays sent.
        let stream_stats = sinks.finish();
        stepped?;
        let mut summary = crate::io::Summary::new(&self.case.case.name);
        summary.set("device_model", "lumped: dp = (R Q)^2 + I dQ/dt");
        summary.set("final_pressure_drop_pa", self.state.pressure_drop_pa);
        summary.set("final_flow_rate_lpm", crate::profile::m3_s_to_lpm(self.state.flow_rate_m3_s));
        summary.set("peak_pressure_drop_pa", self.observed.peak_pressure_drop_pa);
        summary.set("peak_flow_rate_lpm", crate::profile::m3_s_to_lpm(self.observed.peak_flow_rate_m3_s));
        summary.set("inhaled_volume_l", crate::profile::m3_to_l(self.observed.inhaled_volume_m3));
        summary.set("dose_protector_time_s", self.state.dose_protector_opened_s.map_or(serde_json::Value::Null, Into::into));
        for (stage, seconds) in self.timers.totals() {
            summary.set(&format!("stage_{}_wall_time_s", stage.name()), *seconds);
        }
        let stream_total = |f: fn(&crate::io::sinks::SinkStats) -> u64| stream_stats.iter().map(f).sum::<u64>();
        summary.set("stream_frames_sent", stream_total(|s| s.frames_sent));
        summary.set("stream_frames_dropped", stream_total(|s| s.frames_dropped));
        for s in &stream_stats {
            summary.set(&format!("stream_{}_frames_sent", s.name), s.frames_sent);
            summary.set(&format!("stream_{}_frames_dropped", s.name), s.frames_dropped);
            summary.set(&format!("stream_{}_write_errors", s.name), s.write_errors);
            if let Some(e) = &s.first_error {
                summary.set(&format!("stream_{}_first_error", s.name), e.as_str());
            }
        }
        summary.finish(self.clock.time_s, wall.elapsed().as_secs_f64(), &[("drive", self.clock.step)]);
        summary.write(&out.file("summary.json"))?;
        Ok(summary)
    }

    /// The steps of `run`: a series.csv row and a frame for the sinks per output interval.
    fn run_steps(
        &mut self,
        out: &crate::io::OutputDir,
        wall: std::time::Instant,
        sinks: &mut crate::io::sinks::SinkSet,
    ) -> Result<(), SimError> {
        let mut series = crate::io::SeriesWriter::create(&out.file("series.csv"), &Self::SERIES_COLUMNS)?;
        series.write_row(&self.series_row())?;
        let mut protector_announced = false;
        self.publish(sinks, wall, &mut protector_announced, false);
        let interval = self.case.output.interval_s;
        let n = (self.case.case.end_time_s / interval).round().max(1.0) as u64;
        for k in 1..=n {
            let t_next = (k as f64 * interval).min(self.case.case.end_time_s);
            self.step(t_next - self.clock.time_s);
            series.write_row(&self.series_row())?;
            self.publish(sinks, wall, &mut protector_announced, k == n);
        }
        Ok(())
    }

    /// Stage 8: the frame of the current state handed to the sinks (never waits on a network).
    fn publish(&mut self, sinks: &mut crate::io::sinks::SinkSet, wall: std::time::Instant, protector_announced: &mut bool, last: bool) {
        use crate::io::sinks::{Event, Frame, Quantity};
        if sinks.is_empty() {
            return;
        }
        let started = std::time::Instant::now();
        let mut frame = Frame::new(self.clock.time_s, self.clock.step, wall.elapsed().as_secs_f64())
            .with_scalar(Quantity::PressureDrop, self.state.pressure_drop_pa)
            .with_scalar(Quantity::FlowRate, self.state.flow_rate_m3_s)
            .with_scalar(Quantity::InhaledVolume, self.observed.inhaled_volume_m3);
        if let (Some(time_s), false) = (self.state.dose_protector_opened_s, *protector_announced) {
            frame.events.push(Event::DoseProtectorOpened { time_s });
            *protector_announced = true;
        }
        if last {
            frame.events.push(Event::RunFinished { time_s: self.clock.time_s, step: self.clock.step });
        }
        sinks.offer(frame);
        self.timers.add(Stage::Publish, started.elapsed().as_secs_f64());
    }
}
