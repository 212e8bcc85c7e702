//! The simulation step as a list of named stages (DESIGN.md §3).
//!
//! A scene switches off what it does not need; the [`Schedule`] of a case lists the stages it
//! needs, in step order. `dpisim run` refuses a case whose schedule contains a stage that is not
//! implemented yet, naming each missing stage: it never produces a partial result that looks like
//! a whole one.

pub mod checkpoint;
pub mod dem_scene;
pub mod dem_walls;
pub mod fluid_scene;
pub mod fluid_probes;
pub(crate) mod fluid_sections;

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::case::{Case, CouplingMode};
pub use dem_scene::{DemInterval, DemScene, DemSetup};
pub use dem_walls::DeviceWalls;
pub use fluid_scene::{FluidObservation, FluidScene};

/// The stages of one step, in order.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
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
            // Dem runs in DEM-only scenes, Fluid in fluid-only scenes (a coupled scene also needs
            // the couplings, which are refused by name); Publish: the sinks a build lacks (ROS 2,
            // rerun) are refused by `SinkSet::from_case`.
            Stage::Drive | Stage::Observe | Stage::Dem | Stage::Fluid | Stage::Publish => Availability::Implemented,
            Stage::CouplingToParticles | Stage::CouplingToFluid => {
                Availability::Missing("fluid-particle coupling is not implemented yet")
            }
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
        let streaming = case.stream.zenoh.enabled || case.stream.ros2.enabled || case.output.rerun.enabled || case.output.mcap.enabled;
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
#[derive(Debug, Clone, Default, serde::Serialize, serde::Deserialize)]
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
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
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
    /// A DEM failure: setup (insertion, settling, bed file, time step) or a step (non-finite
    /// force, absurd speed: the message names the particle, its position and the time).
    #[error("DEM: {0}")]
    Dem(String),
    /// A fluid failure: set-up (grid, patches, fidelity) or a step (a non-finite field: the
    /// message names the field, the cell and its position, and the time; a steady run that did
    /// not converge).
    #[error("fluid: {0}")]
    Fluid(String),
    #[error(transparent)]
    Live(#[from] crate::io::live::LiveError),
    /// A checkpoint that cannot be written, read or taken up (the message names the file and
    /// what is wrong: damaged, another case, another grid).
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The run ended before its end time, cleanly (`reason`: input_timeout, control_stop); `run`
    /// turns it into `status = "stopped"` with every output written.
    #[error("the run stopped before its end time: {0}")]
    Stopped(&'static str),
}

/// Set by [`request_stop`].
static STOP_REQUESTED: AtomicBool = AtomicBool::new(false);

/// Asks every running [`Simulation::run`] of the process to stop before its next output
/// interval, as a control stop does (reason "signal": summary.json, the probes' files and, with
/// `output.checkpoint_interval_s`, a checkpoint written). The `dpisim` binary calls it on SIGINT,
/// SIGTERM and SIGHUP.
pub fn request_stop() {
    STOP_REQUESTED.store(true, Ordering::SeqCst);
}

/// What [`Simulation::run`] reports after each series.csv row, for a progress display.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RowProgress {
    pub time_s: f64,
    pub end_time_s: f64,
    /// The row just written (0 at t = 0) and the last row of the run.
    pub row: u64,
    pub last_row: u64,
    /// Fluid steps so far (0 without a fluid).
    pub fluid_steps: u64,
    pub pressure_drop_pa: f64,
    pub flow_rate_m3_s: f64,
}

/// The receiver of [`RowProgress`] (`Simulation::on_row`).
pub type RowProgressFn = Box<dyn FnMut(&RowProgress) + Send>;

/// What the drive and observe stages know at the current time.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DriveState {
    pub pressure_drop_pa: f64,
    pub flow_rate_m3_s: f64,
    /// Time the dose protector opened, s; None while closed (or when the case has none, the
    /// powder is exposed from t = 0 and this is Some(0)).
    pub dose_protector_opened_s: Option<f64>,
}

/// Running diagnostics of the observe stage.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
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
/// carriers and fines off; the device is the lumped model dp = (R Q)^2 (+ I dQ/dt)), the
/// DEM-only scene (fluid and fines off, carriers on: [`DemScene`]) and the fluid-only scene
/// (carriers and fines off: [`FluidScene`]).
pub struct Simulation {
    case: Case,
    base_dir: std::path::PathBuf,
    schedule: Schedule,
    drive: crate::profile::Drive,
    /// The carriers, once [`Simulation::run`] has built their bed.
    pub dem: Option<DemScene>,
    /// The air flow of a fluid-only scene, built by [`Simulation::new`].
    pub fluid: Option<FluidScene>,
    pub clock: Clock,
    pub state: DriveState,
    pub observed: Observed,
    pub timers: StageTimers,
    /// The live input of a `kind = "live"` drive, while `run` goes (`io::live`).
    live: Option<crate::io::live::LiveInput>,
    /// Pause/resume/stop/status (a zenoh queryable when the run has a session).
    control: crate::io::live::Control,
    /// Events of the drive (live input) not yet handed to the sinks.
    pending_events: Vec<crate::io::sinks::Event>,
    /// Why the run ended early, if it did.
    stopped: Option<&'static str>,
    /// series.csv rows written (by this run and, resumed, by the run before).
    series_rows: u64,
    /// The time of the checkpoint this run resumed from.
    resumed_from_s: Option<f64>,
    checkpoints_written: u64,
    last_checkpoint_s: Option<f64>,
    /// Wall time spent writing checkpoints, s.
    checkpoint_wall_time_s: f64,
    /// Called after each series.csv row (`on_row`).
    on_row: Option<RowProgressFn>,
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
        let fluid = if schedule.stages.contains(&Stage::Fluid) { Some(FluidScene::new(case, base_dir)?) } else { None };
        let mut sim = Self {
            case: case.clone(),
            base_dir: base_dir.to_path_buf(),
            schedule,
            drive,
            dem: None,
            fluid,
            clock: Clock::default(),
            state: DriveState::default(),
            observed: Observed::default(),
            timers: StageTimers::default(),
            live: None,
            control: crate::io::live::Control::none(),
            pending_events: Vec::new(),
            stopped: None,
            series_rows: 0,
            resumed_from_s: None,
            checkpoints_written: 0,
            last_checkpoint_s: None,
            checkpoint_wall_time_s: 0.0,
            on_row: None,
        };
        sim.drive_stage();
        sim.measure_fluid();
        sim.observe_stage(0.0, DriveState::default());
        Ok(sim)
    }

    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Has `run` call `f` after each series.csv row it writes (the `dpisim` binary's progress
    /// display).
    pub fn on_row(&mut self, f: RowProgressFn) {
        self.on_row = Some(f);
    }

    /// Reports the row just written to the `on_row` receiver.
    fn report_row(&mut self, last_row: u64) {
        let p = RowProgress {
            time_s: self.clock.time_s,
            end_time_s: self.case.case.end_time_s,
            row: self.series_rows.saturating_sub(1),
            last_row,
            fluid_steps: self.fluid.as_ref().map_or(0, |f| f.steps),
            pressure_drop_pa: self.state.pressure_drop_pa,
            flow_rate_m3_s: self.state.flow_rate_m3_s,
        };
        if let Some(f) = self.on_row.as_mut() {
            f(&p);
        }
    }

    /// Takes up the checkpoint in `out` (`sim::checkpoint`): `run` then continues from its time,
    /// keeping series.csv and probes.csv up to it. Refused, before anything is written, for a
    /// checkpoint of another case or grid, a damaged file, or a case that records run.rrd or
    /// run.mcap (the recording would start again empty). After an error the simulation may hold
    /// part of the checkpoint: discard it.
    pub fn resume(&mut self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        let path = out.file(checkpoint::FILE);
        let o = &self.case.output;
        for (on, key) in [(o.rerun.enabled, "output.rerun.enabled"), (o.mcap.enabled, "output.mcap.enabled")] {
            if on {
                return Err(SimError::Checkpoint(format!("{key} = true: a resumed run would start its recording again empty; resume with it off")));
            }
        }
        let c = checkpoint::Checkpoint::read(&path)?;
        c.check_case(&self.case, &path)?;
        let in_file = |e: SimError| match e {
            SimError::Checkpoint(m) => SimError::Checkpoint(format!("{}: {m}", path.display())),
            other => other,
        };
        match (self.fluid.as_mut(), c.fluid) {
            (Some(fluid), Some(f)) => fluid.restore(f).map_err(in_file)?,
            (None, None) => {}
            _ => return Err(in_file(SimError::Checkpoint("its scene (with or without a fluid) is not this case's".into()))),
        }
        self.clock = c.clock;
        self.state = c.drive;
        self.observed = c.observed;
        self.timers = c.timers;
        self.series_rows = c.series_rows;
        self.resumed_from_s = Some(c.clock.time_s);
        Ok(())
    }

    /// Writes `checkpoint.bin` of the current state (after its output row).
    fn write_checkpoint(&mut self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        let started = std::time::Instant::now();
        let c = checkpoint::Checkpoint {
            dpisim_version: env!("CARGO_PKG_VERSION").to_string(),
            case_json: checkpoint::comparable_case(&self.case).to_string(),
            clock: self.clock,
            drive: self.state,
            observed: self.observed,
            timers: self.timers.clone(),
            series_rows: self.series_rows,
            fluid: self.fluid.as_ref().map(FluidScene::checkpoint),
        };
        c.write(&out.file(checkpoint::FILE))?;
        self.checkpoints_written += 1;
        self.last_checkpoint_s = Some(self.clock.time_s);
        self.checkpoint_wall_time_s += started.elapsed().as_secs_f64();
        Ok(())
    }

    /// Output rows between checkpoints; 0 when they are off.
    fn checkpoint_rows(&self) -> u64 {
        let every = self.case.output.checkpoint_interval_s;
        if every > 0.0 { ((every / self.case.output.interval_s).round() as u64).max(1) } else { 0 }
    }

    /// Advances the clock by `dt_s`, running the scheduled stages in order, each timed. The DEM
    /// stage sub-cycles: as many DEM steps as bring its clock to the new time.
    pub fn step(&mut self, dt_s: f64) -> Result<(), SimError> {
        self.cover_input(self.clock.time_s + dt_s)?;
        let before = self.state;
        self.clock.time_s += dt_s;
        self.clock.step += 1;
        for stage in self.schedule.stages.clone() {
            let started = std::time::Instant::now();
            let result = match stage {
                Stage::Drive => {
                    self.drive_stage();
                    Ok(())
                }
                Stage::Fluid => match self.fluid.as_mut() {
                    Some(fluid) => fluid.advance_to(self.clock.time_s),
                    None => Err(SimError::Fluid("the fluid stage ran without a fluid scene".into())),
                }
                .map(|()| self.measure_fluid()),
                Stage::Dem => match self.dem.as_mut() {
                    Some(dem) => dem.advance_to(self.clock.time_s),
                    None => Err(SimError::Dem("the DEM stage ran before its bed was built".into())),
                },
                Stage::Observe => {
                    self.observe_stage(dt_s, before);
                    Ok(())
                }
                // The frame is offered by `run` once per output interval (the sinks belong to
                // the run); that time is booked under this stage there.
                Stage::Publish => continue,
                // `new` refuses schedules with stages this build lacks.
                _ => Err(SimError::MissingStages(vec![(stage, "not available in this build")])),
            };
            self.timers.add(stage, started.elapsed().as_secs_f64());
            result?;
        }
        Ok(())
    }

    /// A live drive: waits (live pacing) until the input covers `t_s`, taking what arrived
    /// (`io::live`); `Stopped` when the source timed out with `on_timeout = "stop"` or a control
    /// stop came while waiting. Booked under the drive stage. Nothing for other drives.
    fn cover_input(&mut self, t_s: f64) -> Result<(), SimError> {
        let (Some(live), Some(trace)) = (self.live.as_mut(), self.drive.live_trace_mut()) else { return Ok(()) };
        let started = std::time::Instant::now();
        let control = &self.control;
        let coverage = live.cover(t_s, trace, &|| control.stop_requested());
        self.pending_events.extend(live.take_events());
        self.timers.add(Stage::Drive, started.elapsed().as_secs_f64());
        match coverage {
            crate::io::live::Coverage::Ready => Ok(()),
            crate::io::live::Coverage::Stop => Err(SimError::Stopped("input_timeout")),
            crate::io::live::Coverage::Interrupted => Err(SimError::Stopped("control_stop")),
        }
    }

    /// The numbers a control status reply carries.
    fn status_snapshot(&self) -> crate::io::live::StatusSnapshot {
        crate::io::live::StatusSnapshot {
            sim_time_s: self.clock.time_s,
            step: self.clock.step,
            end_time_s: self.case.case.end_time_s,
            input: self.live.as_ref().map(|l| (l.lag().lag_s, l.lag().wall_lag_s, l.stats().accepted, l.stats().rejected_total())),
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

    /// With a fluid, the pressure drop and flow rate are the fluid's measured values (the paper's
    /// measurement: area-averaged inlet minus outlet pressure, outlet flux), not the lumped model's.
    fn measure_fluid(&mut self) {
        if let Some(fluid) = self.fluid.as_mut() {
            let o = fluid.observe();
            self.state.pressure_drop_pa = o.pressure_drop_pa;
            self.state.flow_rate_m3_s = o.flow_rate_m3_s;
        }
    }

    /// Stage 7: integrals and extremes of the drive.
    fn observe_stage(&mut self, dt_s: f64, before: DriveState) {
        let o = &mut self.observed;
        o.inhaled_volume_m3 += 0.5 * dt_s * (before.flow_rate_m3_s + self.state.flow_rate_m3_s);
        o.peak_pressure_drop_pa = o.peak_pressure_drop_pa.max(self.state.pressure_drop_pa);
        o.peak_flow_rate_m3_s = o.peak_flow_rate_m3_s.max(self.state.flow_rate_m3_s);
    }

    /// The series.csv columns of the drive (every scene).
    pub const SERIES_COLUMNS: [&'static str; 5] =
        ["time_s", "pressure_drop_pa", "flow_rate_lpm", "inhaled_volume_l", "dose_protector_open"];

    /// The columns the DEM stage adds: particle count and kinetic energy (translational +
    /// rotational) at the row's time; collisions *started* in the interval that ends at the row's
    /// time and their mean impact normal speed, 0 when none started (paper Fig. 16); the largest
    /// overlap / diameter of the last DEM step; the carrier mass emitted through the outlet
    /// since t = 0, its rate over the interval, and the mass lost through other boundaries
    /// (`observe::OutletMonitor`).
    pub const DEM_SERIES_COLUMNS: [&'static str; 10] = [
        "particles",
        "kinetic_energy_j",
        "particle_particle_collisions",
        "particle_wall_collisions",
        "particle_particle_mean_impact_speed_m_s",
        "particle_wall_mean_impact_speed_m_s",
        "max_overlap_over_diameter",
        "emitted_mass_kg",
        "outlet_mass_flow_kg_s",
        "lost_mass_kg",
    ];

    /// Every column this scene writes.
    pub fn series_columns(&self) -> Vec<&'static str> {
        let mut c = Self::SERIES_COLUMNS.to_vec();
        if self.schedule.stages.contains(&Stage::Dem) {
            c.extend(Self::DEM_SERIES_COLUMNS);
        }
        if self.schedule.stages.contains(&Stage::Fluid) {
            c.extend(FluidScene::SERIES_COLUMNS);
        }
        c
    }

    /// The row of the current state (the DEM's collision interval ends here).
    pub fn series_row(&mut self) -> Vec<f64> {
        let open = self.state.dose_protector_opened_s.is_some();
        let mut row = vec![
            self.clock.time_s,
            self.state.pressure_drop_pa,
            crate::profile::m3_s_to_lpm(self.state.flow_rate_m3_s),
            crate::profile::m3_to_l(self.observed.inhaled_volume_m3),
            if open { 1.0 } else { 0.0 },
        ];
        if let Some(dem) = self.dem.as_mut() {
            let i = dem.take_interval(self.clock.time_s);
            row.extend([
                dem.state.particles.len() as f64,
                dem.state.particles.kinetic_energy(),
                i.particle_particle_started as f64,
                i.particle_wall_started as f64,
                i.particle_particle_mean_speed_m_s,
                i.particle_wall_mean_speed_m_s,
                0.5 * dem.last_step.max_overlap_ratio,
                dem.outlet.totals.emitted_mass_kg,
                i.outlet.mass_flow_kg_s,
                dem.outlet.totals.lost_mass_kg,
            ]);
        }
        if let Some(fluid) = &self.fluid {
            row.extend(fluid.series_row());
        }
        row
    }

    /// Runs to `case.end_time_s`, one drive step per output interval (the DEM sub-cycles inside
    /// it), writing series.csv as it goes and summary.json at the end. A DEM scene first builds
    /// its bed (`bed.csv`, `bed.png`). On a failure the rows written so far stay, and summary.json
    /// is written with `status = "failed"` and the error, before the error is returned.
    pub fn run(&mut self, out: &crate::io::OutputDir) -> Result<crate::io::Summary, SimError> {
        let wall = std::time::Instant::now();
        // Sinks and links first: one this build lacks is refused before anything is written.
        // One zenoh session serves the sink, the live input and the control queryable.
        let mut link = crate::io::live::RunLink::open(&self.case)?;
        let mut sinks = crate::io::sinks::SinkSet::from_case(&self.case, &self.base_dir, out, &link)?;
        self.control = link.control()?;
        self.live = link.live_input(&self.case)?;
        let mut stepped = self.run_steps(out, wall, &mut sinks);
        if let Err(SimError::Stopped(reason)) = stepped {
            self.stopped = Some(reason);
            self.publish_stop(&mut sinks, wall, reason);
            stepped = self.write_end_state(out);
            if stepped.is_ok() && self.checkpoint_rows() > 0 {
                stepped = self.write_checkpoint(out);
            }
        }
        // The probes' last rows and spectra: also of a stopped or failed run.
        if let Some(fluid) = self.fluid.as_mut() {
            let probes = fluid.probes.finish(out).map_err(SimError::from);
            stepped = stepped.and(probes);
        }
        self.control.finish(self.status_snapshot());
        // Finished also on error: the workers flush and join, and what was sent stays sent.
        let stream_stats = sinks.finish();
        link.close();
        let mut summary = crate::io::Summary::new(&self.case.case.name);
        match (&stepped, self.stopped) {
            (Ok(()), None) => summary.set("status", "completed"),
            (Ok(()), Some(reason)) => {
                summary.set("status", "stopped");
                summary.set("stop_reason", reason);
            }
            (Err(e), _) => {
                summary.set("status", "failed");
                summary.set("error", e.to_string());
            }
        }
        self.fill_summary(&mut summary, wall, &stream_stats);
        summary.write(&out.file("summary.json"))?;
        stepped.map(|()| summary)
    }

    /// The scalar results so far (also of a failed run).
    fn fill_summary(&self, summary: &mut crate::io::Summary, wall: std::time::Instant, stream_stats: &[crate::io::sinks::SinkStats]) {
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
        for s in stream_stats {
            summary.set(&format!("stream_{}_frames_sent", s.name), s.frames_sent);
            summary.set(&format!("stream_{}_frames_dropped", s.name), s.frames_dropped);
            summary.set(&format!("stream_{}_write_errors", s.name), s.write_errors);
            summary.set(&format!("stream_{}_particle_frames_sent", s.name), s.particle_frames_sent);
            if let Some(e) = &s.first_error {
                summary.set(&format!("stream_{}_first_error", s.name), e.as_str());
            }
        }
        if let Some(live) = &self.live {
            live.summarise(summary);
        }
        let or_null = |t: Option<f64>| t.map_or(serde_json::Value::Null, Into::into);
        summary.set("resumed_from_time_s", or_null(self.resumed_from_s));
        summary.set("checkpoints_written", self.checkpoints_written);
        summary.set("checkpoint_time_s", or_null(self.last_checkpoint_s));
        summary.set("checkpoint_wall_time_s", self.checkpoint_wall_time_s);
        let mut steps = vec![("drive", self.clock.step)];
        if let Some(dem) = &self.dem {
            dem_summary(dem, summary);
            steps.push(("dem", dem.run_steps));
        }
        if let Some(fluid) = &self.fluid {
            fluid.fill_summary(summary);
            steps.push(("fluid", fluid.steps));
        }
        summary.finish(self.clock.time_s, wall.elapsed().as_secs_f64(), &steps);
    }

    /// The steps of `run`: a DEM scene's bed first (`bed.csv`, `bed.png`), then a series.csv row
    /// and a frame for the sinks per output interval, and a DEM scene's end state
    /// (`particles.csv`).
    fn run_steps(
        &mut self,
        out: &crate::io::OutputDir,
        wall: std::time::Instant,
        sinks: &mut crate::io::sinks::SinkSet,
    ) -> Result<(), SimError> {
        if self.schedule.stages.contains(&Stage::Dem) && self.dem.is_none() {
            let scene = DemScene::new(&self.case, &self.base_dir, &out.file("bed.csv"))?;
            let title = format!("{}: bed of {} carriers at t = 0", self.case.case.name, scene.state.particles.len());
            crate::io::bed::write_bed_png(&out.file("bed.png"), &title, &scene.bed(), &scene.views())
                .map_err(|e| SimError::Dem(e.to_string()))?;
            self.dem = Some(scene);
        }
        let columns = self.series_columns();
        let path = out.file("series.csv");
        // Resumed: the rows up to the checkpoint's time are kept, the next one is row k.
        let resumed = self.resumed_from_s.is_some();
        let mut series = if resumed {
            crate::io::SeriesWriter::resume(&path, &columns, self.series_rows as usize)?
        } else {
            crate::io::SeriesWriter::create(&path, &columns)?
        };
        // A live drive needs its input at t = 0 before the first row.
        if self.live.is_some() && !resumed {
            self.cover_input(0.0)?;
            self.drive_stage();
            self.observe_stage(0.0, self.state);
        }
        if let Some(fluid) = &self.fluid {
            fluid.check_finite()?;
        }
        if !resumed {
            series.write_row(&self.series_row())?;
            self.series_rows = 1;
        }
        let mut protector_announced = false;
        self.publish(sinks, wall, &mut protector_announced, false, Vec::new());
        let interval = self.case.output.interval_s;
        let n = (self.case.case.end_time_s / interval).round().max(1.0) as u64;
        self.report_row(n);
        let checkpoint_rows = self.checkpoint_rows();
        for k in self.series_rows..=n {
            if self.control.between_steps(self.status_snapshot()) == crate::io::live::Flow::Stop {
                return Err(SimError::Stopped("control_stop"));
            }
            if STOP_REQUESTED.load(Ordering::SeqCst) {
                return Err(SimError::Stopped("signal"));
            }
            let t_next = (k as f64 * interval).min(self.case.case.end_time_s);
            self.step(t_next - self.clock.time_s)?;
            let row = self.series_row();
            series.write_row(&row)?;
            self.series_rows += 1;
            self.report_row(n);
            if let Some(fluid) = self.fluid.as_mut() {
                fluid.probes.flush(out)?;
            }
            // A steady fluid stops at convergence (its last row is the converged state).
            let last = k == n || self.fluid.as_ref().is_some_and(FluidScene::converged);
            let sections = match self.fluid.as_mut() {
                Some(fluid) => fluid.write_sections_if_due(&out.path, last)?,
                None => Vec::new(),
            };
            self.publish(sinks, wall, &mut protector_announced, last, sections);
            if checkpoint_rows > 0 && (last || k % checkpoint_rows == 0) {
                self.write_checkpoint(out)?;
            }
            if last {
                break;
            }
        }
        if let Some(fluid) = &self.fluid {
            fluid.check_steady()?;
        }
        self.write_end_state(out)
    }

    /// The outputs of the end state: a DEM scene's `particles.csv` and `crossings.csv`.
    fn write_end_state(&self, out: &crate::io::OutputDir) -> Result<(), SimError> {
        if let Some(dem) = &self.dem {
            crate::io::bed::write_bed_csv(&out.file("particles.csv"), &dem.bed()).map_err(|e| SimError::Dem(e.to_string()))?;
            crate::observe::write_crossings_csv(&out.file("crossings.csv"), &dem.outlet).map_err(SimError::Dem)?;
        }
        Ok(())
    }

    /// A run that stopped early: the pending events, `run_stopped` and `run_finished`, in a last
    /// frame of the last time computed (no scalars: those went out with its row).
    fn publish_stop(&mut self, sinks: &mut crate::io::sinks::SinkSet, wall: std::time::Instant, reason: &'static str) {
        use crate::io::sinks::{Event, Frame};
        let mut frame = Frame::new(self.clock.time_s, self.clock.step, wall.elapsed().as_secs_f64());
        frame.events = std::mem::take(&mut self.pending_events);
        frame.events.push(Event::RunStopped { time_s: self.clock.time_s, step: self.clock.step, reason });
        frame.events.push(Event::RunFinished { time_s: self.clock.time_s, step: self.clock.step });
        if !sinks.is_empty() {
            sinks.offer(frame);
        }
    }

    /// Stage 8: the frame of the current state handed to the sinks (never waits on a network).
    fn publish(
        &mut self,
        sinks: &mut crate::io::sinks::SinkSet,
        wall: std::time::Instant,
        protector_announced: &mut bool,
        last: bool,
        section_images: Vec<std::path::PathBuf>,
    ) {
        use crate::io::sinks::{Event, Frame, InputLag, Quantity};
        let drive_events = std::mem::take(&mut self.pending_events);
        if sinks.is_empty() {
            return;
        }
        let started = std::time::Instant::now();
        let mut frame = Frame::new(self.clock.time_s, self.clock.step, wall.elapsed().as_secs_f64())
            .with_scalar(Quantity::PressureDrop, self.state.pressure_drop_pa)
            .with_scalar(Quantity::FlowRate, self.state.flow_rate_m3_s)
            .with_scalar(Quantity::InhaledVolume, self.observed.inhaled_volume_m3);
        if let Some(dem) = &self.dem {
            frame = frame
                .with_scalar(Quantity::OutletMassFlow, dem.outlet.last_interval.mass_flow_kg_s)
                .with_scalar(Quantity::EmittedMass, dem.outlet.totals.emitted_mass_kg);
            if sinks.wants_particles(self.clock.time_s) {
                frame.particles = Some(std::sync::Arc::new(crate::io::sinks::ParticleStates::from_set(&dem.state.particles)));
            }
        }
        if let (Some(time_s), false) = (self.state.dose_protector_opened_s, *protector_announced) {
            frame.events.push(Event::DoseProtectorOpened { time_s });
            *protector_announced = true;
        }
        frame.events.extend(drive_events);
        frame.input = self.live.as_ref().map(|l| InputLag { lag_s: l.lag().lag_s, wall_lag_s: l.lag().wall_lag_s });
        frame.section_images = section_images;
        if last {
            frame.events.push(Event::RunFinished { time_s: self.clock.time_s, step: self.clock.step });
        }
        sinks.offer(frame);
        self.timers.add(Stage::Publish, started.elapsed().as_secs_f64());
    }
}

/// Finite numbers as JSON numbers, anything else as null (summary.json never holds NaN).
fn number(v: f64) -> serde_json::Value {
    if v.is_finite() { v.into() } else { serde_json::Value::Null }
}

/// The DEM keys of summary.json: the bed report of the bed handed to the run, the setup (insertion,
/// settling), the time-step limits and the run's throughput.
fn dem_summary(dem: &DemScene, s: &mut crate::io::Summary) {
    let b = &dem.setup.bed;
    let ts = &dem.setup.time_step;
    s.set("bed_particles", b.particles as u64);
    s.set("bed_mass_mg", b.mass_kg * 1e6);
    s.set("bed_height_mm", b.fill_height_m * 1e3);
    s.set("bed_solid_fraction", number(b.solid_fraction_below_fill_height));
    s.set("bed_solid_fraction_core", b.solid_fraction_core.map_or(serde_json::Value::Null, number));
    s.set("bed_max_overlap_over_diameter", b.max_overlap_over_diameter);
    s.set("bed_coordination_number", b.coordination_number);
    s.set("dem_inserted_particles", dem.setup.inserted as u64);
    s.set("dem_insertion_wall_time_s", dem.setup.insertion_wall_time_s);
    s.set("dem_dt_s", ts.dt_s);
    s.set("dem_dt_source", ts.source);
    s.set("dem_rayleigh_time_s", ts.rayleigh_time_s);
    s.set("dem_hertz_time_s", ts.hertz_time_s);
    s.set("dem_wall_sdf", if dem.setup.wall_sample_spacing_m.is_some() { "sampled" } else { "exact" });
    s.set("dem_wall_sample_spacing_um", dem.setup.wall_sample_spacing_m.map_or(serde_json::Value::Null, |h| ((h * 1e12).round() / 1e6).into()));
    s.set("dem_wall_setup_wall_time_s", dem.setup.wall_setup_wall_time_s);
    match &dem.setup.settle {
        Some(r) => {
            let n = b.particles.max(1) as f64;
            s.set("settle_time_s", r.steps as f64 * ts.dt_s);
            s.set("settle_steps", r.steps);
            // Translational, as the criterion (dem::settle).
            s.set("settle_kinetic_energy_j", r.kinetic_energy_j);
            s.set("settle_threshold_j", r.threshold_j);
            s.set("settle_wall_time_s", dem.setup.settle_wall_time_s);
            let rate = if dem.setup.settle_wall_time_s > 0.0 { r.steps as f64 * n / dem.setup.settle_wall_time_s } else { 0.0 };
            s.set("settle_particle_steps_per_second", rate);
        }
        None => {
            for k in ["settle_time_s", "settle_steps", "settle_kinetic_energy_j", "settle_threshold_j"] {
                s.set(k, serde_json::Value::Null);
            }
        }
    }
    s.set("final_kinetic_energy_j", dem.state.particles.kinetic_energy());
    s.set("final_particles", dem.state.particles.len() as u64);
    crate::observe::summarise_outlet(&dem.outlet, b.mass_kg, s);
    s.set("dem_run_wall_time_s", dem.run_wall_time_s);
    let rate = if dem.run_wall_time_s > 0.0 { dem.run_particle_steps as f64 / dem.run_wall_time_s } else { 0.0 };
    s.set("dem_run_particle_steps_per_second", rate);
}
