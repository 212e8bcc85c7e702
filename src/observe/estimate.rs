//! The paper's analytic estimates for the fines (Ponzini et al. 2021, §3.3, Fig. 10 and
//! Appendix C), evaluated for a case's device and drive: what `dpisim estimate CASE` prints, the
//! yardstick the simulated fines are compared with.
//!
//! ## Free stream on the chamber floor (§3.3)
//!
//! The paper idealises the swirl as a 1D straight flow from the inlets to the cup (Fig. 9 (a))
//! and takes the free-stream speed from the flow rate "knowing the inlets area", quasi-statically
//! (the device relaxes in a few ms, the ramp takes 300 ms):
//!
//! ```text
//! v_inf(t) = c Q(t) / (N_in w h_in)                                        (§3.3; c: App. C)
//! ```
//!
//! N_in = 2 inlets of width w and height h_in; `c` is Appendix C's attenuation (1, or the
//! paper's calibrated ~1/10). The floor's leading edge is the chamber wall where the air enters;
//! the cup centre lies x = R (the chamber radius) downstream of it.
//!
//! ## Flat-plate boundary layer (eq. 2)
//!
//! ```text
//! v(y) = v_inf [ 3/2 y / (0.918 delta) - 1/2 (y / (0.918 delta))^3 ]      (2)
//! delta = 5 x / sqrt(Re_x),   Re_x = rho_f v_inf x / mu                   (2), Blasius
//! ```
//!
//! (the paper prints `delta = 5 x sqrt(Re_x)`; the flat-plate law and its 240 um divide.) The
//! cubic reaches v_inf at y = 0.918 delta (0.918 x 5 = 4.59, the cubic profile's own 4.64); above
//! that dpisim takes v_inf (Appendix C says "for y >= delta", where the cubic has come back to
//! 0.988 v_inf: a 1.2 % dip dpisim leaves out so that v(y) is monotone). The wall shear rate is
//! G = dv/dy(0) = 3/2 v_inf / (0.918 delta).
//!
//! ## A fine at rest on the cup's top (Fig. 10 (d))
//!
//! A sphere of diameter d touching the wall, in the linear part of the layer (d << delta), at a
//! particle Reynolds number far below 1 (about 0.02 for 3 um at 60 L/min): the laminar
//! approximation of §3.3, with the classical creeping-flow results for a sphere on a plane in
//! simple shear (the paper's refs. [1], [64], [68]):
//!
//! ```text
//! F_drag = 1.7009 * 3 pi mu d v(d/2)          O'Neill (1968), v(d/2) from eq. (2)
//! F_lift = 0.576 rho_f G^2 d^4                 Leighton & Acrivos (1985): 9.22 rho_f G^2 (d/2)^4
//! W      = rho_p pi d^3 / 6 |g|
//! ```
//!
//! "The air can lift it" means F_lift > W. Fig. 10 (d) sets both forces against the full weight
//! whatever the device's attitude; so does dpisim (the report also gives the component of g into
//! the floor: zero for the paper's horizontal pipe, gravity along -z, where the weight lies along
//! the floor). Adhesion, the force that actually holds a fine on its carrier, is not estimated.
//!
//! ## Residence time, 1D (Appendix C, Fig. C.1)
//!
//! A fine starts at rest on the floor (its centre at y = d/2) at the release time t_r (0 without
//! the dose protector; with it, the instant the pressure drop reaches its trigger) and is carried
//! by drag along y to the outlet, y = L (the rig's pipe outlet, 50 mm: the paper's "5 cm"):
//!
//! ```text
//! du/dt = f(Re_p) (v_f(y, t) - u) / tau_p,   dy/dt = u                      (App. C)
//! tau_p = rho_p d^2 / (18 mu),   f = 1 + 0.15 Re_p^0.687,   Re_p = rho_f d |v_f - u| / mu
//! ```
//!
//! with v_f = v_inf(t) "without boundary layer" and v_f = v(y, t) of eq. (2) at the cup centre
//! "with boundary layer" (delta from the attenuated v_inf). The drag is Schiller-Naumann, the
//! paper's tracer drag (§2.2.4); gravity is left out as in Appendix C. The exit time is the
//! absolute time at which y reaches L; the residence time is exit minus release. Each step of
//! dt = 2 us holds v_f and f and advances (y, u) by the exact solution of that linear relaxation,
//! so the step is stable however short tau_p is (42 us for 3 um) and a constant-speed flow is
//! integrated exactly. The Appendix's lift-driven variant (Fig. C.1 (c)) and the delay against
//! the diameter are not computed.
//!
//! The paper's numbers (Appendix C, §3.3, §3.5): measured main emission peak 63-65 ms (with the
//! protector), simulated peak ~35 ms without it; the plain 1D model "largely underestimates"
//! them; with v_inf x 1/10 it gives ~65 ms; the boundary layer delays the exit by < 1 ms (plain),
//! almost 5 ms (x 1/10), 1-2 ms (x 1/10 with the protector).

use serde::Serialize;

use crate::case::Case;
use crate::geometry::{GeometrySource, RigDimensions};
use crate::profile::{Drive, m3_s_to_lpm};

/// The paper's inlet width (§2.2.1), m: the cross-check of its 240 um on the rig's other
/// dimensions.
pub const PAPER_INLET_WIDTH_M: f64 = 1.5e-3;
/// The paper's boundary-layer thickness at steady 60 L/min (§3.3, Appendix C), m.
pub const PAPER_BOUNDARY_LAYER_60LPM_M: f64 = 240e-6;
/// Appendix C's calibrated attenuation of v_inf ("roughly 1/10").
pub const PAPER_ATTENUATION: f64 = 0.1;
/// Number of the rig's inlet channels.
pub const RIG_INLETS: u32 = 2;
/// Step of the 1D residence-time model, s (below the paper's dt_LT = 5 us).
pub const TRANSIT_STEP_S: f64 = 2e-6;
/// Sampling of the force-threshold search, s.
const THRESHOLD_STEP_S: f64 = 1e-4;

/// Air, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Air {
    pub density_kg_m3: f64,
    pub viscosity_pa_s: f64,
}

/// A fine particle, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fine {
    pub diameter_m: f64,
    pub density_kg_m3: f64,
}

/// v_inf = Q / A (§3.3): the mean speed through the inlets' total cross-section `inlet_area_m2`.
pub fn free_stream_speed_m_s(flow_rate_m3_s: f64, inlet_area_m2: f64) -> f64 {
    flow_rate_m3_s / inlet_area_m2
}

/// Re_x = rho_f v_inf x / mu (eq. 2).
pub fn local_reynolds(air: Air, free_stream_m_s: f64, x_m: f64) -> f64 {
    air.density_kg_m3 * free_stream_m_s * x_m / air.viscosity_pa_s
}

/// delta = 5 x / sqrt(Re_x) (eq. 2, Blasius); infinite for Re_x = 0 (air at rest).
pub fn flat_plate_thickness_m(x_m: f64, reynolds_x: f64) -> f64 {
    if reynolds_x > 0.0 { 5.0 * x_m / reynolds_x.sqrt() } else { f64::INFINITY }
}

/// v(y) = v_inf [3/2 eta - 1/2 eta^3], eta = y / (0.918 delta), for eta < 1; v_inf above (eq. 2).
pub fn flat_plate_speed_m_s(free_stream_m_s: f64, y_m: f64, thickness_m: f64) -> f64 {
    let eta = y_m / (0.918 * thickness_m);
    if eta >= 1.0 { free_stream_m_s } else { free_stream_m_s * (1.5 * eta - 0.5 * eta.powi(3)) }
}

/// G = dv/dy at the wall = 3/2 v_inf / (0.918 delta) (eq. 2).
pub fn flat_plate_wall_shear_rate_1_s(free_stream_m_s: f64, thickness_m: f64) -> f64 {
    1.5 * free_stream_m_s / (0.918 * thickness_m)
}

/// Drag on a sphere at rest touching a wall in shear flow, F = 1.7009 * 3 pi mu d v(d/2)
/// (O'Neill 1968), `speed_at_centre_m_s` the undisturbed air speed at the sphere's centre.
pub fn wall_drag_n(air: Air, fine: Fine, speed_at_centre_m_s: f64) -> f64 {
    1.7009 * 3.0 * std::f64::consts::PI * air.viscosity_pa_s * fine.diameter_m * speed_at_centre_m_s
}

/// Lift on a sphere touching a wall in simple shear G, F = 0.576 rho_f G^2 d^4 (Leighton &
/// Acrivos 1985, leading order in the shear Reynolds number G (d/2)^2 / nu).
pub fn wall_lift_n(air: Air, fine: Fine, shear_rate_1_s: f64) -> f64 {
    0.576 * air.density_kg_m3 * shear_rate_1_s.powi(2) * fine.diameter_m.powi(4)
}

/// Weight, W = rho_p pi d^3 / 6 |g|.
pub fn weight_n(fine: Fine, gravity_m_s2: f64) -> f64 {
    fine.density_kg_m3 * std::f64::consts::PI / 6.0 * fine.diameter_m.powi(3) * gravity_m_s2
}

/// Stokes relaxation time, tau_p = rho_p d^2 / (18 mu).
pub fn relaxation_time_s(air: Air, fine: Fine) -> f64 {
    fine.density_kg_m3 * fine.diameter_m.powi(2) / (18.0 * air.viscosity_pa_s)
}

/// Schiller-Naumann drag factor over Stokes, f = 1 + 0.15 Re_p^0.687 (paper §2.2.4).
pub fn schiller_naumann_factor(particle_reynolds: f64) -> f64 {
    1.0 + 0.15 * particle_reynolds.powf(0.687)
}

/// The floor the boundary layer grows on: inlets' total area and leading edge to cup centre.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Floor {
    pub inlet_area_m2: f64,
    pub length_m: f64,
}

impl Floor {
    /// The rig's floor: [`RIG_INLETS`] channels of w x h_in, leading edge at the chamber wall,
    /// cup on the axis (x = R).
    pub fn of_rig(dims: &RigDimensions) -> Floor {
        Floor { inlet_area_m2: f64::from(RIG_INLETS) * dims.inlet_area_m2(), length_m: dims.chamber_radius_m }
    }

    /// v_inf, Re_x and delta at the cup centre for a flow rate, v_inf scaled by `attenuation`.
    pub fn layer(&self, air: Air, flow_rate_m3_s: f64, attenuation: f64) -> Layer {
        let free_stream_m_s = attenuation * free_stream_speed_m_s(flow_rate_m3_s, self.inlet_area_m2);
        let reynolds_x = local_reynolds(air, free_stream_m_s, self.length_m);
        Layer { free_stream_m_s, reynolds_x, thickness_m: flat_plate_thickness_m(self.length_m, reynolds_x) }
    }
}

/// The boundary layer at the cup centre at one instant.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Layer {
    pub free_stream_m_s: f64,
    pub reynolds_x: f64,
    pub thickness_m: f64,
}

/// What the air does to a fine resting on the floor, at one instant (Fig. 10 (d)).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RestingForces {
    pub speed_at_centre_m_s: f64,
    pub wall_shear_rate_1_s: f64,
    pub drag_n: f64,
    pub lift_n: f64,
}

impl Layer {
    pub fn forces_on(&self, air: Air, fine: Fine) -> RestingForces {
        let speed_at_centre_m_s = flat_plate_speed_m_s(self.free_stream_m_s, 0.5 * fine.diameter_m, self.thickness_m);
        let wall_shear_rate_1_s = flat_plate_wall_shear_rate_1_s(self.free_stream_m_s, self.thickness_m);
        RestingForces {
            speed_at_centre_m_s,
            wall_shear_rate_1_s,
            drag_n: wall_drag_n(air, fine, speed_at_centre_m_s),
            lift_n: wall_lift_n(air, fine, wall_shear_rate_1_s),
        }
    }
}

/// One run of the 1D model of Appendix C.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Transit {
    /// Outlet height above the floor, m.
    pub outlet_height_m: f64,
    /// When the fine starts at rest on the floor, s.
    pub release_time_s: f64,
    /// Give up at this time, s.
    pub end_time_s: f64,
    /// Factor on v_inf (1, or [`PAPER_ATTENUATION`]).
    pub attenuation: f64,
    /// Eq. (2) below 0.918 delta, or v_inf everywhere.
    pub boundary_layer: bool,
}

/// The absolute time at which the fine's centre reaches the outlet (Appendix C), or None if it
/// does not by `end_time_s`. `flow_rate_m3_s(t)` is the drive's Q(t).
pub fn exit_time_s(air: Air, fine: Fine, floor: Floor, transit: Transit, flow_rate_m3_s: impl Fn(f64) -> f64) -> Option<f64> {
    let tau_p = relaxation_time_s(air, fine);
    let (mut t, mut y, mut u) = (transit.release_time_s, 0.5 * fine.diameter_m, 0.0_f64);
    while t < transit.end_time_s {
        let dt = TRANSIT_STEP_S.min(transit.end_time_s - t);
        let layer = floor.layer(air, flow_rate_m3_s(t + 0.5 * dt), transit.attenuation);
        let v_f = if transit.boundary_layer {
            flat_plate_speed_m_s(layer.free_stream_m_s, y, layer.thickness_m)
        } else {
            layer.free_stream_m_s
        };
        let re_p = air.density_kg_m3 * fine.diameter_m * (v_f - u).abs() / air.viscosity_pa_s;
        let tau = tau_p / schiller_naumann_factor(re_p);
        // Exact over the step for fixed v_f and tau: u relaxes to v_f, y integrates u.
        let decay = (-dt / tau).exp();
        let y_next = y + v_f * dt + (u - v_f) * tau * (1.0 - decay);
        if y_next >= transit.outlet_height_m {
            // Linear in y within the step (the step is far shorter than the transit).
            return Some(t + dt * (transit.outlet_height_m - y) / (y_next - y));
        }
        u = v_f + (u - v_f) * decay;
        y = y_next;
        t += dt;
    }
    None
}

// ---------------------------------------------------------------------------------------------
// The report.

/// What `dpisim estimate` prints (`--json`: this, serialised).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct EstimateReport {
    pub case_name: String,
    /// `test_rig` or `stl`.
    pub device: String,
    pub drive: String,
    pub air_density_kg_m3: f64,
    pub air_viscosity_pa_s: f64,
    pub fine_diameter_um: f64,
    pub fine_density_kg_m3: f64,
    /// |g|, m/s^2.
    pub gravity_m_s2: f64,
    /// Component of g into the floor (along -y), m/s^2: 0 with the pipe horizontal.
    pub gravity_into_floor_m_s2: f64,
    pub dose_protector_enabled: bool,
    pub trigger_pressure_drop_pa: f64,
    /// When the drive's pressure drop first reaches the trigger, s (the paper's experiments: 45 ms).
    pub trigger_time_s: Option<f64>,
    /// The geometry-dependent estimates; None for an STL device.
    pub rig: Option<RigEstimate>,
    /// What is not estimated, and why.
    pub not_estimated: Vec<String>,
}

/// The estimates that need the rig's dimensions.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RigEstimate {
    pub inlet_count: u32,
    pub inlet_width_mm: f64,
    pub inlet_height_mm: f64,
    /// Leading edge (chamber wall) to cup centre, mm.
    pub floor_length_mm: f64,
    pub outlet_height_mm: f64,
    /// Eq. (2) at the cup centre at several times of the profile.
    pub boundary_layer: Vec<LayerRow>,
    /// Eq. (2) at the plateau (the end of the profile's window).
    pub plateau: LayerRow,
    /// The plateau with the paper's 1.5 mm inlet width on the rig's other dimensions: the
    /// cross-check of the paper's ~240 um.
    pub plateau_paper_inlet_width: LayerRow,
    /// Fig. 10 (d): forces on a fine resting on the cup's top, at the same times.
    pub fine_at_rest: Vec<ForceRow>,
    /// First time the drag / the lift exceeds the weight (0.1 ms sampling), s.
    pub drag_exceeds_weight_from_s: Option<f64>,
    pub lift_exceeds_weight_from_s: Option<f64>,
    pub fine_relaxation_time_s: f64,
    /// Appendix C: the 1D exit times.
    pub residence: Vec<ResidenceRow>,
    pub paper: PaperNumbers,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct LayerRow {
    pub time_s: f64,
    pub flow_rate_lpm: f64,
    pub free_stream_m_s: f64,
    pub reynolds_x: f64,
    /// None while the air is at rest (infinite thickness).
    pub thickness_um: Option<f64>,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ForceRow {
    pub time_s: f64,
    pub speed_at_centre_m_s: f64,
    pub wall_shear_rate_1_s: f64,
    pub drag_n: f64,
    pub lift_n: f64,
    pub weight_n: f64,
    pub drag_over_weight: f64,
    pub lift_over_weight: f64,
    /// F_lift > W.
    pub air_lifts_it: bool,
}

/// When the powder is exposed in a run of the 1D model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Release {
    /// t = 0: no dose protector.
    InhalationStart,
    /// The instant the pressure drop reaches the trigger.
    ProtectorOpening,
}

#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ResidenceRow {
    pub attenuation: f64,
    pub release: Release,
    /// Whether this release is the case's own (dose_protector.enabled).
    pub is_case_release: bool,
    pub release_time_s: f64,
    /// Absolute exit times (from the start of the inhalation), s; None: not out by the end.
    pub exit_time_s: Option<f64>,
    pub exit_time_with_boundary_layer_s: Option<f64>,
    /// Exit minus release, with the boundary layer, s.
    pub residence_time_with_boundary_layer_s: Option<f64>,
    /// Exit delay the boundary layer adds, ms.
    pub boundary_layer_delay_ms: Option<f64>,
    /// What the paper says of this row.
    pub paper: String,
}

/// The paper's numbers the estimates are read against.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct PaperNumbers {
    pub boundary_layer_60lpm_um: f64,
    pub measured_emission_peak_with_protector_ms: [f64; 2],
    pub simulated_emission_peak_without_protector_ms: f64,
    pub protector_opening_measured_ms: f64,
    pub calibrated_1d_exit_ms: f64,
    pub calibrated_attenuation: f64,
}

impl PaperNumbers {
    pub fn ponzini_2021() -> Self {
        Self {
            boundary_layer_60lpm_um: PAPER_BOUNDARY_LAYER_60LPM_M * 1e6,
            measured_emission_peak_with_protector_ms: [63.0, 65.0],
            simulated_emission_peak_without_protector_ms: 35.0,
            protector_opening_measured_ms: 45.0,
            calibrated_1d_exit_ms: 65.0,
            calibrated_attenuation: PAPER_ATTENUATION,
        }
    }
}

/// Times of the printed rows, s: a spread over the ramp, and the trigger time.
const ROW_TIMES_S: [f64; 9] = [0.002, 0.005, 0.01, 0.02, 0.045, 0.1, 0.2, 0.3, 0.6];

/// The estimates for a case and its drive (built from `case.drive`; a drive with an inertance
/// table should cover the case's end time, [`Drive::extend_horizon`]).
pub fn estimate(case: &Case, drive: &Drive) -> EstimateReport {
    let air = Air { density_kg_m3: case.fluid.density_kg_m3, viscosity_pa_s: case.fluid.viscosity_pa_s };
    let fine = Fine { diameter_m: case.fines.diameter_um * 1e-6, density_kg_m3: case.fines.density_kg_m3 };
    let g = case.carriers.gravity_m_s2;
    let gravity_m_s2 = (g[0] * g[0] + g[1] * g[1] + g[2] * g[2]).sqrt();
    let horizon_s = case.case.end_time_s.max(drive.suggested_duration_s());
    let threshold_pa = case.dose_protector.trigger_pressure_drop_pa;
    let trigger_time_s = drive.trigger_time_s(threshold_pa, horizon_s);
    let mut not_estimated = vec![
        "adhesion of a fine to its carrier (Fig. 10 (d) compares with literature values): not modelled".to_string(),
        "the lift-driven 1D model and the delay against the diameter (Fig. C.1 (c), (d))".to_string(),
    ];
    let rig = match case.geometry.source {
        GeometrySource::TestRig => {
            let dims = RigDimensions::from_config(&case.geometry.rig);
            Some(rig_estimate(&dims, air, fine, gravity_m_s2, drive, trigger_time_s, case.dose_protector.enabled, horizon_s))
        }
        GeometrySource::Stl => {
            not_estimated.insert(
                0,
                "boundary layer, forces on a resting fine and residence times: an STL device names neither its inlets' \
                 cross-section, nor its chamber floor and cup, nor the cup-to-outlet distance"
                    .to_string(),
            );
            None
        }
    };
    EstimateReport {
        case_name: case.case.name.clone(),
        device: match case.geometry.source {
            GeometrySource::TestRig => "test_rig",
            GeometrySource::Stl => "stl",
        }
        .to_string(),
        drive: drive.description().to_string(),
        air_density_kg_m3: air.density_kg_m3,
        air_viscosity_pa_s: air.viscosity_pa_s,
        fine_diameter_um: case.fines.diameter_um,
        fine_density_kg_m3: fine.density_kg_m3,
        gravity_m_s2,
        // 0.0 - g_y, not -g_y: a horizontal pipe gives +0, not -0.
        gravity_into_floor_m_s2: 0.0 - g[1],
        dose_protector_enabled: case.dose_protector.enabled,
        trigger_pressure_drop_pa: threshold_pa,
        trigger_time_s,
        rig,
        not_estimated,
    }
}

#[allow(clippy::too_many_arguments)]
fn rig_estimate(
    dims: &RigDimensions,
    air: Air,
    fine: Fine,
    gravity_m_s2: f64,
    drive: &Drive,
    trigger_time_s: Option<f64>,
    protector: bool,
    horizon_s: f64,
) -> RigEstimate {
    let floor = Floor::of_rig(dims);
    let q = |t: f64| drive.flow_rate_m3_s(t);
    let layer_row = |floor: &Floor, t: f64| {
        let flow = q(t);
        let layer = floor.layer(air, flow, 1.0);
        LayerRow {
            time_s: t,
            flow_rate_lpm: m3_s_to_lpm(flow),
            free_stream_m_s: layer.free_stream_m_s,
            reynolds_x: layer.reynolds_x,
            thickness_um: layer.thickness_m.is_finite().then_some(layer.thickness_m * 1e6),
        }
    };
    let mut times: Vec<f64> = ROW_TIMES_S.iter().copied().filter(|t| *t <= horizon_s).collect();
    times.extend(trigger_time_s);
    times.sort_by(f64::total_cmp);
    let plateau_s = drive.suggested_duration_s();
    let weight = weight_n(fine, gravity_m_s2);
    let force_row = |t: f64| {
        let f = floor.layer(air, q(t), 1.0).forces_on(air, fine);
        ForceRow {
            time_s: t,
            speed_at_centre_m_s: f.speed_at_centre_m_s,
            wall_shear_rate_1_s: f.wall_shear_rate_1_s,
            drag_n: f.drag_n,
            lift_n: f.lift_n,
            weight_n: weight,
            drag_over_weight: f.drag_n / weight,
            lift_over_weight: f.lift_n / weight,
            air_lifts_it: f.lift_n > weight,
        }
    };
    let first_time = |exceeds: &dyn Fn(&RestingForces) -> bool| {
        let n = (horizon_s / THRESHOLD_STEP_S).ceil() as usize;
        (0..=n).map(|i| i as f64 * THRESHOLD_STEP_S).find(|t| exceeds(&floor.layer(air, q(*t), 1.0).forces_on(air, fine)))
    };
    let paper_inlet = Floor { inlet_area_m2: f64::from(RIG_INLETS) * PAPER_INLET_WIDTH_M * dims.inlet_height_m, ..floor };
    let residence = [(1.0, Release::InhalationStart), (1.0, Release::ProtectorOpening), (PAPER_ATTENUATION, Release::InhalationStart), (PAPER_ATTENUATION, Release::ProtectorOpening)]
        .into_iter()
        .filter_map(|(attenuation, release)| {
            let release_time_s = match release {
                Release::InhalationStart => 0.0,
                Release::ProtectorOpening => trigger_time_s?,
            };
            let run = |boundary_layer| {
                let transit = Transit { outlet_height_m: dims.pipe_outlet_y_m, release_time_s, end_time_s: horizon_s, attenuation, boundary_layer };
                exit_time_s(air, fine, floor, transit, q)
            };
            let (plain, layered) = (run(false), run(true));
            let paper = match (attenuation == 1.0, release) {
                (true, Release::InhalationStart) => "plain 1D: 'largely underestimates' the measured 63-65 ms; boundary-layer delay < 1 ms",
                (true, Release::ProtectorOpening) => "not given",
                (false, Release::InhalationStart) => "calibrated 1D (v_inf x 1/10): exit ~65 ms; boundary-layer delay almost 5 ms",
                (false, Release::ProtectorOpening) => "calibrated 1D with the protector: boundary-layer delay 1-2 ms",
            };
            Some(ResidenceRow {
                attenuation,
                release,
                is_case_release: (release == Release::ProtectorOpening) == protector,
                release_time_s,
                exit_time_s: plain,
                exit_time_with_boundary_layer_s: layered,
                residence_time_with_boundary_layer_s: layered.map(|t| t - release_time_s),
                boundary_layer_delay_ms: plain.zip(layered).map(|(a, b)| (b - a) * 1e3),
                paper: paper.to_string(),
            })
        })
        .collect();
    RigEstimate {
        inlet_count: RIG_INLETS,
        inlet_width_mm: dims.inlet_width_m * 1e3,
        inlet_height_mm: dims.inlet_height_m * 1e3,
        floor_length_mm: floor.length_m * 1e3,
        outlet_height_mm: dims.pipe_outlet_y_m * 1e3,
        boundary_layer: times.iter().map(|t| layer_row(&floor, *t)).collect(),
        plateau: layer_row(&floor, plateau_s),
        plateau_paper_inlet_width: layer_row(&paper_inlet, plateau_s),
        fine_at_rest: times.iter().map(|t| force_row(*t)).collect(),
        drag_exceeds_weight_from_s: first_time(&|f| f.drag_n > weight),
        lift_exceeds_weight_from_s: first_time(&|f| f.lift_n > weight),
        fine_relaxation_time_s: relaxation_time_s(air, fine),
        residence,
        paper: PaperNumbers::ponzini_2021(),
    }
}

#[cfg(test)]
mod tests {
    //! Laws: Blasius' flat-plate thickness (eq. 2) against a value computed by hand; the 1D
    //! model of Appendix C in a constant-speed flow, whose exit time is length / speed plus a
    //! Stokes lag of at most tau_p; the paper's 60 L/min, 0.3 s case inside the ranges the paper
    //! gives. The tolerances are stated at each test. A wrong exponent or factor in eq. (2), a
    //! wrong sign in the exponential step or an area counted for one inlet instead of two moves
    //! the numbers far outside them.

    use super::*;

    const AIR: Air = Air { density_kg_m3: 1.16, viscosity_pa_s: 18.27e-6 };
    const FINE_3UM: Fine = Fine { diameter_m: 3e-6, density_kg_m3: 1525.0 };

    #[test]
    fn blasius_flat_plate_thickness_matches_hand_computation() {
        // v = 20 m/s, x = 7 mm: Re_x = 1.16 * 20 * 0.007 / 18.27e-6 = 0.1624 / 18.27e-6 = 8888.89;
        // delta = 5 * 0.007 / sqrt(8888.89) = 0.035 / 94.2809 = 371.231 um (to the printed digits).
        let re = local_reynolds(AIR, 20.0, 7e-3);
        assert!((re - 8888.89).abs() < 0.01, "Re_x = {re}");
        let delta = flat_plate_thickness_m(7e-3, re);
        assert!((delta * 1e6 - 371.231).abs() < 1e-3, "delta = {} um", delta * 1e6);
        // Eq. (2) reaches v_inf at 0.918 delta and is 3/2 v_inf y / (0.918 delta) near the wall,
        // the cubic's share there being eta^2 / 3 (eta = y / (0.918 delta) = 2.9e-3 at 1 um).
        assert_eq!(flat_plate_speed_m_s(20.0, 0.918 * delta, delta), 20.0);
        let y = 1e-6;
        let eta = y / (0.918 * delta);
        let linear = 1.5 * 20.0 * eta;
        let v = flat_plate_speed_m_s(20.0, y, delta);
        assert!(v < linear && (linear - v) / linear < eta * eta / 3.0 * 1.000_001, "v = {v}, linear = {linear}");
        assert_eq!(flat_plate_thickness_m(7e-3, 0.0), f64::INFINITY);
    }

    #[test]
    fn residence_time_of_constant_speed_flow_is_length_over_speed() {
        // Without boundary layer a constant flow carries the fine at v after a Stokes lag: with
        // Stokes drag y(t) = v (t - tau_p (1 - e^{-t/tau_p})), so the exit is L/v + tau_p
        // (to e^{-L/(v tau_p)}); Schiller-Naumann only shortens the lag. So L/v <= T <= L/v + tau_p
        // (tau_p = 42 us against L/v = 5 ms: a 0.8 % window). The step is exact for constant v.
        let floor = Floor { inlet_area_m2: 1e-4, length_m: 7e-3 };
        let (length, speed) = (0.05, 10.0);
        let transit = Transit { outlet_height_m: length, release_time_s: 0.0, end_time_s: 1.0, attenuation: 1.0, boundary_layer: false };
        let t = exit_time_s(AIR, FINE_3UM, floor, transit, |_| speed * floor.inlet_area_m2).expect("exits");
        let tau_p = relaxation_time_s(AIR, FINE_3UM);
        let start = 0.5 * FINE_3UM.diameter_m;
        let bare = (length - start) / speed;
        assert!(t >= bare && t <= bare + tau_p, "T = {t}, L/v = {bare}, tau_p = {tau_p}");
        // A very light particle (tau_p -> 0) follows the air: T -> L / v to round-off.
        let dust = Fine { diameter_m: 1e-8, density_kg_m3: 1.0 };
        let t = exit_time_s(AIR, dust, floor, transit, |_| speed * floor.inlet_area_m2).expect("exits");
        assert!((t - length / speed).abs() < 1e-9, "T = {t}");
    }

    /// The 60 L/min, 0.3 s case against the paper's own numbers, where the paper gives them:
    /// - the dose protector's trigger on the eq. (A2) drive: 38 ms to 1 ms (the fit's crossing,
    ///   paper_targets.md; the experiments' 45 ms is later, and is an upper bound);
    /// - delta at the plateau, ~240 um (§3.3, Appendix C), within 10 %: the paper states one
    ///   rounded value ("around 240") and names neither the inlet height nor the inlet-to-cup
    ///   distance, so this checks eq. (2) and v_inf = Q / A with its 1.5 mm inlet width on the
    ///   rig's other dimensions (delta goes as sqrt(x h_in), so 10 % in delta is 20 % in x h_in);
    ///   the rig's own delta (3.3 mm inlets, the resistance calibration) is sqrt(3.3 / 1.5) times
    ///   that, which the paper does not give;
    /// - Appendix C: the plain 1D model "largely underestimates" 63-65 ms (here: below half of
    ///   63 ms) and the boundary layer delays it "always below 1 ms"; with v_inf x 1/10 it gives
    ///   ~65 ms, within 10 % (the factor is "roughly 1/10", and the paper drives this model with
    ///   eq. (A1), whose Q(t) lags eq. (A2)'s by up to 10 L/min); the delay grows with the
    ///   attenuation and shrinks again with the protector (the paper's ordering; its 1-2 ms and
    ///   "almost 5 ms" are read off Fig. C.1 for a range of diameters and are reported, not
    ///   asserted: on the rig they come out larger, see the printed report);
    /// - drag exceeds the weight before the protector opens (§3.3: "well before").
    #[test]
    fn paper_60lpm_ramp_estimates_lie_in_the_paper_ranges() {
        let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("cases/nexthaler_60lpm_0.3s.toml");
        let loaded = crate::case::load(&path, &[]).expect("the case loads");
        let drive = crate::profile::build(&loaded.case.drive, &loaded.base_dir).expect("the drive builds");
        let report = estimate(&loaded.case, &drive);
        let trigger = report.trigger_time_s.expect("the 2 kPa trigger is reached");
        assert!((trigger - 0.038).abs() < 1e-3 && trigger < 0.045, "trigger at {trigger} s");
        let rig = report.rig.as_ref().expect("the rig is estimated");

        let paper_width = rig.plateau_paper_inlet_width.thickness_um.expect("finite");
        assert!((paper_width / 240.0 - 1.0).abs() < 0.10, "delta with 1.5 mm inlets: {paper_width} um");
        let own = rig.plateau.thickness_um.expect("finite");
        let scaling = (rig.inlet_width_mm / (PAPER_INLET_WIDTH_M * 1e3)).sqrt();
        assert!((own / paper_width / scaling - 1.0).abs() < 1e-12, "delta on the rig: {own} um");

        let row = |attenuation: f64, release: Release| {
            rig.residence.iter().find(|r| r.attenuation == attenuation && r.release == release).expect("row present")
        };
        let plain = row(1.0, Release::InhalationStart);
        let plain_exit = plain.exit_time_with_boundary_layer_s.expect("exits");
        assert!(plain_exit < 0.5 * 0.063, "plain 1D exit at {plain_exit} s");
        let plain_delay = plain.boundary_layer_delay_ms.expect("exits");
        assert!(plain_delay > 0.0 && plain_delay < 1.0, "plain delay {plain_delay} ms");
        let calibrated = row(PAPER_ATTENUATION, Release::InhalationStart);
        let calibrated_exit = calibrated.exit_time_with_boundary_layer_s.expect("exits");
        assert!((calibrated_exit / 0.065 - 1.0).abs() < 0.10, "calibrated 1D exit at {calibrated_exit} s");
        let calibrated_delay = calibrated.boundary_layer_delay_ms.expect("exits");
        let protected_delay = row(PAPER_ATTENUATION, Release::ProtectorOpening).boundary_layer_delay_ms.expect("exits");
        assert!(calibrated_delay > protected_delay && protected_delay > plain_delay, "delays {calibrated_delay}, {protected_delay}, {plain_delay} ms");

        let drag_from = rig.drag_exceeds_weight_from_s.expect("drag beats the weight");
        assert!(drag_from < trigger, "drag exceeds the weight from {drag_from} s");
    }
}

// ---------------------------------------------------------------------------------------------
// Beside a run.

/// One estimate beside what a run of the case measured (`dpisim estimate --run DIR`).
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BesideRun {
    pub quantity: String,
    pub unit: &'static str,
    pub estimate: Option<f64>,
    /// From the run's summary.json; None where the run did not measure it.
    pub simulated: Option<f64>,
    pub note: String,
}

/// The estimates of `report` beside the run's `summary` (its summary.json): the protector's
/// opening, the fines' exit (the 1D rows of the case's own release against the simulated
/// emission peak and median), and the floor's boundary layer against the run's cell size.
pub fn beside_run(report: &EstimateReport, summary: &serde_json::Value, cell_size_mm: f64) -> Vec<BesideRun> {
    let ms = |key: &str| summary.get(key).and_then(serde_json::Value::as_f64).map(|t| t * 1e3);
    let mut rows = vec![BesideRun {
        quantity: "dose protector opens".into(),
        unit: "ms",
        estimate: report.dose_protector_enabled.then_some(report.trigger_time_s).flatten().map(|t| t * 1e3),
        simulated: ms("dose_protector_time_s"),
        note: "estimate: the drive's pressure drop reaches the trigger; simulated: the fluid's measured drop".into(),
    }];
    let Some(rig) = &report.rig else { return rows };
    for r in rig.residence.iter().filter(|r| r.is_case_release) {
        let estimate = r.exit_time_with_boundary_layer_s.map(|t| t * 1e3);
        rows.push(BesideRun {
            quantity: format!("fines exit, 1D v_inf x{} (Appendix C)", r.attenuation),
            unit: "ms",
            estimate,
            simulated: ms("fines_peak_time_s"),
            note: "simulated: the outlet emission peak".into(),
        });
        rows.push(BesideRun {
            quantity: format!("fines exit, 1D v_inf x{} (Appendix C)", r.attenuation),
            unit: "ms",
            estimate,
            simulated: ms("fines_time_to_50_percent_emitted_s"),
            note: "simulated: half of the released fines out".into(),
        });
    }
    rows.push(BesideRun {
        quantity: "boundary layer at the cup centre, plateau (eq. 2)".into(),
        unit: "um",
        estimate: rig.plateau.thickness_um,
        simulated: None,
        note: format!(
            "not resolved: the run's cells are {:.0} um, the first face {:.0} um off the floor; the wall function models the layer",
            cell_size_mm * 1e3,
            cell_size_mm * 5e2
        ),
    });
    rows
}

#[cfg(test)]
mod beside_tests {
    use super::*;

    /// The rows read the run's own numbers (s -> ms) and keep the estimate's, with the case's
    /// release only.
    #[test]
    fn beside_run_reads_the_summary_in_ms_next_to_the_case_release_rows() {
        let loaded = crate::case::load(std::path::Path::new(concat!(env!("CARGO_MANIFEST_DIR"), "/cases/nexthaler_60lpm_0.3s.toml")), &[]).expect("case");
        let mut drive = crate::profile::build(&loaded.case.drive, &loaded.base_dir).expect("drive");
        drive.extend_horizon(loaded.case.case.end_time_s);
        let report = estimate(&loaded.case, &drive);
        let summary = serde_json::json!({"dose_protector_time_s": 0.0381, "fines_peak_time_s": 0.0535, "fines_time_to_50_percent_emitted_s": 0.06});
        let rows = beside_run(&report, &summary, 1.0);
        assert_eq!(rows.len(), 1 + 2 * 2 + 1, "opening, two case-release rows twice, the layer: {rows:?}");
        assert!((rows[0].simulated.unwrap() - 38.1).abs() < 1e-9 && (rows[0].estimate.unwrap() - 38.1).abs() < 0.1, "{:?}", rows[0]);
        assert!((rows[1].simulated.unwrap() - 53.5).abs() < 1e-9 && (rows[2].simulated.unwrap() - 60.0).abs() < 1e-9);
        let case_rows: Vec<_> = report.rig.as_ref().unwrap().residence.iter().filter(|r| r.is_case_release).collect();
        assert_eq!(rows[1].estimate, case_rows[0].exit_time_with_boundary_layer_s.map(|t| t * 1e3));
        assert_eq!(rows[5].simulated, None);
    }
}
