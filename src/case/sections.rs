//! The case-file sections owned by the case module. `[geometry]` and `[drive]` belong to their
//! modules ([`crate::geometry::GeometryConfig`], [`crate::profile::DriveConfig`]); `[carriers]`
//! (the DEM scene) has its own file, [`super::carriers`].
//!
//! Every field documents its unit and default; units are in the key names. Material values are
//! the paper's Table 3 unless stated.

use serde::{Deserialize, Serialize};

use super::problems::{Problems, join};
use crate::fluid::{Limiter, Projection};

/// `[case]`: identity and clock of the run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CaseInfo {
    /// Name of the case, used for the default output folder and the stream keys. Required.
    pub name: String,
    /// Free text shown by `dpisim check`. Default: empty.
    #[serde(default)]
    pub description: String,
    /// Simulated time to reach, s. Default 1.4 (the paper's t_tot).
    #[serde(default = "default_end_time_s")]
    pub end_time_s: f64,
    /// The one seed of every random choice (cup filling, turbulent dispersion). Default 1.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// A scene of the air and its particles (carriers, fines or both) stops by itself, before
    /// `end_time_s`, once it no longer needs stepping: every carrier and fine has left the device (`end_reason =
    /// "dose_emitted"`), or none has left for `trapped_after_s` since the powder was exposed or
    /// since the last departure (`"trapped"`: those left rest or orbit in the device). Default true.
    #[serde(default = "default_true")]
    pub stop_when_done: bool,
    /// How long without a carrier or fine leaving counts as trapped, s. Default 0.1.
    #[serde(default = "default_trapped_after_s")]
    pub trapped_after_s: f64,
}

fn default_true() -> bool {
    true
}
fn default_trapped_after_s() -> f64 {
    0.1
}

fn default_end_time_s() -> f64 {
    1.4
}
fn default_seed() -> u64 {
    1
}

/// How the air flow is computed (DESIGN.md §3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Fidelity {
    /// Full unsteady RANS, the paper's model and the reference.
    Transient,
    /// Library of steady solutions interpolated at Q(t); 1-way coupled.
    QuasiSteady,
    /// Pseudo-time iteration to a steady state at the final drive value.
    Steady,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Turbulence {
    Laminar,
    /// Menter (2003) k-omega SST with automatic wall treatment.
    KOmegaSst,
}

/// Steady mode: what the pressure-drop window criterion compares (`fluid.steady_pressure_drop_criterion`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SteadyDpCriterion {
    /// The rows of the last window lie within the relative spread (max - min) / |mean|.
    Spread,
    /// Statistically steady: the means of the last two consecutive windows differ by at most the
    /// relative tolerance (for a flow that settles into an oscillation).
    WindowMeans,
}

impl SteadyDpCriterion {
    /// The case-file spelling.
    pub fn name(self) -> &'static str {
        match self {
            Self::Spread => "spread",
            Self::WindowMeans => "window_means",
        }
    }

    /// How many consecutive windows of rows the criterion compares.
    pub fn windows(self) -> f64 {
        match self {
            Self::Spread => 1.0,
            Self::WindowMeans => 2.0,
        }
    }
}

/// `[fluid]`: air properties and solver choices (paper §2.2.1, Table 3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FluidConfig {
    /// Solve the air flow at all. Default true; false gives a DEM-only scene.
    pub enabled: bool,
    /// `transient` | `quasi_steady` | `steady`. Default `transient`.
    pub fidelity: Fidelity,
    /// `k_omega_sst` | `laminar`. Default `k_omega_sst`.
    pub turbulence: Turbulence,
    /// Air density, kg/m^3. Default 1.16.
    pub density_kg_m3: f64,
    /// Dynamic viscosity, Pa s. Default 18.27e-6.
    pub viscosity_pa_s: f64,
    /// Speed of sound for the Mach-number check, m/s. Default 343.
    pub sound_speed_m_s: f64,
    /// Largest advective Courant number of the adaptive step. Default 0.5 (the paper's Co).
    pub courant_max: f64,
    /// Cap on the fluid step, s. Default 2e-6 (the paper's dt_CFD).
    pub dt_max_s: f64,
    /// Face reconstruction of the momentum advection: `van_leer` (default) | `koren` (bounded,
    /// third order where smooth) | `quick` (unbounded: it keeps its order at a vortex's core,
    /// where the bounded ones fall to first order; Courant number below 0.8; `fluid::Limiter`).
    pub limiter: Limiter,
    /// Where Heun's step projects: `each_stage` (default; two pressure solves per step) |
    /// `final` (after the corrector only, one solve: the same steady state for less work, a
    /// larger time error in transients; `fluid::Projection`, measured in VALIDATION.md).
    pub projection: Projection,
    /// Relative residual at which the pressure Poisson solve stops. Default 1e-6.
    pub pressure_tolerance: f64,
    /// Turbulence intensity of air entering the inlets, fraction. Default 0.05 (assumption).
    pub inlet_turbulence_intensity: f64,
    /// Turbulence length scale at the inlets, mm. Default 0.1 (~7% of the 1.5 mm inlet width).
    pub inlet_length_scale_mm: f64,
    /// Steady mode: converged when the relative rate of change of the velocity field,
    /// max|du/dt| / max|u|, falls below this, 1/s; `case.end_time_s` is then the pseudo-time
    /// limit. Default 1 (the fastest-changing face moves by 1e-3 of the peak speed per ms).
    pub steady_tolerance_per_s: f64,
    /// Steady mode: relative residual of the pressure solve in each pseudo-time step. Default
    /// 1e-3 (looser than `pressure_tolerance`: the projection errors of the pseudo-time path
    /// do not survive in the converged state; measured in VALIDATION.md).
    pub steady_pressure_tolerance: f64,
    /// Steady mode, a second stop criterion: converged also when the measured pressure drop
    /// stays within `steady_pressure_drop_tolerance` (relative spread (max - min) / |mean|) over
    /// the last `steady_pressure_drop_window_s` of pseudo-time (sampled at each output row);
    /// the reported steady drop is then the window's mean. For flows with a slowly wandering
    /// vortex whose max-norm residual stalls above `steady_tolerance_per_s` while the drop has
    /// settled. Default 0 (off: the residual criterion alone). Flow driving only: under a
    /// pressure drive the drop is prescribed, so the case is refused.
    pub steady_pressure_drop_window_s: f64,
    /// Relative spread of the pressure drop over the window (`spread`), or relative difference of
    /// two consecutive window means (`window_means`), that counts as steady. Default 0.01.
    pub steady_pressure_drop_tolerance: f64,
    /// `spread` | `window_means`: see [`SteadyDpCriterion`]. Default `spread`.
    pub steady_pressure_drop_criterion: SteadyDpCriterion,
    /// Amplitude of a smooth, deterministic, asymmetric velocity perturbation added to the
    /// state at rest, m/s (`FluidSolver::add_perturbation`). It seeds the instability that takes
    /// a symmetric device out of an unstable symmetric state, which from round-off alone takes
    /// tens of ms of pseudo-time. Default 0 (none).
    pub initial_perturbation_m_s: f64,
}

impl Default for FluidConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            fidelity: Fidelity::Transient,
            turbulence: Turbulence::KOmegaSst,
            density_kg_m3: 1.16,
            viscosity_pa_s: 18.27e-6,
            sound_speed_m_s: 343.0,
            courant_max: 0.5,
            dt_max_s: 2e-6,
            limiter: Limiter::VanLeer,
            projection: Projection::EachStage,
            pressure_tolerance: 1e-6,
            inlet_turbulence_intensity: 0.05,
            inlet_length_scale_mm: 0.1,
            steady_tolerance_per_s: 1.0,
            steady_pressure_tolerance: 1e-3,
            steady_pressure_drop_window_s: 0.0,
            steady_pressure_drop_tolerance: 0.01,
            steady_pressure_drop_criterion: SteadyDpCriterion::Spread,
            initial_perturbation_m_s: 0.0,
        }
    }
}

impl FluidConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        p.positive(at, "density_kg_m3", self.density_kg_m3);
        p.positive(at, "viscosity_pa_s", self.viscosity_pa_s);
        p.positive(at, "sound_speed_m_s", self.sound_speed_m_s);
        p.in_range(at, "courant_max", self.courant_max, 1e-3, 1.0);
        p.positive(at, "dt_max_s", self.dt_max_s);
        p.in_range(at, "pressure_tolerance", self.pressure_tolerance, 1e-14, 1e-2);
        p.in_range(at, "inlet_turbulence_intensity", self.inlet_turbulence_intensity, 0.0, 1.0);
        p.positive(at, "inlet_length_scale_mm", self.inlet_length_scale_mm);
        p.positive(at, "steady_tolerance_per_s", self.steady_tolerance_per_s);
        p.in_range(at, "steady_pressure_tolerance", self.steady_pressure_tolerance, 1e-14, 0.1);
        p.non_negative(at, "steady_pressure_drop_window_s", self.steady_pressure_drop_window_s);
        p.in_range(at, "steady_pressure_drop_tolerance", self.steady_pressure_drop_tolerance, 1e-9, 0.5);
        p.non_negative(at, "initial_perturbation_m_s", self.initial_perturbation_m_s);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CouplingMode {
    /// Particles feel the fluid and the fluid feels them (the paper's model A, 4-way).
    FourWay,
    /// Particles feel the fluid only.
    OneWay,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DragModel {
    DiFelice,
    Gidaspow,
    KochHill,
    SchillerNaumann,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum LiftModel {
    None,
    /// Saffman shear lift with Mei's correction.
    SaffmanMei,
}

/// `[coupling]`: fluid-particle exchange (paper §2.2.3).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CouplingConfig {
    /// `four_way` | `one_way`. Default `four_way`.
    pub mode: CouplingMode,
    /// `di_felice` | `gidaspow` | `koch_hill` | `schiller_naumann`. Default `di_felice`.
    pub drag: DragModel,
    /// `none` | `saffman_mei`. Default `none` (the paper found its effect negligible).
    pub lift: LiftModel,
    /// Magnus (rotation) lift, which the paper's software lacked. Default false.
    pub magnus_lift: bool,
    /// Pressure-gradient force on particles. Default true.
    pub pressure_gradient_force: bool,
    /// Viscous (stress divergence) force on particles. Default true.
    pub viscous_force: bool,
    /// Length of the diffusive smoothing of exchange fields, um. Default 240 (the paper's l_s).
    pub smoothing_length_um: f64,
}

impl Default for CouplingConfig {
    fn default() -> Self {
        Self {
            mode: CouplingMode::FourWay,
            drag: DragModel::DiFelice,
            lift: LiftModel::None,
            magnus_lift: false,
            pressure_gradient_force: true,
            viscous_force: true,
            smoothing_length_um: 240.0,
        }
    }
}

impl CouplingConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        p.non_negative(at, "smoothing_length_um", self.smoothing_length_um);
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Dispersion {
    None,
    /// Gosman-Ioannides eddy interaction from k and omega.
    GosmanIoannides,
}

/// `[fines]`: fine API particles as one-way tracers (paper §2.2.4). They are released in the cup
/// when the powder is exposed: at t = 0 without a dose protector, at its opening otherwise.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FinesConfig {
    /// Track fines at all. Default true.
    pub enabled: bool,
    /// Number of tracers. Default 1000.
    pub count: u32,
    /// Tracer diameter, um. Default 3.
    pub diameter_um: f64,
    /// Tracer density, kg/m^3. Default 1525 (lactose surrogate).
    pub density_kg_m3: f64,
    /// Wall restitution. Default 0.05 (the paper: e < 0.15 matches the measured emission).
    pub restitution: f64,
    /// Wall sliding friction. Default 0.5.
    pub sliding_friction: f64,
    /// Tracer step, s. Default 5e-6 (the paper's dt_LT).
    pub dt_s: f64,
    /// `gosman_ioannides` | `none`. Default `gosman_ioannides`.
    pub dispersion: Dispersion,
}

impl Default for FinesConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            count: 1000,
            diameter_um: 3.0,
            density_kg_m3: 1525.0,
            restitution: 0.05,
            sliding_friction: 0.5,
            dt_s: 5e-6,
            dispersion: Dispersion::GosmanIoannides,
        }
    }
}

impl FinesConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        if self.enabled && self.count == 0 {
            p.push(join(at, "count"), "an integer >= 1 when fines are enabled", 0);
        }
        p.positive(at, "diameter_um", self.diameter_um);
        p.positive(at, "density_kg_m3", self.density_kg_m3);
        p.in_range(at, "restitution", self.restitution, 0.0, 1.0);
        p.in_range(at, "sliding_friction", self.sliding_friction, 0.0, 10.0);
        p.positive(at, "dt_s", self.dt_s);
    }
}

/// `[dose_protector]`: the NEXThaler's breath-actuated cover of the cup.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DoseProtectorConfig {
    /// Cover the cup until the trigger pressure drop is reached. Default true.
    pub enabled: bool,
    /// Inlet-outlet pressure drop at which it retracts, Pa. Default 2000.
    pub trigger_pressure_drop_pa: f64,
}

impl Default for DoseProtectorConfig {
    fn default() -> Self {
        Self { enabled: true, trigger_pressure_drop_pa: 2000.0 }
    }
}

impl DoseProtectorConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        p.positive(at, "trigger_pressure_drop_pa", self.trigger_pressure_drop_pa);
    }
}

/// `[output]`: what a run writes into its folder (DESIGN.md §6).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct OutputConfig {
    /// Output folder; empty means `out/<case.name>`. `dpisim run --out` overrides it. Default "".
    pub dir: String,
    /// Interval of the series.csv rows, s. Default 1e-3.
    pub interval_s: f64,
    /// Interval of the mid-plane section PNG/VTK snapshots, s; 0 disables them. Default 5e-3.
    pub section_interval_s: f64,
    /// Fluid probe points `[[x, y, z], ...]`, mm (device coordinates, as `dpisim geometry
    /// --png` shows them): the velocity after every fluid step in `probes.csv` (columns
    /// `probe<i>_u_x_m_s`, ..., `probe<i>_speed_m_s`, `i` the index here) and its spectrum in
    /// `probe_spectra.csv` (sim::fluid_probes). Each must lie in the domain box and in the fluid,
    /// not in a wall. Default [] (no probes, neither file written).
    pub probes_mm: Vec<[f64; 3]>,
    /// Interval of the checkpoints, s of simulated time, rounded to whole `interval_s`:
    /// `checkpoint.bin` in the output folder, replaced at each one, at the end and at a stop, from
    /// which `dpisim run --resume` continues the run bitwise as if it had not stopped
    /// (`sim::checkpoint`). Drive-only and fluid-only scenes. 0 disables them. Default 0.
    pub checkpoint_interval_s: f64,
    /// `[output.rerun]`: the rerun recording `run.rrd` (off by default).
    pub rerun: super::rerun::RerunConfig,
    pub mcap: McapConfig,
}

impl Default for OutputConfig {
    fn default() -> Self {
        Self {
            dir: String::new(),
            interval_s: 1e-3,
            section_interval_s: 5e-3,
            probes_mm: Vec::new(),
            checkpoint_interval_s: 0.0,
            rerun: Default::default(),
            mcap: McapConfig::default(),
        }
    }
}

/// `[output.mcap]`: the MCAP recording `run.mcap` of the ROS 2 topics (rosbag2 storage profile;
/// every frame, particle clouds at most `stream.particle_rate_hz`; `dpisim replay` reads it).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct McapConfig {
    /// Record `run.mcap` in the output folder. Default false.
    pub enabled: bool,
}

impl OutputConfig {
    pub fn validate(&self, at: &str, end_time_s: f64, p: &mut Problems) {
        p.positive(at, "interval_s", self.interval_s);
        if self.interval_s.is_finite() && self.interval_s > end_time_s {
            p.push(join(at, "interval_s"), format!("a value <= case.end_time_s = {end_time_s}"), self.interval_s);
        }
        p.non_negative(at, "section_interval_s", self.section_interval_s);
        p.non_negative(at, "checkpoint_interval_s", self.checkpoint_interval_s);
        if self.checkpoint_interval_s > 0.0 && self.checkpoint_interval_s < self.interval_s {
            p.push(join(at, "checkpoint_interval_s"), format!("0 (off) or at least output.interval_s = {}", self.interval_s), self.checkpoint_interval_s);
        }
        for (i, probe) in self.probes_mm.iter().enumerate() {
            if probe.iter().any(|v| !v.is_finite()) {
                p.push(format!("{}[{i}]", join(at, "probes_mm")), "a point [x, y, z] of finite values (mm)", format!("{probe:?}"));
            }
        }
        self.rerun.validate(&join(at, "rerun"), p);
    }

    /// The probes against the device (`dpisim check` and the fluid scene's set-up): each point
    /// inside the domain box and not in a wall, else a problem naming `output.probes_mm[i]`.
    pub fn validate_probes(&self, at: &str, device: &crate::geometry::Device, p: &mut Problems) {
        let b = &device.domain;
        let mm = |v: f64| v * 1e3;
        for (i, probe) in self.probes_mm.iter().enumerate() {
            if probe.iter().any(|v| !v.is_finite()) {
                continue; // reported by `validate`
            }
            let x = crate::Vec3::new(probe[0], probe[1], probe[2]) * 1e-3;
            let key = format!("{}[{i}]", join(at, "probes_mm"));
            let inside = (0..3).all(|d| x[d] >= b.min[d] && x[d] <= b.max[d]);
            if !inside {
                let expected = format!(
                    "a point inside the domain box [{:.3}, {:.3}] x [{:.3}, {:.3}] x [{:.3}, {:.3}] mm",
                    mm(b.min.x), mm(b.max.x), mm(b.min.y), mm(b.max.y), mm(b.min.z), mm(b.max.z)
                );
                p.push(key, expected, format!("{probe:?} (outside)"));
            } else if device.body.wall_distance(&x) <= 0.0 {
                let depth = -device.body.wall_distance(&x) * 1e3;
                p.push(key, "a point in the fluid", format!("{probe:?}, in a wall ({depth:.3} mm deep)"));
            }
        }
    }
}

/// `[stream.zenoh]`: publication on zenoh (DESIGN.md §7).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ZenohConfig {
    /// Publish on zenoh. Default false.
    pub enabled: bool,
    /// Endpoints to listen on. Default ["tcp/127.0.0.1:0"] (loopback, any free port).
    pub listen: Vec<String>,
    /// Endpoints to connect to (e.g. a router for remote monitoring). Default [].
    pub connect: Vec<String>,
    /// Multicast scouting. Default false (never leaves the machine unasked).
    pub multicast_scouting: bool,
    /// Kernel send buffer of each TCP link (SO_SNDBUF), bytes; 0: the system's (autotuned to
    /// megabytes). Default 65536. It bounds how far a slow subscriber falls behind: beyond it the
    /// samples sent with congestion control `Drop` are dropped at the source instead of queued
    /// (measured on loopback, 2 cores at load 8, a Python subscriber of a 1e-5 s output
    /// interval: 0.2 s behind with 65536, 1.4-1.9 s with the system's).
    pub send_buffer_bytes: u32,
    /// Before closing a session with peers connected, wait this long, s (its links still
    /// reading). Default 0.5. Zenoh stops reading a link before it closes it; a peer's keep-alive
    /// arriving then makes Linux reset the connection, which discards whatever the peer had not
    /// yet read (the last events included). The wait lets a subscriber that is behind by less
    /// than it read the tail first.
    pub close_linger_s: f64,
}

impl Default for ZenohConfig {
    fn default() -> Self {
        Self {
            enabled: false,
            listen: vec!["tcp/127.0.0.1:0".into()],
            connect: vec![],
            multicast_scouting: false,
            send_buffer_bytes: 65536,
            close_linger_s: 0.5,
        }
    }
}

/// `[stream.ros2]`: publication on ROS 2 over DDS (node `/dpisim/sim`, topics `/dpisim/...`;
/// io::sinks::ros2).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Ros2Config {
    /// Publish on ROS 2 (DDS). Default false.
    pub enabled: bool,
    /// DDS domain id (ROS_DOMAIN_ID). Default 0.
    pub domain_id: u16,
    /// Restrict the participant to 127.0.0.1 (no multicast, discovery on the loopback
    /// interface only). Default true: set false to reach ROS 2 nodes on other machines.
    pub loopback_only: bool,
    /// Rate of `/dpisim/particles` clouds, Hz of simulated time. Default: `stream.particle_rate_hz`.
    pub particle_rate_hz: Option<f64>,
    /// Before the first frame, wait up to this long for a subscriber on every dpisim topic, s
    /// (the run then starts at once). Default 0: do not wait.
    pub wait_for_subscribers_s: f64,
}

impl Default for Ros2Config {
    fn default() -> Self {
        Self { enabled: false, domain_id: 0, loopback_only: true, particle_rate_hz: None, wait_for_subscribers_s: 0.0 }
    }
}

/// `[stream]`: live topics. Keys live under `dpisim/<run_name>/`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct StreamConfig {
    /// Run name in the topic keys; empty means `case.name`. Default "".
    pub run_name: String,
    /// Rate of particle-state frames, Hz of simulated time. Default 1000.
    pub particle_rate_hz: f64,
    /// With `zenoh.enabled`: also publish the ROS 2 topics on the rmw_zenoh key layout
    /// (`<stream.ros2.domain_id>/dpisim/...`, io::sinks::rmw_zenoh). Default true.
    pub rmw_zenoh: bool,
    pub zenoh: ZenohConfig,
    pub ros2: Ros2Config,
}

impl Default for StreamConfig {
    fn default() -> Self {
        Self {
            run_name: String::new(),
            particle_rate_hz: 1000.0,
            rmw_zenoh: true,
            zenoh: ZenohConfig::default(),
            ros2: Ros2Config::default(),
        }
    }
}

impl StreamConfig {
    pub fn validate(&self, at: &str, p: &mut Problems) {
        p.positive(at, "particle_rate_hz", self.particle_rate_hz);
        if self.ros2.domain_id > 232 {
            p.push(join(at, "ros2.domain_id"), "a DDS domain id in [0, 232]", self.ros2.domain_id);
        }
        if let Some(rate) = self.ros2.particle_rate_hz {
            p.positive(at, "ros2.particle_rate_hz", rate);
        }
        p.non_negative(at, "ros2.wait_for_subscribers_s", self.ros2.wait_for_subscribers_s);
        p.non_negative(at, "zenoh.close_linger_s", self.zenoh.close_linger_s);
    }
}
