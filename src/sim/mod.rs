//! The simulation step as a list of named stages (DESIGN.md §3).
//!
//! A scene switches off what it does not need; the [`Schedule`] of a case lists the stages it
//! needs, in step order. Every stage exists in every build; a sink a build lacks (ROS 2, rerun)
//! is refused by name before anything is computed (`SinkSet::from_case`).

pub mod build;
pub mod checkpoint;
pub mod dem_scene;
pub mod dem_walls;
pub mod fluid_scene;
pub mod fluid_probes;
pub(crate) mod fluid_sections;
mod run;
mod step;
pub mod tracer_scene;

use std::fmt;
use std::sync::atomic::{AtomicBool, Ordering};

use crate::case::{Case, CouplingMode};
pub use dem_scene::{DemInterval, DemScene, DemSetup};
pub use dem_walls::DeviceWalls;
pub use fluid_scene::{FluidObservation, FluidScene};
pub use tracer_scene::TracerScene;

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
}

impl fmt::Display for Stage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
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
    /// The device cannot be built or voxelised (the message names the key or file).
    #[error("geometry: {0}")]
    Geometry(String),
    /// A fluid failure: set-up (grid, patches, fidelity) or a step (a non-finite field: the
    /// message names the field, the cell and its position, and the time; a steady run that did
    /// not converge).
    #[error("fluid: {0}")]
    Fluid(String),
    /// A failure of the fluid-particle exchange (a non-finite force, naming the particle).
    #[error("coupling: {0}")]
    Coupling(String),
    /// A failure of the fines' stage (release, step).
    #[error("tracers: {0}")]
    Tracers(String),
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

/// What the coupled scene observes of its carriers between rows (`observe::carriers`).
#[derive(Debug, Clone, Default)]
struct CarrierObservations {
    /// Sums over the interval's fluid steps of the eq. (3) averages (slip speed, k), and the
    /// number of steps with carriers.
    slip_sum_m_s: f64,
    k_sum_m2_s2: f64,
    steps: u64,
    /// Largest solid fraction of a cell in the interval.
    max_solid_fraction: f64,
    profile: crate::observe::carriers::SpeedProfile,
}

impl CarrierObservations {
    /// After the coupling to particles of a fluid step: the eq. (3) averages from the air
    /// velocity each carrier sees (`Exchange::particles`, the same order as `particles`) and k at
    /// its centre, and the step's largest solid fraction.
    fn record_step(&mut self, exchange: &crate::coupling::Exchange, fluid: &FluidScene, particles: &crate::dem::ParticleSet) {
        use crate::tracers::FlowField;
        self.max_solid_fraction = self.max_solid_fraction.max(exchange.report().max_solid_fraction);
        let flow = crate::tracers::GridFlow { domain: fluid.solver.domain(), state: &fluid.state, turbulence: fluid.turbulence.as_ref().map(|t| &t.state) };
        let seen = exchange.particles();
        if seen.len() != particles.len() {
            return;
        }
        if let Some((slip, k)) = crate::observe::carriers::solid_weighted_averages(particles, |i| seen[i].fluid_velocity_m_s, |x| flow.k_omega(x).0) {
            self.slip_sum_m_s += slip;
            self.k_sum_m2_s2 += k;
            self.steps += 1;
        }
    }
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
/// The stages of its [`Schedule`] (every one exists in this build; [`Simulation::new`] would
/// refuse one that did not): the drive-only scene (the lumped device model dp = (R Q)^2
/// (+ I dQ/dt)), the DEM-only scene ([`DemScene`]), the fluid-only scene ([`FluidScene`]) and the
/// coupled scene (the fluid with carriers and fines, [`crate::coupling::Exchange`],
/// [`TracerScene`]), all stepped by [`Simulation::step`].
pub struct Simulation {
    case: Case,
    base_dir: std::path::PathBuf,
    schedule: Schedule,
    drive: crate::profile::Drive,
    /// The device the fluid, the carriers and the fines move in (none for the lumped model).
    device: Option<std::sync::Arc<crate::geometry::Device>>,
    /// The carriers, once [`Simulation::run`] has built their bed.
    pub dem: Option<DemScene>,
    /// The air flow, built by [`Simulation::new`].
    pub fluid: Option<FluidScene>,
    /// The fines, released when the powder is exposed.
    pub tracers: Option<TracerScene>,
    /// The fluid-particle exchange of a coupled scene (`coupling::Exchange`).
    pub coupling: Option<crate::coupling::Exchange>,
    /// The coupled scene's carrier observations (`observe::carriers`).
    carrier_obs: CarrierObservations,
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
    /// Why a completed run ended: "end_time", "steady_converged", "dose_emitted", "trapped".
    end_reason: &'static str,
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
        let build::Built { drive, device, fluid } = build::build(case, base_dir, &schedule)?;
        let tracers = schedule.stages.contains(&Stage::Tracers).then(|| TracerScene::new(case));
        let coupling = match (&fluid, schedule.stages.contains(&Stage::CouplingToParticles)) {
            (Some(f), true) => {
                Some(crate::coupling::Exchange::new(f.solver.domain(), &case.coupling).map_err(|e| SimError::Coupling(e.to_string()))?)
            }
            _ => None,
        };
        let mut sim = Self {
            case: case.clone(),
            base_dir: base_dir.to_path_buf(),
            schedule,
            drive,
            device,
            dem: None,
            tracers,
            coupling,
            carrier_obs: CarrierObservations::default(),
            fluid,
            clock: Clock::default(),
            state: DriveState::default(),
            observed: Observed::default(),
            timers: StageTimers::default(),
            live: None,
            control: crate::io::live::Control::none(),
            pending_events: Vec::new(),
            stopped: None,
            end_reason: "end_time",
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

    /// The columns of a coupled scene: the paper's eq. (3) averages over the carriers (slip speed
    /// and k weighted by the solid fraction), means over the interval's fluid steps; the carrier
    /// mass left in the cup; the largest solid fraction of a cell in the interval
    /// (`observe::carriers`).
    pub const COUPLED_SERIES_COLUMNS: [&'static str; 4] =
        ["carrier_weighted_slip_m_s", "carrier_weighted_k_m2_s2", "cup_mass_kg", "max_solid_fraction"];

    /// Every column this scene writes.
    pub fn series_columns(&self) -> Vec<&'static str> {
        let mut c = Self::SERIES_COLUMNS.to_vec();
        if self.schedule.stages.contains(&Stage::Dem) {
            c.extend(Self::DEM_SERIES_COLUMNS);
        }
        if self.schedule.stages.contains(&Stage::Fluid) {
            c.extend(FluidScene::SERIES_COLUMNS);
        }
        if self.coupling.is_some() {
            c.extend(Self::COUPLED_SERIES_COLUMNS);
        }
        if self.tracers.is_some() {
            c.extend(TracerScene::SERIES_COLUMNS);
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
        if self.coupling.is_some() {
            let o = &mut self.carrier_obs;
            let mean = |sum: f64| if o.steps > 0 { sum / o.steps as f64 } else { 0.0 };
            let cup = self.dem.as_ref().map_or(0.0, |d| crate::observe::carriers::cup_mass_kg(&d.state.particles));
            row.extend([mean(o.slip_sum_m_s), mean(o.k_sum_m2_s2), cup, o.max_solid_fraction]);
            if let Some(dem) = &self.dem {
                o.profile.record(&dem.state.particles);
            }
            (o.slip_sum_m_s, o.k_sum_m2_s2, o.steps, o.max_solid_fraction) = (0.0, 0.0, 0, 0.0);
        }
        if let Some(tracers) = self.tracers.as_mut() {
            row.extend(tracers.series_row(self.clock.time_s));
        }
        row
    }

}
