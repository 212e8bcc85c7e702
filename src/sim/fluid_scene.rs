//! The fluid-only scene (`Drive`, `Fluid`, `Observe`: carriers and fines off): the air flow
//! through the case's device, driven as the case says, through the normal `dpisim run`.
//!
//! ## Set-up
//! - Grid: the device (`[geometry]`) voxelised at `geometry.cell_size_mm`, mapped onto the fluid
//!   grid by `FluidDomain::from_voxels` (inlets and outlets on the box faces; an STL device's
//!   embedded patches are refused there, naming the patch).
//! - Drive (`drive.mode`), per DESIGN.md §4 and the paper's Table 1:
//!   - `pressure` (the paper's default): every inlet at ambient pressure (0 Pa), every outlet at
//!     `-dp(t)` from the profile, evaluated at the end of each fluid step;
//!   - `flow`: inlets at ambient, the outlet faces carry the uniform outflow speed `Q(t) / A_out`
//!     (`A_out` the open area of the outlet patches): the measured flow rate is `Q(t)` to
//!     round-off and the pressure drop develops. The value of a step is `Q(t^n)`, its start (a
//!     lag of one step, `dt dQ/dt`, ~1e-5 of Q on the paper's ramps). The tangential velocity at
//!     the outlet faces is zero (a velocity patch is a porous no-slip plate): the outlet lies on
//!     the plenum's far side, where the swirl it damps no longer acts on the device.
//! - Turbulence (`fluid.turbulence`): `k_omega_sst` (`fluid::KOmegaSst`, updated after each fluid
//!   step with its dt, its eddy viscosity handed to the solver) or `laminar`. Initial k and omega
//!   uniform from the inlet intensity I and length scale L (the paper's Table 2 kind of estimate):
//!   `k = 1.5 (I U)^2`, `omega = sqrt(k) / (C_mu^(1/4) L)`, `U` the drive's inlet speed scale
//!   at `case.end_time_s` (below).
//! - Time step: the solver's adaptive step (CFL `fluid.courant_max`, viscous limit), capped by
//!   `fluid.dt_max_s` and by `courant_max h / U(t)`, with `U(t)` the drive's speed scale:
//!   `sqrt(2 dp / rho)` (Bernoulli) under pressure driving, `Q / A_in` (the mean inlet speed)
//!   under flow driving, at the end of the output interval being stepped. From rest the advective
//!   limit is infinite, and without this cap the first step would take `dt_max_s` and impulse the
//!   flow to absurd speeds. Steps are evened out to land on each output time.
//! - Fidelity (`fluid.fidelity`): `transient` from rest to `case.end_time_s`; `steady`: the drive
//!   held at its value at `case.end_time_s`, the same step as pseudo-time with the pressure solve
//!   at `fluid.steady_pressure_tolerance`, stopped when the residual
//!   `max|u^{n+1} - u^n| / (dt max|u|)` (1/s) falls below `fluid.steady_tolerance_per_s`;
//!   `case.end_time_s` is the pseudo-time limit, and a run that has not converged by then fails,
//!   naming the residual. With `fluid.steady_pressure_drop_window_s` > 0 a second criterion
//!   also stops it: the measured pressure drop (sampled at each output row) has stayed within
//!   the relative spread `fluid.steady_pressure_drop_tolerance` over the last window of
//!   pseudo-time, or, with `fluid.steady_pressure_drop_criterion = "window_means"` (a flow
//!   that settles into an oscillation), the means of the last two consecutive windows differ by
//!   at most that tolerance; the steady drop reported is then the last window's mean
//!   (summary.json names the criterion that stopped the run, and the window's min and max).
//!   `quasi_steady` is refused (not built yet).
//! - Seed (`fluid.initial_perturbation_m_s` > 0): the state at rest plus
//!   `FluidSolver::add_perturbation`, a smooth field of that amplitude that no mirror of the box
//!   maps onto itself. Without it a symmetric device leaves an unstable symmetric state only once
//!   round-off has grown into the mode that breaks the symmetry (on the test rig at 40 L/min,
//!   after ~50 ms of pseudo-time: VALIDATION.md).
//!
//! ## Diagnostics (one series.csv row per output interval; see `SERIES_COLUMNS`)
//! Pressure drop as the paper measures it: the area-averaged pressure on the inlet patches minus
//! that on the outlet patches (a prescribed value on a pressure patch, the cell pressure
//! extrapolated to the face otherwise); flow rate: the volume flux out through the outlet
//! patches. Max velocity: the largest cell-centre speed over the cells whose centre is in the
//! fluid; Mach number that over `fluid.sound_speed_m_s` (a warning is printed, and kept in
//! summary.json, above 0.3, where the incompressible model stops holding). y+ at the wall cells
//! (centre within one cell of the wall): `y u_tau / nu`, `u_tau` from Spalding's law at the
//! cell-centre speed (the SST wall function's own estimate; the same formula for laminar runs).
//! k: the fluid-volume average over the device (0 when laminar).
//!
//! Probes (`output.probes_mm`, `sim::fluid_probes`): the velocity at each point after every
//! fluid step into `probes.csv` (flushed with each series.csv row), its amplitude spectra into
//! `probe_spectra.csv` at the end of the run (also a stopped or failed one), the dominant
//! frequency of the speed per probe in summary.json. Sections: PNG and VTK (`sim::fluid_sections`).
//!
//! NaN policy: every fluid step checks its fields; the first non-finite value stops the run
//! with the field, the cell (index and x, y, z in mm) and the time. No row holding it is written.

use std::path::{Path, PathBuf};

use crate::case::{Case, Fidelity, SteadyDpCriterion, Turbulence};
use crate::fluid::from_voxels::OpenBoundaries;
use crate::fluid::{
    FluidDomain, FluidError, FluidParams, FluidSolver, FluidState, KOmegaSst, PatchBc, PoissonParams, Side, SstConstants,
    StepInfo, TurbulenceState,
};
use crate::geometry::PatchKind;
use crate::profile::{Drive, DriveMode};
use crate::Vec3;

use super::SimError;
use super::fluid_probes::ProbeSet;

/// C_mu^(1/4) of the k-omega relation omega = sqrt(k) / (C_mu^(1/4) L).
const CMU_QUARTER: f64 = 0.547_722_557_505_166; // 0.09^0.25

/// Mach number above which the incompressible model stops holding.
pub const MACH_WARNING: f64 = 0.3;

/// An inlet or outlet patch of the fluid domain: its id and open area (m^2).
#[derive(Debug, Clone)]
struct OpenPatch {
    id: u16,
    name: String,
    area_m2: f64,
    /// The box sides it lies on.
    sides: Vec<Side>,
}

/// The k-omega SST model and its state.
pub struct SstModel {
    pub model: KOmegaSst,
    pub state: TurbulenceState,
}

/// What the observe stage measured on the fluid at one output time.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FluidObservation {
    pub time_s: f64,
    /// Area-averaged inlet minus outlet pressure, Pa.
    pub pressure_drop_pa: f64,
    /// Volume flux out through the outlets, m^3/s.
    pub flow_rate_m3_s: f64,
    /// Volume flux in through the inlets, m^3/s.
    pub inflow_m3_s: f64,
    pub max_velocity_m_s: f64,
    pub mach_number: f64,
    /// Advective Courant number and step of the last fluid step (0 before the first).
    pub courant: f64,
    pub dt_s: f64,
    pub y_plus_min: f64,
    pub y_plus_max: f64,
    /// Fluid-volume average of k over the device, m^2/s^2.
    pub mean_k_m2_s2: f64,
    /// Steady residual of the last step, 1/s.
    pub residual_per_s: f64,
}

/// The fluid of a fluid-only scene: solver, state, turbulence, drive and diagnostics.
pub struct FluidScene {
    pub solver: FluidSolver,
    pub state: FluidState,
    pub turbulence: Option<SstModel>,
    params: FluidParams,
    /// `fluid.dt_max_s`.
    dt_cap_s: f64,
    /// `fluid.initial_perturbation_m_s` (reported in summary.json).
    initial_perturbation_m_s: f64,
    mode: DriveMode,
    fidelity: Fidelity,
    /// Steady mode: the held drive value (Pa or m^3/s).
    held_value: Option<f64>,
    steady_tolerance_per_s: f64,
    /// Steady mode: the pressure-drop window criterion (0 = off), its tolerance and kind.
    steady_dp_window_s: f64,
    steady_dp_tolerance: f64,
    steady_dp_criterion: SteadyDpCriterion,
    /// (pseudo-time, pressure drop) of the output rows within the window (two windows for
    /// `window_means`).
    dp_history: std::collections::VecDeque<(f64, f64)>,
    /// Which criterion stopped a steady run: "residual" or "pressure_drop_window".
    pub converged_by: Option<&'static str>,
    /// Mean, min and max of the pressure drop over the window when that criterion stopped the run.
    pub dp_window_stats_pa: Option<(f64, f64, f64)>,
    inlets: Vec<OpenPatch>,
    outlets: Vec<OpenPatch>,
    /// The cap on the steps of the output interval being stepped (`begin_interval`).
    interval_cap_s: f64,
    sound_speed_m_s: f64,
    /// Cells whose centre is in the fluid, and their fluid fraction.
    fluid_cells: Vec<(u32, f64)>,
    /// Wall cells (centre within one cell of the wall) and their wall distance (m).
    wall_cells: Vec<(u32, f64)>,
    /// Mid-plane section planes (m) and the pipe axis through (x, z) of the planes.
    section_planes_m: Vec3,
    section_interval_s: f64,
    next_section_s: f64,
    pub sections_written: Vec<PathBuf>,
    /// The VTK files of the sections (not handed to the sinks, which take the PNGs).
    pub sections_vtk_written: Vec<PathBuf>,
    /// The probe points and their samples (`output.probes_mm`).
    pub probes: ProbeSet,
    pub steps: u64,
    pub pressure_iterations: u64,
    pub first_dt_s: Option<f64>,
    pub last_step: Option<StepInfo>,
    pub last_residual_per_s: f64,
    /// Pseudo-time at which the steady criterion was met.
    pub converged_at_s: Option<f64>,
    /// Wall time of the fluid steps (s).
    pub step_wall_time_s: f64,
    pub setup_wall_time_s: f64,
    pub last: FluidObservation,
    pub peak_max_velocity_m_s: f64,
    pub peak_mach_number: f64,
    /// First time the Mach number exceeded `MACH_WARNING`.
    pub mach_warning_at_s: Option<f64>,
}

/// What a fluid scene carries from one step to the next beyond its set-up (`sim::checkpoint`):
/// the fields, the eddy viscosity the solver holds, and the diagnostics that accumulate.
#[derive(serde::Serialize, serde::Deserialize)]
pub(crate) struct FluidCheckpoint {
    state: FluidState,
    /// k and omega, and the eddy viscosity of the last SST update (the next step's momentum
    /// terms take it from the solver; the update recomputes it from k, omega and the velocity).
    turbulence: Option<(TurbulenceState, Vec<f64>)>,
    dp_history: Vec<(f64, f64)>,
    converged_by: Option<String>,
    dp_window_stats_pa: Option<(f64, f64, f64)>,
    next_section_s: f64,
    sections_written: Vec<PathBuf>,
    sections_vtk_written: Vec<PathBuf>,
    probes: super::fluid_probes::ProbeSamples,
    steps: u64,
    pressure_iterations: u64,
    first_dt_s: Option<f64>,
    last_step: Option<StepInfo>,
    last_residual_per_s: f64,
    converged_at_s: Option<f64>,
    step_wall_time_s: f64,
    last: FluidObservation,
    peak_max_velocity_m_s: f64,
    peak_mach_number: f64,
    mach_warning_at_s: Option<f64>,
    /// Steady mode: the drive value held (the profile's at `case.end_time_s`), which a resumed
    /// run with another end time must hold too.
    held_value: Option<f64>,
}

fn fluid_error(e: FluidError, step: u64) -> SimError {
    match e {
        FluidError::NonFinite { field, index, position_m, time_s } => {
            SimError::Fluid(format!(
                "non-finite {field} at (i, j, k) = ({}, {}, {}), x = {:.3} mm, y = {:.3} mm, z = {:.3} mm, at t = {:.6e} s (fluid step {step}); \
                 the run stops here and no value of this step was written",
                index[0],
                index[1],
                index[2],
                position_m[0] * 1e3,
                position_m[1] * 1e3,
                position_m[2] * 1e3,
                time_s
            ))
        }
        other => SimError::Fluid(format!("{other} (fluid step {step})")),
    }
}

/// Patches of `kind` with their open area and the box sides they lie on.
fn open_patches(domain: &FluidDomain, voxels: &crate::geometry::Voxels, kind: PatchKind) -> Vec<OpenPatch> {
    let n = domain.n_cells;
    let h2 = domain.cell_size_m.powi(2);
    let mut out = Vec::new();
    for (id, p) in voxels.patches.iter().enumerate() {
        if p.kind != kind {
            continue;
        }
        let mut area = 0.0;
        let mut sides = Vec::new();
        for side in Side::ALL {
            let a = side.axis();
            let dims = domain.face_dims(a);
            let (t1, t2) = match a {
                0 => (1, 2),
                1 => (0, 2),
                _ => (0, 1),
            };
            let mut on_side = false;
            for c2 in 0..n[t2] {
                for c1 in 0..n[t1] {
                    let mut c = [0usize; 3];
                    c[a] = if side.is_max() { n[a] } else { 0 };
                    c[t1] = c1;
                    c[t2] = c2;
                    if domain.boundary_patch[side.index()][domain.boundary_face_index(side, c)] as usize == id {
                        let f = c[0] + dims[0] * (c[1] + dims[1] * c[2]);
                        area += domain.aperture(a)[f] * h2;
                        on_side = true;
                    }
                }
            }
            if on_side {
                sides.push(side);
            }
        }
        out.push(OpenPatch { id: id as u16, name: p.name.clone(), area_m2: area, sides });
    }
    out
}

impl FluidScene {
    /// Builds the solver on the case's voxels (`sim::build`: the one voxelisation of the run),
    /// driven by the run's one `drive` (which the fluid borrows at every step, so a live input
    /// drives it too).
    pub fn new(case: &Case, voxels: &crate::geometry::Voxels, drive: &Drive) -> Result<FluidScene, SimError> {
        let setup = std::time::Instant::now();
        let cfg = &case.fluid;
        if cfg.fidelity == Fidelity::QuasiSteady {
            return Err(SimError::Fluid(
                "fluid.fidelity = \"quasi_steady\" is not built yet: use \"transient\" or \"steady\"".into(),
            ));
        }
        let h = case.geometry.cell_size_mm * 1e-3;
        let mode = case.drive.mode;
        let t_end = case.case.end_time_s;
        let held_value = (cfg.fidelity == Fidelity::Steady).then(|| match mode {
            DriveMode::Pressure => drive.pressure_drop_pa(t_end),
            DriveMode::Flow => drive.flow_rate_m3_s(t_end),
        });
        let open = match mode {
            DriveMode::Pressure => OpenBoundaries::pressure_drop(drive.pressure_drop_pa(0.0)),
            DriveMode::Flow => OpenBoundaries {
                inlet: PatchBc::Pressure { pressure_pa: 0.0 },
                outlet: PatchBc::Velocity { velocity_m_s: Vec3::zeros() },
            },
        };
        let domain = FluidDomain::from_voxels(&voxels, &open).map_err(|e| SimError::Fluid(format!("fluid domain: {e}")))?;
        let inlets = open_patches(&domain, &voxels, PatchKind::Inlet);
        let outlets = open_patches(&domain, &voxels, PatchKind::Outlet);
        for p in inlets.iter().chain(&outlets) {
            if !(p.area_m2 > 0.0) {
                return Err(SimError::Fluid(format!("patch `{}` has no open area on the {h} m grid", p.name)));
            }
        }
        if mode == DriveMode::Flow {
            if let Some(p) = outlets.iter().find(|p| p.sides.len() != 1) {
                return Err(SimError::Fluid(format!(
                    "drive.mode = \"flow\": outlet patch `{}` lies on {} sides of the box; a flow-rate outlet must lie on one",
                    p.name,
                    p.sides.len()
                )));
            }
        }
        let solver = FluidSolver::new(&domain).map_err(|e| SimError::Fluid(format!("fluid solver: {e}")))?;
        let pressure_tolerance = if cfg.fidelity == Fidelity::Steady { cfg.steady_pressure_tolerance } else { cfg.pressure_tolerance };
        let params = FluidParams {
            density_kg_m3: cfg.density_kg_m3,
            viscosity_pa_s: cfg.viscosity_pa_s,
            cfl: cfg.courant_max,
            dt_max_s: cfg.dt_max_s,
            limiter: cfg.limiter,
            projection: cfg.projection,
            pressure: PoissonParams { relative_tolerance: pressure_tolerance, max_iterations: 500, ..Default::default() },
            ..FluidParams::default()
        };
        let mut state = FluidState::at_rest(&domain);
        if cfg.initial_perturbation_m_s > 0.0 {
            solver.add_perturbation(&mut state, cfg.initial_perturbation_m_s);
        }
        let turbulence = match cfg.turbulence {
            Turbulence::Laminar => None,
            Turbulence::KOmegaSst => {
                let inlet_area: f64 = inlets.iter().map(|p| p.area_m2).sum();
                let u = Self::speed_scale(mode, drive, held_value, t_end, inlet_area, cfg.density_kg_m3);
                let u = if u > 0.0 { u } else { 1.0 };
                let k0 = 1.5 * (cfg.inlet_turbulence_intensity * u).powi(2);
                let omega0 = k0.sqrt() / (CMU_QUARTER * cfg.inlet_length_scale_mm * 1e-3);
                // Zero intensity: the model's floors keep k and omega positive.
                let (k0, omega0) = if k0 > 0.0 { (k0, omega0) } else { (1e-10, 1.0) };
                let model = KOmegaSst::new(&domain, SstConstants::default()).map_err(|e| SimError::Fluid(e.to_string()))?;
                Some(SstModel { model, state: TurbulenceState::uniform(&domain, k0, omega0) })
            }
        };
        let mut fluid_cells = Vec::new();
        let mut wall_cells = Vec::new();
        for c in 0..domain.n_cells_total() {
            let (ff, y) = (domain.fluid_fraction_cell[c], domain.wall_distance_cell_m[c]);
            if ff > 0.0 && y > 0.0 {
                fluid_cells.push((c as u32, ff));
                if y < h {
                    wall_cells.push((c as u32, y));
                }
            }
        }
        let interval = case.output.section_interval_s;
        let mut scene = FluidScene {
            solver,
            state,
            turbulence,
            params,
            dt_cap_s: cfg.dt_max_s,
            initial_perturbation_m_s: cfg.initial_perturbation_m_s,
            mode,
            fidelity: cfg.fidelity,
            held_value,
            steady_tolerance_per_s: cfg.steady_tolerance_per_s,
            steady_dp_window_s: cfg.steady_pressure_drop_window_s,
            steady_dp_tolerance: cfg.steady_pressure_drop_tolerance,
            steady_dp_criterion: cfg.steady_pressure_drop_criterion,
            dp_history: std::collections::VecDeque::new(),
            converged_by: None,
            dp_window_stats_pa: None,
            inlets,
            outlets,
            interval_cap_s: cfg.dt_max_s,
            sound_speed_m_s: cfg.sound_speed_m_s,
            fluid_cells,
            wall_cells,
            section_planes_m: voxels.section_planes_m,
            section_interval_s: interval,
            next_section_s: interval,
            sections_written: Vec::new(),
            sections_vtk_written: Vec::new(),
            probes: ProbeSet::new(&case.output.probes_mm),
            steps: 0,
            pressure_iterations: 0,
            first_dt_s: None,
            last_step: None,
            last_residual_per_s: 0.0,
            converged_at_s: None,
            step_wall_time_s: 0.0,
            setup_wall_time_s: 0.0,
            last: FluidObservation::default(),
            peak_max_velocity_m_s: 0.0,
            peak_mach_number: 0.0,
            mach_warning_at_s: None,
        };
        scene.set_outlet_flow(0.0, drive)?;
        scene.setup_wall_time_s = setup.elapsed().as_secs_f64();
        Ok(scene)
    }

    /// The scene's state for a checkpoint (after the output row of its time was written).
    pub(crate) fn checkpoint(&self) -> FluidCheckpoint {
        FluidCheckpoint {
            state: self.state.clone(),
            turbulence: self.turbulence.as_ref().map(|t| (t.state.clone(), t.model.eddy_viscosity().to_vec())),
            dp_history: self.dp_history.iter().copied().collect(),
            converged_by: self.converged_by.map(str::to_string),
            dp_window_stats_pa: self.dp_window_stats_pa,
            next_section_s: self.next_section_s,
            sections_written: self.sections_written.clone(),
            sections_vtk_written: self.sections_vtk_written.clone(),
            probes: self.probes.samples(),
            steps: self.steps,
            pressure_iterations: self.pressure_iterations,
            first_dt_s: self.first_dt_s,
            last_step: self.last_step,
            last_residual_per_s: self.last_residual_per_s,
            converged_at_s: self.converged_at_s,
            step_wall_time_s: self.step_wall_time_s,
            last: self.last,
            peak_max_velocity_m_s: self.peak_max_velocity_m_s,
            peak_mach_number: self.peak_mach_number,
            mach_warning_at_s: self.mach_warning_at_s,
            held_value: self.held_value,
        }
    }

    /// Takes up a checkpoint of the same case: the fields must fit this scene's grid and model.
    pub(crate) fn restore(&mut self, c: FluidCheckpoint) -> Result<(), SimError> {
        if c.held_value != self.held_value {
            let unit = if self.mode == DriveMode::Pressure { "Pa" } else { "m^3/s" };
            let value = |v: Option<f64>| v.map_or("none (transient)".to_string(), |v| format!("{v:e} {unit}"));
            return Err(SimError::Checkpoint(format!(
                "case.end_time_s: a steady run holds the drive at its value at the end time: {} in the checkpoint, {} with this end time",
                value(c.held_value),
                value(self.held_value)
            )));
        }
        self.solver.check_sizes(&c.state).map_err(|e| SimError::Checkpoint(e.to_string()))?;
        match (&mut self.turbulence, c.turbulence) {
            (None, None) => {}
            (Some(t), Some((state, nu_t))) => {
                let cells = t.state.k_cell_m2_s2.len();
                for (what, found) in [("k", state.k_cell_m2_s2.len()), ("omega", state.omega_cell_per_s.len())] {
                    if found != cells {
                        return Err(SimError::Checkpoint(format!("its {what} has {found} values, this case's grid {cells}")));
                    }
                }
                // Checks the eddy viscosity's size and values itself.
                self.solver.set_eddy_viscosity(&nu_t).map_err(|e| SimError::Checkpoint(e.to_string()))?;
                t.state = state;
            }
            (Some(_), None) => return Err(SimError::Checkpoint("it holds no k-omega SST state, and this case is turbulent".into())),
            (None, Some(_)) => return Err(SimError::Checkpoint("it holds k-omega SST state, and this case is laminar".into())),
        }
        self.probes.restore(c.probes).map_err(SimError::Checkpoint)?;
        self.state = c.state;
        self.dp_history = c.dp_history.into();
        // The two criteria's names (`converged_by` is a &'static str).
        self.converged_by = match c.converged_by.as_deref() {
            None => None,
            Some("residual") => Some("residual"),
            Some("pressure_drop_window") => Some("pressure_drop_window"),
            Some(other) => return Err(SimError::Checkpoint(format!("unknown steady criterion \"{other}\""))),
        };
        self.dp_window_stats_pa = c.dp_window_stats_pa;
        self.next_section_s = c.next_section_s;
        self.sections_written = c.sections_written;
        self.sections_vtk_written = c.sections_vtk_written;
        self.steps = c.steps;
        self.pressure_iterations = c.pressure_iterations;
        self.first_dt_s = c.first_dt_s;
        self.last_step = c.last_step;
        self.last_residual_per_s = c.last_residual_per_s;
        self.converged_at_s = c.converged_at_s;
        self.step_wall_time_s = c.step_wall_time_s;
        self.last = c.last;
        self.peak_max_velocity_m_s = c.peak_max_velocity_m_s;
        self.peak_mach_number = c.peak_mach_number;
        self.mach_warning_at_s = c.mach_warning_at_s;
        Ok(())
    }

    /// The drive's speed scale (m/s) at `t`: `sqrt(2 dp / rho)` under pressure driving,
    /// `Q / A_in` under flow driving (the held value in steady mode).
    fn speed_scale(mode: DriveMode, drive: &Drive, held: Option<f64>, t: f64, inlet_area_m2: f64, rho: f64) -> f64 {
        match mode {
            DriveMode::Pressure => (2.0 * held.unwrap_or_else(|| drive.pressure_drop_pa(t)).abs() / rho).sqrt(),
            DriveMode::Flow => held.unwrap_or_else(|| drive.flow_rate_m3_s(t)).abs() / inlet_area_m2,
        }
    }

    fn inlet_area_m2(&self) -> f64 {
        self.inlets.iter().map(|p| p.area_m2).sum()
    }

    /// Flow driving: the outlet faces carry `Q / A_out` outward at `t` (or the held value).
    fn set_outlet_flow(&mut self, t: f64, drive: &Drive) -> Result<(), SimError> {
        if self.mode != DriveMode::Flow {
            return Ok(());
        }
        let q = self.held_value.unwrap_or_else(|| drive.flow_rate_m3_s(t));
        let area: f64 = self.outlets.iter().map(|p| p.area_m2).sum();
        for p in &self.outlets {
            let side = p.sides[0];
            let mut v = Vec3::zeros();
            v[side.axis()] = if side.is_max() { q / area } else { -q / area };
            self.solver.set_patch(p.id, PatchBc::Velocity { velocity_m_s: v }).map_err(|e| SimError::Fluid(e.to_string()))?;
        }
        Ok(())
    }

    pub fn is_steady(&self) -> bool {
        self.fidelity == Fidelity::Steady
    }

    /// Steady mode: whether the residual criterion has been met.
    pub fn converged(&self) -> bool {
        self.converged_at_s.is_some()
    }

    /// Checks the fields for non-finite values (before the first row is written).
    pub fn check_finite(&self) -> Result<(), SimError> {
        self.solver.check_finite(&self.state).map_err(|e| fluid_error(e, self.steps))?;
        if let Some(t) = &self.turbulence {
            for (field, v) in [("k_cell_m2_s2", &t.state.k_cell_m2_s2), ("omega_cell_per_s", &t.state.omega_cell_per_s)] {
                if let Some(c) = v.iter().position(|x| !x.is_finite()) {
                    let d = self.solver.domain();
                    let n = d.n_cells;
                    let idx = [c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1])];
                    let x = d.cell_centre_m(idx[0], idx[1], idx[2]);
                    return Err(fluid_error(
                        FluidError::NonFinite { field, index: idx, position_m: [x[0], x[1], x[2]], time_s: self.state.time_s },
                        self.steps,
                    ));
                }
            }
        }
        Ok(())
    }

    /// The solver's parameters (air properties, limits).
    pub fn params(&self) -> &FluidParams {
        &self.params
    }

    /// Starts the output interval that ends at `t_s`: the cap on its steps, `courant_max h / U`
    /// with `U` the drive's speed scale at `t_s` (module doc), and `fluid.dt_max_s`.
    pub fn begin_interval(&mut self, t_s: f64, drive: &Drive) {
        let h = self.solver.domain().cell_size_m;
        let u_ref = Self::speed_scale(self.mode, drive, self.held_value, t_s, self.inlet_area_m2(), self.params.density_kg_m3);
        self.interval_cap_s = if u_ref > 0.0 { self.dt_cap_s.min(self.params.cfl * h / u_ref) } else { self.dt_cap_s };
    }

    /// Whether the fluid needs another step to reach `t_s`: it is short of it and, in steady
    /// mode, not converged.
    pub fn needs_step_to(&self, t_s: f64) -> bool {
        !self.converged() && t_s - self.state.time_s > 1e-12 * t_s.abs().max(1e-9)
    }

    /// One adaptive fluid step towards `t_s`, the steps evened out to land on it (capped by
    /// `begin_interval`), with the boundary values of `drive` (the outlet pressure at the end of
    /// the step, the outlet flow at its start), then the SST update with the step's dt. In
    /// steady mode it records convergence. Returns the step.
    pub fn step_towards(&mut self, t_s: f64, drive: &Drive) -> Result<StepInfo, SimError> {
        let started = std::time::Instant::now();
        let nu = self.params.kinematic_viscosity_m2_s();
        let result = (|| -> Result<StepInfo, SimError> {
            self.set_outlet_flow(self.state.time_s, drive)?;
            let remaining = t_s - self.state.time_s;
            self.params.dt_max_s = self.interval_cap_s;
            let (dt, _, _) = self.solver.stable_dt(&self.state, &self.params);
            let pieces = (remaining / dt).ceil().max(1.0);
            self.params.dt_max_s = remaining / pieces;
            self.set_outlet_pressure(drive)?;
            let info = self.solver.step(&mut self.state, &self.params).map_err(|e| fluid_error(e, self.steps + 1))?;
            if let Some(t) = self.turbulence.as_mut() {
                t.model.update(&self.state, &mut t.state, info.dt_s, nu).map_err(|e| fluid_error(e, self.steps + 1))?;
                self.solver.set_eddy_viscosity(t.model.eddy_viscosity()).map_err(|e| fluid_error(e, self.steps + 1))?;
            }
            self.steps += 1;
            self.probes.record(self.solver.domain(), &self.state);
            self.pressure_iterations += info.pressure_iterations as u64;
            self.first_dt_s.get_or_insert(info.dt_s);
            self.last_step = Some(info);
            if self.is_steady() {
                self.last_residual_per_s = self.solver.change_rate_per_s(&self.state, info.dt_s);
                if self.last_residual_per_s < self.steady_tolerance_per_s {
                    self.converged_at_s = Some(self.state.time_s);
                    self.converged_by = Some("residual");
                }
            }
            Ok(info)
        })();
        self.step_wall_time_s += started.elapsed().as_secs_f64();
        result
    }

    /// Ends the output interval at `t_s`: the clock lands on it exactly (the last step ended
    /// within round-off of it), unless a steady run converged before.
    pub fn end_interval(&mut self, t_s: f64) {
        if !self.converged() {
            self.state.time_s = t_s;
        }
    }

    /// Pressure driving: every outlet at `-dp` at the end of the coming step (the step that
    /// `solver.step` will take with `params`: the one `stable_dt` gives), or at the held value.
    fn set_outlet_pressure(&mut self, drive: &Drive) -> Result<(), SimError> {
        if self.mode != DriveMode::Pressure {
            return Ok(());
        }
        let dp = match self.held_value {
            Some(dp) => dp,
            None => {
                let (dt, _, _) = self.solver.stable_dt(&self.state, &self.params);
                drive.pressure_drop_pa(self.state.time_s + dt)
            }
        };
        for p in &self.outlets {
            self.solver.set_patch_pressure(p.id, -dp).map_err(|e| SimError::Fluid(e.to_string()))?;
        }
        Ok(())
    }

    /// Steady mode at the end of the run: an error naming the residual if not converged.
    pub fn check_steady(&self) -> Result<(), SimError> {
        if self.is_steady() && !self.converged() {
            return Err(SimError::Fluid(format!(
                "no steady state by pseudo-time {:.6e} s (case.end_time_s): residual {:.3e} /s above fluid.steady_tolerance_per_s = {}{}",
                self.state.time_s,
                self.last_residual_per_s,
                self.steady_tolerance_per_s,
                if self.steady_dp_window_s > 0.0 {
                    format!(
                        ", and the pressure drop not steady by fluid.steady_pressure_drop_criterion = {} to {} (relative) over {} s windows",
                        self.steady_dp_criterion.name(), self.steady_dp_tolerance, self.steady_dp_window_s
                    )
                } else {
                    String::new()
                }
            )));
        }
        Ok(())
    }

    /// Area-weighted mean pressure over a set of patches, Pa.
    fn mean_pressure_pa(&self, patches: &[OpenPatch]) -> f64 {
        let (mut s, mut w) = (0.0, 0.0);
        for p in patches {
            s += p.area_m2 * self.solver.patch_mean_pressure_pa(&self.state, p.id);
            w += p.area_m2;
        }
        s / w
    }

    /// The observe stage on the fluid: the diagnostics of the current state (stored in `last`;
    /// the Mach warning printed the first time it is exceeded).
    pub fn observe(&mut self) -> FluidObservation {
        let s = &self.state;
        let nu = self.params.kinematic_viscosity_m2_s();
        let dp = self.mean_pressure_pa(&self.inlets) - self.mean_pressure_pa(&self.outlets);
        let q_out: f64 = self.outlets.iter().map(|p| self.solver.boundary_flux_m3_s(s, p.id)).sum();
        let q_in: f64 = -self.inlets.iter().map(|p| self.solver.boundary_flux_m3_s(s, p.id)).sum::<f64>();
        let n = self.solver.domain().n_cells;
        let coords = |c: u32| {
            let c = c as usize;
            [c % n[0], (c / n[0]) % n[1], c / (n[0] * n[1])]
        };
        let mut v_max: f64 = 0.0;
        for &(c, _) in &self.fluid_cells {
            v_max = v_max.max(self.solver.cell_velocity_m_s(s, coords(c)).norm());
        }
        let sst = SstConstants::default();
        let (mut yp_min, mut yp_max) = (f64::INFINITY, 0.0f64);
        for &(c, y) in &self.wall_cells {
            let speed = self.solver.cell_velocity_m_s(s, coords(c)).norm();
            if speed > 0.0 {
                let yp = y * sst.friction_velocity(speed, y, nu) / nu;
                yp_min = yp_min.min(yp);
                yp_max = yp_max.max(yp);
            }
        }
        if !yp_min.is_finite() {
            yp_min = 0.0;
        }
        let mean_k = match &self.turbulence {
            Some(t) => {
                let (mut sk, mut sw) = (0.0, 0.0);
                for &(c, ff) in &self.fluid_cells {
                    sk += ff * t.state.k_cell_m2_s2[c as usize];
                    sw += ff;
                }
                if sw > 0.0 { sk / sw } else { 0.0 }
            }
            None => 0.0,
        };
        let mach = v_max / self.sound_speed_m_s;
        let (courant, dt_s) = self.last_step.map_or((0.0, 0.0), |i| (i.courant, i.dt_s));
        let o = FluidObservation {
            time_s: s.time_s,
            pressure_drop_pa: dp,
            flow_rate_m3_s: q_out,
            inflow_m3_s: q_in,
            max_velocity_m_s: v_max,
            mach_number: mach,
            courant,
            dt_s,
            y_plus_min: yp_min,
            y_plus_max: yp_max,
            mean_k_m2_s2: mean_k,
            residual_per_s: self.last_residual_per_s,
        };
        if o.max_velocity_m_s.is_finite() {
            self.peak_max_velocity_m_s = self.peak_max_velocity_m_s.max(v_max);
            self.peak_mach_number = self.peak_mach_number.max(mach);
        }
        if mach > MACH_WARNING && self.mach_warning_at_s.is_none() {
            self.mach_warning_at_s = Some(s.time_s);
            eprintln!(
                "warning: Mach number {mach:.3} (max speed {v_max:.1} m/s) above {MACH_WARNING} at t = {:.4e} s: the incompressible model stops holding",
                s.time_s
            );
        }
        self.last = o;
        self.check_pressure_drop_window(s.time_s, dp);
        o
    }

    /// Steady mode, the window criterion: records `(t, dp)` and marks the run converged when
    /// [`pressure_drop_window_test`] passes on the kept rows.
    fn check_pressure_drop_window(&mut self, t: f64, dp: f64) {
        let window = self.steady_dp_window_s;
        if !self.is_steady() || self.converged() || !(window > 0.0) || !dp.is_finite() || self.steps == 0 {
            return;
        }
        self.dp_history.push_back((t, dp));
        let span = self.steady_dp_criterion.windows() * window;
        // Keep the newest row at or before t - span (so the kept rows span it whole).
        while self.dp_history.len() >= 2 && self.dp_history[1].0 <= t - span * (1.0 - 1e-9) {
            self.dp_history.pop_front();
        }
        if let Some(stats) = pressure_drop_window_test(&self.dp_history, window, self.steady_dp_tolerance, self.steady_dp_criterion) {
            self.converged_at_s = Some(t);
            self.converged_by = Some("pressure_drop_window");
            self.dp_window_stats_pa = Some(stats);
        }
    }

    /// The series.csv columns the fluid adds (after the drive's; `pressure_drop_pa` and
    /// `flow_rate_lpm` there are the fluid's measured values).
    pub const SERIES_COLUMNS: [&'static str; 11] = [
        "inlet_flow_rate_lpm",
        "max_velocity_m_s",
        "mach_number",
        "fluid_courant",
        "fluid_dt_s",
        "y_plus_min",
        "y_plus_max",
        "turbulent_kinetic_energy_m2_s2",
        "steady_residual_per_s",
        "fluid_steps",
        "fluid_pressure_iterations_per_step",
    ];

    /// The row of the last observation.
    pub fn series_row(&self) -> Vec<f64> {
        let o = &self.last;
        let its = if let Some(i) = self.last_step { i.pressure_iterations as f64 } else { 0.0 };
        vec![
            crate::profile::m3_s_to_lpm(o.inflow_m3_s),
            o.max_velocity_m_s,
            o.mach_number,
            o.courant,
            o.dt_s,
            o.y_plus_min,
            o.y_plus_max,
            o.mean_k_m2_s2,
            o.residual_per_s,
            self.steps as f64,
            its,
        ]
    }

    /// Writes the mid-plane sections (PNG and VTK) when their interval has come (and, with
    /// sections enabled, at the final row); returns the PNGs written now (none when not due).
    pub fn write_sections_if_due(&mut self, dir: &Path, final_row: bool) -> Result<Vec<PathBuf>, SimError> {
        if self.section_interval_s <= 0.0 {
            return Ok(Vec::new());
        }
        let t = self.state.time_s;
        let due = t >= self.next_section_s * (1.0 - 1e-9);
        if !(due || final_row) {
            return Ok(Vec::new());
        }
        while self.next_section_s <= t * (1.0 + 1e-9) {
            self.next_section_s += self.section_interval_s;
        }
        let folder = dir.join("sections");
        std::fs::create_dir_all(&folder).map_err(|e| SimError::Fluid(format!("{}: {e}", folder.display())))?;
        let written = super::fluid_sections::write(self, &folder).map_err(|e| SimError::Fluid(e.to_string()))?;
        self.sections_written.extend(written.iter().cloned());
        let vtk = super::fluid_sections::write_vtk(self, &folder).map_err(|e| SimError::Fluid(e.to_string()))?;
        self.sections_vtk_written.extend(vtk);
        Ok(written)
    }

    pub(crate) fn section_planes_m(&self) -> Vec3 {
        self.section_planes_m
    }

    /// Whether cell `c` has its centre in the fluid.
    pub(crate) fn is_fluid_cell(&self, c: usize) -> bool {
        let d = self.solver.domain();
        d.fluid_fraction_cell[c] > 0.0 && d.wall_distance_cell_m[c] > 0.0
    }

    /// The summary.json keys of the fluid.
    pub fn fill_summary(&self, s: &mut crate::io::Summary) {
        let d = self.solver.domain();
        let num = |v: f64| if v.is_finite() { serde_json::Value::from(v) } else { serde_json::Value::Null };
        let turb = if self.turbulence.is_some() { "k_omega_sst" } else { "laminar" };
        s.set("device_model", format!("fluid: incompressible RANS ({turb}) on the voxelised device"));
        s.set("fluid_turbulence", turb);
        s.set("fluid_fidelity", if self.is_steady() { "steady" } else { "transient" });
        s.set("fluid_drive_mode", match self.mode {
            DriveMode::Pressure => "pressure",
            DriveMode::Flow => "flow",
        });
        s.set("fluid_cell_size_mm", d.cell_size_m * 1e3);
        s.set("fluid_grid", serde_json::json!(d.n_cells));
        s.set("fluid_cells", d.n_cells_total() as u64);
        s.set("fluid_cells_in_fluid", self.fluid_cells.len() as u64);
        s.set("fluid_steps", self.steps);
        s.set("fluid_setup_wall_time_s", self.setup_wall_time_s);
        s.set("fluid_step_wall_time_s", self.step_wall_time_s);
        let rate = if self.step_wall_time_s > 0.0 { d.n_cells_total() as f64 * self.steps as f64 / self.step_wall_time_s } else { 0.0 };
        s.set("fluid_cell_steps_per_second", rate);
        s.set("fluid_pressure_iterations_per_step", if self.steps > 0 { self.pressure_iterations as f64 / self.steps as f64 } else { 0.0 });
        s.set("fluid_first_dt_s", self.first_dt_s.map_or(serde_json::Value::Null, num));
        s.set("fluid_dt_cap_s", self.dt_cap_s);
        s.set("fluid_initial_perturbation_m_s", self.initial_perturbation_m_s);
        s.set("fluid_limiter", serde_json::json!(self.params.limiter));
        s.set("fluid_projection", serde_json::json!(self.params.projection));
        let inlet: Vec<_> = self.inlets.iter().map(|p| serde_json::json!({"name": p.name, "area_mm2": p.area_m2 * 1e6})).collect();
        let outlet: Vec<_> = self.outlets.iter().map(|p| serde_json::json!({"name": p.name, "area_mm2": p.area_m2 * 1e6})).collect();
        s.set("fluid_inlets", inlet);
        s.set("fluid_outlets", outlet);
        let o = &self.last;
        s.set("final_max_velocity_m_s", num(o.max_velocity_m_s));
        s.set("final_mach_number", num(o.mach_number));
        s.set("final_inlet_flow_rate_lpm", num(crate::profile::m3_s_to_lpm(o.inflow_m3_s)));
        s.set("final_y_plus_min", num(o.y_plus_min));
        s.set("final_y_plus_max", num(o.y_plus_max));
        s.set("final_turbulent_kinetic_energy_m2_s2", num(o.mean_k_m2_s2));
        s.set("final_fluid_courant", num(o.courant));
        s.set("peak_max_velocity_m_s", num(self.peak_max_velocity_m_s));
        s.set("peak_mach_number", num(self.peak_mach_number));
        s.set("mach_warning", self.mach_warning_at_s.is_some());
        s.set("mach_warning_time_s", self.mach_warning_at_s.map_or(serde_json::Value::Null, num));
        s.set("sections_written", self.sections_written.len() as u64);
        s.set("sections_vtk_written", self.sections_vtk_written.len() as u64);
        self.probes.fill_summary(s);
        if self.is_steady() {
            s.set("steady_converged", self.converged());
            s.set("steady_tolerance_per_s", self.steady_tolerance_per_s);
            s.set("steady_residual_per_s", num(self.last_residual_per_s));
            s.set("steady_pseudo_time_s", num(self.converged_at_s.unwrap_or(self.state.time_s)));
            s.set("steady_pressure_drop_window_s", self.steady_dp_window_s);
            s.set("steady_pressure_drop_tolerance", self.steady_dp_tolerance);
            s.set("steady_pressure_drop_criterion", self.steady_dp_criterion.name());
            s.set("steady_converged_by", self.converged_by.map_or(serde_json::Value::Null, serde_json::Value::from));
            if let Some((_, lo, hi)) = self.dp_window_stats_pa {
                s.set("steady_pressure_drop_window_min_pa", num(lo));
                s.set("steady_pressure_drop_window_max_pa", num(hi));
            }
            if self.converged() {
                let dp = self.dp_window_stats_pa.map_or(o.pressure_drop_pa, |w| w.0);
                s.set("steady_pressure_drop_pa", num(dp));
                s.set("steady_flow_rate_lpm", num(crate::profile::m3_s_to_lpm(o.flow_rate_m3_s)));
                s.set("steady_max_velocity_m_s", num(o.max_velocity_m_s));
            }
        }
    }

    /// Cell-centre velocity of cell `c = (i, j, k)` (m/s).
    pub(crate) fn cell_velocity(&self, c: [usize; 3]) -> Vec3 {
        self.solver.cell_velocity_m_s(&self.state, c)
    }
}

/// The steady test over pressure-drop rows `(t, dp)`, oldest first, sampled evenly in time and
/// ending at the newest row's `t`. `Spread`: the rows of the last `window` (which the rows must
/// span) lie within `tolerance * |mean|`. `WindowMeans`: the rows span two windows, and the
/// means of the last window and of the one before it differ by at most `tolerance` times the
/// last one's magnitude. Passes with the last window's (mean, min, max).
pub fn pressure_drop_window_test(rows: &std::collections::VecDeque<(f64, f64)>, window: f64, tolerance: f64, criterion: SteadyDpCriterion) -> Option<(f64, f64, f64)> {
    let (&(t0, _), &(t, _)) = (rows.front()?, rows.back()?);
    if t - t0 < criterion.windows() * window * (1.0 - 1e-9) {
        return None;
    }
    // Mean, min and max of the rows in (from, to], with a rounding margin on the window edges.
    let eps = 1e-9 * window;
    let stats = |from: f64, to: f64| {
        let (mut n, mut sum, mut lo, mut hi) = (0.0, 0.0, f64::INFINITY, f64::NEG_INFINITY);
        for &(_, dp) in rows.iter().filter(|r| r.0 > from + eps && r.0 <= to + eps) {
            n += 1.0;
            sum += dp;
            lo = f64::min(lo, dp);
            hi = f64::max(hi, dp);
        }
        (sum / n, lo, hi)
    };
    match criterion {
        SteadyDpCriterion::Spread => {
            let (mean, lo, hi) = stats(f64::NEG_INFINITY, t);
            (mean.abs() > 0.0 && hi - lo <= tolerance * mean.abs()).then_some((mean, lo, hi))
        }
        SteadyDpCriterion::WindowMeans => {
            // The last window (t - window, t] against the one before, (t - 2 window, t - window].
            let last = stats(t - window, t);
            let before = stats(t - 2.0 * window, t - window);
            (last.0.abs() > 0.0 && (last.0 - before.0).abs() <= tolerance * last.0.abs()).then_some(last)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::VecDeque;

    /// Rows every 0.2 ms over 12 ms of `dp(t)`.
    fn rows(dp: impl Fn(f64) -> f64) -> VecDeque<(f64, f64)> {
        (0..=60).map(|i| i as f64 * 2e-4).map(|t| (t, dp(t))).collect()
    }

    /// Law: a statistically steady signal (a mean plus a ±2 % oscillation of 1 ms period, whole
    /// periods per 5 ms window) passes the window-means test to 1e-9 and its reported mean is
    /// the signal's mean, while the spread test at 1 % refuses it; a drift of 3 % per window (the
    /// rig's plateau, VALIDATION.md) fails the window-means test at 1 %; fewer rows than two
    /// windows give no verdict. Tolerances: the sampled sine sums to zero over whole periods up to
    /// rounding, so 1e-9 relative.
    #[test]
    fn window_means_pass_a_steady_oscillation_and_refuse_a_drift() {
        let window = 5e-3;
        let oscillating = rows(|t| 4530.0 * (1.0 + 0.02 * (2.0 * std::f64::consts::PI * t / 1e-3).sin()));
        let (mean, lo, hi) = pressure_drop_window_test(&oscillating, window, 1e-9, SteadyDpCriterion::WindowMeans).expect("steady");
        assert!((mean / 4530.0 - 1.0).abs() < 1e-9, "mean {mean}");
        assert!(lo < 4530.0 * 0.985 && hi > 4530.0 * 1.015, "min {lo}, max {hi}");
        assert_eq!(pressure_drop_window_test(&oscillating, window, 0.01, SteadyDpCriterion::Spread), None);

        let drifting = rows(|t| 3000.0 * (1.0 + 0.03 * t / window));
        assert_eq!(pressure_drop_window_test(&drifting, window, 0.01, SteadyDpCriterion::WindowMeans), None);
        assert!(pressure_drop_window_test(&drifting, window, 0.05, SteadyDpCriterion::WindowMeans).is_some());

        let short: VecDeque<_> = oscillating.iter().copied().take(45).collect();
        assert_eq!(pressure_drop_window_test(&short, window, 0.5, SteadyDpCriterion::WindowMeans), None, "8.8 ms < two windows");
        assert!(pressure_drop_window_test(&short, window, 0.05, SteadyDpCriterion::Spread).is_some(), "one window of ±2 % within 5 %");
    }
}
