//! The step: second-order Runge-Kutta (Heun) with a projection in each stage, bounded TVD
//! advection, explicit interior viscosity and a point-implicit wall-shear term.
//!
//! ## Equations
//! Incompressible Navier-Stokes with a body acceleration `g` (used to drive periodic channels):
//!
//! ```text
//!   du/dt + div(u u) = -grad(p)/rho + nu lap(u) + g,      div(u) = 0.
//! ```
//!
//! ## Space: staggered (MAC) grid with an embedded boundary
//! `u` lives on x-faces, `v` on y-faces, `w` on z-faces, `p` at cell centres (see `domain`).
//!
//! - *Which velocities are unknowns.* A face velocity is an unknown (an "active" face) when its
//!   aperture is positive and its centre is in the fluid (the SDF, interpolated linearly from the
//!   two cell centres, is positive). Faces inside walls hold 0, faces on a velocity patch its
//!   value; they are not updated.
//! - *Continuity and pressure* (finite volume, Cartesian cut cell: Kirkpatrick, Armfield & Kent,
//!   J. Comput. Phys. 184 (2003) 1; Basilisk `embed`): the net outflow of cell `c` is
//!   `sum_f A_f u_f . n_f h^2`, with `A_f` the aperture. The projection `u <- u* - dt/rho grad(phi)`
//!   with `grad` the plain two-point difference on the face makes that zero when
//!   `sum_f A_f active_f (phi_nb - phi_c) = (rho h / dt) sum_f A_f u*_f . n_f`: the Poisson
//!   coefficients are the apertures of the active faces (`poisson`). A face with a prescribed
//!   pressure is half a cell from its cell centre. The projected field is discretely
//!   divergence-free to the Poisson tolerance, so the flux through any closed set of faces
//!   balances, and the flow rate through a cut inlet counts only its open area.
//! - *Viscosity* (`nu lap(u)`): the 7-point Laplacian at each face centre. Where the neighbour in
//!   direction `d` is not an unknown, the wall lies between the two points at the fraction
//!   `theta = phi_f / (phi_f - phi_nb)` of the spacing (1 where the neighbour is a prescribed face
//!   value, 1/2 for a wall on a side of the box), and the neighbour is replaced by the linear
//!   extrapolation through the wall value `u_w` (Gibou, Fedkiw, Cheng & Kang, J. Comput. Phys. 176
//!   (2002) 205): the term becomes the wall shear `(u_w - u_f) / (theta h^2)`. This is first order
//!   locally and second order in the solution (measured in `tests/fluid.rs`: 1.97-1.99 for a plane
//!   channel with cut walls; 1.2-1.9 for a round pipe, whose cut pattern changes with h). `theta`
//!   is clipped at `THETA_MIN`. At a pressure side the tangential velocity has zero normal gradient.
//! - *Eddy viscosity.* With a cell field `nu_t` (`set_eddy_viscosity`), each link of the
//!   Laplacian carries `nu + nu_t` at the point it crosses (the cell centre along the component's
//!   own axis, the mean of the four cells around the edge otherwise) and the wall term `nu_t` of
//!   the face: `div((nu + nu_t) grad u)`, plus the transpose part `div(nu_t (grad u)^T)`, so the
//!   Reynolds stress is `nu_t (grad u + grad u^T)`: `nu_t d_a u_a` at the two cell centres across
//!   the face and `nu_t d_a u_d` on the same edges (same `nu_t`) as the Laplacian's links, left out
//!   on an edge whose `d`-faces are not both unknowns (next to walls the wall term carries the
//!   shear). It vanishes for uniform `nu_t` in a divergence-free field and for unidirectional
//!   flows; without it a rotating core whose `nu_t` varies with radius feels a spurious torque
//!   `-(d nu_t/dr) u_theta / r` (for a rigid rotation the full stress is zero, the Laplacian
//!   form's is not: test `rigid_rotation_carries_no_eddy_stress`).
//! - *Momentum sources* (`set_momentum_source`): `s_f - beta_f u_f` per face, for the particle
//!   drag of the coupling (DESIGN.md §4: semi-implicit drag) or a porous resistance; `beta u` is
//!   implicit with the wall shear (Crank-Nicolson in stage 2: stable for any `beta dt`, but for
//!   `beta dt >> 2` a drag transient decays by only `|1 - beta dt/2| / (1 + beta dt/2)` per step).
//! - *Advection* (`div(u u)`): conservative fluxes on the faces of each velocity control volume;
//!   advecting velocity the mean of the two neighbouring normal velocities, transported velocity
//!   reconstructed from the upwind side with a TVD limiter (van Leer 1974 or Koren 1993), so the
//!   scheme is second order where the field is smooth and bounded at extrema, or by QUICK
//!   (Leonard 1979; the upwind-biased parabola, unbounded, second order at extrema too: a face
//!   value from point values is third order, its flux difference second). Outside the box the
//!   transported value has zero gradient (only the limiter sees it; the flux through a wall is
//!   zero because its normal velocity is).
//!
//! Cut cells keep the full-cell momentum volume (the fluid fraction enters diagnostics only), an
//! approximation of the same order as the wall treatment, with no small-cell time-step limit.
//!
//! ## Time: Heun's method with a projection per stage
//! With `F` the explicit terms (advection, interior viscosity, body force) and
//! `W(u) = nu/h^2 (s - c u)` the wall-shear terms (`c = sum 1/theta`, `s = sum u_w/theta`):
//!
//! ```text
//!   stage 1:  u1 (1 + dt nu c/h^2) = u^n + dt (F(u^n) - G p^n / rho) + dt nu s/h^2,
//!             project -> u1 divergence-free, p1 = p^n + phi1
//!   stage 2:  u^{n+1} (1 + dt nu c/(2h^2)) = u^n + dt/2 (F(u^n) + F(u1)) + dt/2 W(u^n)
//!                                            + dt nu s/(2 h^2) - dt G p1 / rho,
//!             project -> u^{n+1}, p^{n+1} = p1 + phi2
//! ```
//!
//! i.e. Heun for `F` and Crank-Nicolson for `W` (second order; A-stable for the stiff wall term
//! when `theta` is small), with the incremental pressure in each predictor (the projection then
//! only solves for the increment).
//! The implicit factor divides the whole predictor, `-G p / rho` included, which keeps the
//! steady state independent of dt; where the pressure is out of balance with the forcing (the
//! first step from p = 0) the divided predictor next to a wall is not exactly a gradient, and a
//! remnant of order `dt nu / (theta h^2)` of the imbalance survives the projection and then
//! decays (measured: 3.6e-6 g dt, test `hydrostatic_fluid_stays_at_rest`).
//! Each stage ends divergence-free, which makes the velocity second order in time (Sanderse & Koren, J. Comput. Phys. 231 (2012) 3041). Prescribed
//! pressures are taken at `t^{n+1}` in both stages (the pressure is the Lagrange multiplier of the
//! constraint, not a state).
//!
//! With `Projection::Final` stage 1 is not projected (`p1 = p^n`, `u1` is not divergence-free):
//! one pressure solve per step instead of two. The steady state is the same (at a
//! fixed point `u1 = u^n` and both forms reduce to it); the velocity is still second order in
//! time, but its error constant on Taylor-Green 32^2 is about 500 times that of the projected
//! stages (tests/fluid.rs `taylor_green_time_order_is_two`); on the rig's 60/0.3 start-up the
//! flow rate differs by 5e-4 (VALIDATION.md, "One projection per step").
//!
//! ## Time step
//! `dt = min(dt_max, cfl h / max|u_f|, diffusion_number h^2 / (2 D (nu + max nu_t)))`, `D` the
//! number of axes with more than one cell: the explicit advection limit of Heun with TVD fluxes, and the stability
//! limit of the explicit interior Laplacian (the wall terms are implicit). The limit that bound
//! the step is reported.

use serde::{Deserialize, Serialize};

use super::domain::{FluidDomain, PatchBc, Side};
use super::poisson::{PoissonParams, PoissonSolver};
use super::FluidError;
use super::par::{self, for_each, for_rows};
use crate::Vec3;

/// Smallest wall fraction `theta` of a spacing used in the wall-shear term.
pub const THETA_MIN: f64 = 0.01;

const NONE: u32 = u32::MAX;

/// Face reconstruction of the momentum advection (case file: `fluid.limiter = "van_leer" |
/// "koren" | "quick"`). The first two are bounded (TVD) and fall to first order at an extremum,
/// e.g. the peak of a vortex's tangential velocity; QUICK is unbounded and keeps its order there.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Limiter {
    /// psi(r) = (r + |r|) / (1 + |r|) (van Leer 1974).
    VanLeer,
    /// psi(r) = max(0, min(2r, (1 + 2r)/3, 2)) (Koren 1993): third-order where smooth.
    Koren,
    /// psi(r) = (3 + r) / 4, q_f = (3 q_d + 6 q_c - q_u) / 8 (Leonard 1979): the face value is
    /// third order, the flux difference second (point values on the MAC grid). With Heun's step
    /// it is linearly stable up to a 1D Courant number of 0.8 (amplification factor of the pure
    /// advection), against 0.5 for the unlimited second-order upwind.
    Quick,
}

/// Where Heun's step projects onto divergence-free fields (case file: `fluid.projection =
/// "each_stage" | "final"`).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Projection {
    /// After the predictor and after the corrector: two pressure solves per step.
    #[default]
    EachStage,
    /// After the corrector only: the predictor keeps the pressure of the step's start and is
    /// not projected, one pressure solve per step (the incremental pressure-correction form of
    /// the same Heun step; still second order in time, measured in tests/fluid.rs).
    Final,
}

/// Physical and numerical parameters of a step (SI).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidParams {
    pub density_kg_m3: f64,
    pub viscosity_pa_s: f64,
    /// Body force per unit mass (m/s^2), e.g. a pressure gradient -dp/dx / rho in a periodic pipe.
    pub body_acceleration_m_s2: Vec3,
    /// Courant number bound: dt <= cfl h / max|u_f|.
    pub cfl: f64,
    /// Fraction of the explicit viscous limit h^2 / (2 D nu). 0.5 by default: at 0.8, with the
    /// advective Courant number near its bound too, Heun's stability region is left by the
    /// highest modes and the limiter turns that into noise (measured on Taylor-Green at 64^2).
    pub diffusion_number: f64,
    /// Upper bound of dt (s).
    pub dt_max_s: f64,
    pub limiter: Limiter,
    #[serde(default)]
    pub projection: Projection,
    pub pressure: PoissonParams,
    /// Pressure solve also stops when ||r||_2 <= this * max|u_f| * sqrt(cells) (the residual is
    /// a net face flux in m/s), so that round-off cannot stall a nearly solved projection.
    pub pressure_absolute_tolerance_relative_to_speed: f64,
}

impl Default for FluidParams {
    /// Air at 20 °C as in the paper (Table 3), cfl 0.5, 0.5 of the viscous limit, van Leer.
    fn default() -> Self {
        FluidParams {
            density_kg_m3: 1.16,
            viscosity_pa_s: 18.27e-6,
            body_acceleration_m_s2: Vec3::zeros(),
            cfl: 0.5,
            diffusion_number: 0.5,
            dt_max_s: 1e-3,
            limiter: Limiter::VanLeer,
            projection: Projection::EachStage,
            pressure: PoissonParams::default(),
            pressure_absolute_tolerance_relative_to_speed: 1e-12,
        }
    }
}

impl FluidParams {
    pub fn kinematic_viscosity_m2_s(&self) -> f64 {
        self.viscosity_pa_s / self.density_kg_m3
    }
}

/// The fluid state: plain data. A checkpoint is this alone.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct FluidState {
    /// x-velocity on x-faces (m/s), (nx+1) ny nz.
    pub u_face_x: Vec<f64>,
    /// y-velocity on y-faces (m/s), nx (ny+1) nz.
    pub v_face_y: Vec<f64>,
    /// z-velocity on z-faces (m/s), nx ny (nz+1).
    pub w_face_z: Vec<f64>,
    /// Pressure at cell centres (Pa, relative to ambient).
    pub p_cell_pa: Vec<f64>,
    /// The last projection's correction potential psi per cell (m/s times a cell, the step's
    /// pressure increment times dt / (rho h)): the next projection's Poisson solve starts from
    /// it. Empty (a checkpoint written before it existed) starts from zero.
    #[serde(default)]
    pub pressure_correction: Vec<f64>,
    pub time_s: f64,
}

impl FluidState {
    /// Fluid at rest at zero (ambient) pressure, time 0.
    pub fn at_rest(domain: &FluidDomain) -> FluidState {
        let size = |a: usize| domain.face_dims(a).iter().product::<usize>();
        FluidState {
            u_face_x: vec![0.0; size(0)],
            v_face_y: vec![0.0; size(1)],
            w_face_z: vec![0.0; size(2)],
            p_cell_pa: vec![0.0; domain.n_cells_total()],
            pressure_correction: vec![0.0; domain.n_cells_total()],
            time_s: 0.0,
        }
    }

    /// The face velocity component along `axis`.
    pub fn velocity(&self, axis: usize) -> &[f64] {
        match axis {
            0 => &self.u_face_x,
            1 => &self.v_face_y,
            _ => &self.w_face_z,
        }
    }

    pub fn velocity_mut(&mut self, axis: usize) -> &mut Vec<f64> {
        match axis {
            0 => &mut self.u_face_x,
            1 => &mut self.v_face_y,
            _ => &mut self.w_face_z,
        }
    }
}

/// Convergence control of `FluidSolver::run_to_steady`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SteadyParams {
    /// Stop when max|du/dt| / max|u| (1/s) is below this.
    pub tolerance_per_s: f64,
    pub max_steps: usize,
    /// Give up at this (pseudo-)time (s).
    pub max_time_s: f64,
}

/// Outcome of a converged steady run.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct SteadyReport {
    pub steps: usize,
    pub time_s: f64,
    /// max|du/dt| / max|u| at the last step (1/s).
    pub change_rate_per_s: f64,
}

/// Which limit set the step.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum DtLimit {
    Advection,
    Diffusion,
    Cap,
}

/// What one step did.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    pub dt_s: f64,
    /// Time at the end of the step (s).
    pub time_s: f64,
    pub dt_limit: DtLimit,
    /// dt max|u_f| / h with the speed at the start of the step.
    pub courant: f64,
    /// dt nu / h^2.
    pub diffusion_number: f64,
    /// Largest face velocity component after the step (m/s).
    pub max_face_speed_m_s: f64,
    /// Largest net outflow of a cell per unit cell volume after the step, |sum A u.n| / h (1/s).
    pub divergence_max_per_s: f64,
    /// CG iterations of the step's pressure solves (two, or one with `Projection::Final`).
    pub pressure_iterations: usize,
    /// Largest relative residual of the step's pressure solves.
    pub pressure_residual: f64,
    /// Wall time of the stages of this step.
    pub stage_times: StageTimes,
}

/// Wall time (s) spent in the stages of one step.
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct StageTimes {
    /// Explicit terms and predictors of both stages.
    pub momentum_s: f64,
    /// The projections (Poisson solves and corrections).
    pub pressure_s: f64,
    /// Input and output checks (finiteness, divergence, dt).
    pub checks_s: f64,
}

/// Geometry of one velocity component's face grid.
struct Component {
    axis: usize,
    dims: [usize; 3],
    active: Vec<bool>,
    /// Periodic copy of face 0 along this component's own axis.
    mirror: Vec<bool>,
    /// The faces with `mirror` set (none unless this axis is periodic).
    mirror_faces: Vec<u32>,
    aperture: Vec<f64>,
    /// Regular neighbours (unknowns) in -x, +x, -y, +y, -z, +z for the interior Laplacian.
    lap_nbr: Vec<[u32; 6]>,
    /// Active faces whose advection stencil along x needs no wrap or clamp (two faces either
    /// side) and which have cells on both sides along their own axis: runs of them along x take
    /// the strided path of `explicit_terms_with` (`PlainRuns`), whose offsets along y and z are
    /// the same for the whole row.
    plain: Vec<bool>,
    /// Active faces with a cell on either side along their axis (no periodic wrap: the cells are
    /// the face's own coordinates and one cell below) and no wall link: the momentum update
    /// and the projection take their cells from the row instead of `cell_lo` / `cell_hi`, and
    /// skip the wall terms.
    interior: Vec<bool>,
    /// Faces whose six Laplacian neighbours (along the non-uniform axes) are all unknowns at
    /// the plain offsets: no wall link to leave out.
    lap_regular: Vec<bool>,
    /// Per row of the face grid (fixed j, k), the range `lo..hi` of i that holds every active
    /// face of the row (empty when none): the row loops of the explicit terms and the momentum
    /// update sweep only that range (on a device in its bounding box most rows are mostly solid).
    span: Vec<[usize; 2]>,
    /// sum 1/theta over wall links.
    wall_coef: Vec<f64>,
    /// sum u_w/theta over wall links (m/s), from `wall_links`.
    wall_src: Vec<f64>,
    /// Wall links to moving walls: (face, patch, 1/theta).
    wall_links: Vec<(u32, u16, f64)>,
    /// Value of each non-active face (m/s), from `fixed_links` (0 elsewhere).
    fixed_value: Vec<f64>,
    fixed_links: Vec<(u32, u16)>,
    /// Cells below and above each face along the axis (NONE on a non-periodic side) and the patch
    /// of boundary faces.
    cell_lo: Vec<u32>,
    cell_hi: Vec<u32>,
    boundary_patch: Vec<u16>,
}

impl Component {
    /// For row `row` of the face grid on a grid of `n` cells: its first face, the cell at that
    /// face's coordinates and the cell-index step along the axis. An `interior` face i of the
    /// row lies between cells `cell0 + i - step` and `cell0 + i`.
    fn row_cells(&self, row: usize, n: [usize; 3]) -> (usize, usize, usize) {
        let dims = self.dims;
        let cell0 = n[0] * (row % dims[1] + n[1] * (row / dims[1]));
        (row * dims[0], cell0, [1, n[0], n[0] * n[1]][self.axis])
    }

    fn index(&self, c: [usize; 3]) -> usize {
        c[0] + self.dims[0] * (c[1] + self.dims[1] * c[2])
    }

    /// The faces at coordinate `index` along the component's own axis, in increasing order.
    fn plane_faces(&self, index: usize) -> impl Iterator<Item = usize> + '_ {
        let (d, a) = (self.dims, self.axis);
        let range = move |b: usize| if b == a { index..index + 1 } else { 0..d[b] };
        range(2).flat_map(move |k| range(1).flat_map(move |j| range(0).map(move |i| i + d[0] * (j + d[1] * k))))
    }
    fn coords(&self, f: usize) -> [usize; 3] {
        let i = f % self.dims[0];
        let r = f / self.dims[0];
        [i, r % self.dims[1], r / self.dims[1]]
    }
}

struct Work {
    u_n: [Vec<f64>; 3],
    f_n: [Vec<f64>; 3],
    /// The corrector's new velocities, written beside the state and then swapped into it.
    u_next: [Vec<f64>; 3],
    rhs: Vec<f64>,
    /// One per block of rows of `explicit_terms_with` (`par::for_row_blocks`).
    edge_carry: Vec<RowScratch>,
}

/// The scratch of one block of rows of `explicit_terms_with`: the carried edge fluxes, and one
/// row of explicit terms for the fused corrector.
struct RowScratch {
    edges: EdgeCarry,
    terms: Vec<f64>,
}

/// The advective fluxes through the upper y and z edges of the plain runs of the rows done last
/// in a block of rows (`explicit_terms_with`): along y and z the upper edge of face (i, j, k) is
/// the lower edge of face (i, j + 1, k) (of (i, j, k + 1)), whose flux is the same function of
/// the same values when both rows have the plain offsets along that axis, so the next row takes
/// it from here instead of computing it again. Per axis the values by position (i along y; i +
/// nx j along z) and the row that wrote each, plus one (0: none in this block).
struct EdgeCarry {
    flux: [Vec<f64>; 2],
    row: [Vec<u32>; 2],
}

/// Workspace of the fluid step: geometry-derived tables and scratch, sized once in `new`.
pub struct FluidSolver {
    domain: FluidDomain,
    comps: [Component; 3],
    poisson: PoissonSolver,
    work: Work,
    patch_pressure_pa: Vec<f64>,
    pressure_functions: Vec<Option<Box<dyn Fn(f64) -> f64 + Send + Sync>>>,
    /// Eddy viscosity at cell centres (m^2/s), written by a turbulence model; zero when laminar.
    eddy_viscosity_cell_m2_s: Vec<f64>,
    eddy_viscosity_max_m2_s: f64,
    /// Eddy viscosity on the six Laplacian links (-x, +x, -y, ...) of each active face of each
    /// component (m^2/s), from `eddy_viscosity_cell_m2_s`: filled by `set_eddy_viscosity`, read
    /// by both stages' explicit terms. Empty until then.
    link_eddy_m2_s: [Vec<[f64; 6]>; 3],
    /// Per face of each component, bit 2 d + up: the edge along d (below the face, or above it
    /// for up = 1) of the eddy-viscosity transpose term has both its d-faces unknowns (active or
    /// periodic mirrors). From the geometry, once.
    transpose_known: [Vec<u8>; 3],
    /// Momentum source per face (m/s^2), explicit part; empty until set.
    source_face_m_s2: [Vec<f64>; 3],
    /// Momentum source per face, implicit coefficient beta (1/s): the source is -beta u.
    drag_face_per_s: [Vec<f64>; 3],
}

/// Wraps (periodic) or rejects a coordinate along an axis of extent `dim`; `n` cells.
#[inline]
fn wrap(x: isize, dim: usize, n: usize, periodic: bool) -> Option<usize> {
    if periodic {
        Some(x.rem_euclid(n as isize) as usize)
    } else if x >= 0 && (x as usize) < dim {
        Some(x as usize)
    } else {
        None
    }
}

/// Coordinates along an axis of n cells of the two cells either side of the face at x on that
/// axis's face grid (wrapped when periodic); None at a non-periodic side, where one is missing.
#[inline]
fn cells_along(x: usize, n: usize, periodic: bool) -> Option<(usize, usize)> {
    Some((wrap(x as isize - 1, n, n, periodic)?, wrap(x as isize, n, n, periodic)?))
}

/// The eddy-viscosity transpose term of the face at c of component a, on its edge along dd
/// below it (up = false) or above it: the two dd-faces (on component dd's face grid `dg`) that
/// bound that edge along a, in the cells at xs = (lower, upper) along a (`cells_along`).
#[inline]
fn transpose_edge_faces(c: [usize; 3], a: usize, xs: (usize, usize), dg: [usize; 3], dd: usize, up: bool) -> (usize, usize) {
    let base = |xa: usize| {
        let mut q = c;
        q[a] = xa;
        q[0] + dg[0] * (q[1] + dg[1] * q[2])
    };
    let off = if up { [1, dg[0], dg[0] * dg[1]][dd] } else { 0 };
    (base(xs.0) + off, base(xs.1) + off)
}

/// Wraps (periodic) or clamps (zero-gradient ghost).
#[inline]
fn wrap_clamp(x: isize, dim: usize, n: usize, periodic: bool) -> usize {
    if periodic { x.rem_euclid(n as isize) as usize } else { x.clamp(0, dim as isize - 1) as usize }
}

impl FluidSolver {
    /// Builds the tables for `domain` (validated first).
    pub fn new(domain: &FluidDomain) -> Result<FluidSolver, FluidError> {
        domain.validate()?;
        let n = domain.n_cells;
        let comps = [0, 1, 2].map(|a| Self::build_component(domain, a));
        // Poisson coefficients: apertures of active faces (mirrors are filled by the solver).
        let coef = [0, 1, 2].map(|a| {
            let c = &comps[a];
            (0..c.active.len()).map(|f| if c.active[f] { c.aperture[f] } else { 0.0 }).collect::<Vec<_>>()
        });
        let poisson = PoissonSolver::new(n, domain.periodic, coef);
        let transpose_known = [0, 1, 2].map(|a| Self::transpose_known(&comps, domain, a));
        let cells = domain.n_cells_total();
        let sizes = [0, 1, 2].map(|a| comps[a].active.len());
        let work = Work {
            u_n: sizes.map(|s| vec![0.0; s]),
            f_n: sizes.map(|s| vec![0.0; s]),
            u_next: sizes.map(|s| vec![0.0; s]),
            rhs: vec![0.0; cells],
            edge_carry: {
                // blocks of whole planes (`explicit_terms_with`): at most one per plane
                let row_len = n[0] + 1;
                let plane = (n[0] + 1) * (n[1] + 1);
                (0..=n[2])
                    .map(|_| RowScratch {
                        edges: EdgeCarry { flux: [vec![0.0; row_len], vec![0.0; plane]], row: [vec![0; row_len], vec![0; plane]] },
                        terms: vec![0.0; row_len],
                    })
                    .collect()
            },
        };
        let mut s = FluidSolver {
            domain: domain.clone(),
            comps,
            poisson,
            work,
            patch_pressure_pa: vec![0.0; domain.patches.len()],
            pressure_functions: (0..domain.patches.len()).map(|_| None).collect(),
            eddy_viscosity_cell_m2_s: vec![0.0; cells],
            eddy_viscosity_max_m2_s: 0.0,
            link_eddy_m2_s: Default::default(),
            transpose_known,
            source_face_m_s2: Default::default(),
            drag_face_per_s: Default::default(),
        };
        s.refresh_patch_values();
        Ok(s)
    }

    pub fn domain(&self) -> &FluidDomain {
        &self.domain
    }

    /// Number of multigrid levels of the pressure solver.
    pub fn pressure_levels(&self) -> usize {
        self.poisson.level_count()
    }

    /// Changes the value of a patch (not its kind).
    pub fn set_patch(&mut self, patch: u16, bc: PatchBc) -> Result<(), FluidError> {
        let old = self
            .domain
            .patches
            .get(patch as usize)
            .ok_or_else(|| FluidError::InvalidDomain(format!("no patch {patch}")))?;
        if std::mem::discriminant(old) != std::mem::discriminant(&bc) {
            return Err(FluidError::InvalidDomain(format!(
                "patch {patch} is {old:?}; its kind cannot change to {bc:?} after the solver is built"
            )));
        }
        self.domain.patches[patch as usize] = bc;
        self.refresh_patch_values();
        Ok(())
    }

    /// Sets the eddy viscosity nu_t at cell centres (m^2/s, finite, >= 0) added to the molecular
    /// viscosity in the viscous term (a turbulence model's output; zero, the default, is laminar).
    pub fn set_eddy_viscosity(&mut self, nu_t_cell_m2_s: &[f64]) -> Result<(), FluidError> {
        if nu_t_cell_m2_s.len() != self.eddy_viscosity_cell_m2_s.len() {
            return Err(FluidError::InvalidParams(format!(
                "eddy viscosity has {} entries, the grid {} cells",
                nu_t_cell_m2_s.len(),
                self.eddy_viscosity_cell_m2_s.len()
            )));
        }
        if let Some(v) = nu_t_cell_m2_s.iter().find(|v| !(v.is_finite() && **v >= 0.0)) {
            return Err(FluidError::InvalidParams(format!("eddy viscosity {v} is not finite and >= 0")));
        }
        self.eddy_viscosity_cell_m2_s.copy_from_slice(nu_t_cell_m2_s);
        self.eddy_viscosity_max_m2_s = nu_t_cell_m2_s.iter().fold(0.0, |m: f64, v| m.max(*v));
        let (n, per) = (self.domain.n_cells, self.domain.periodic);
        let stride = [1, n[0] as isize, (n[0] * n[1]) as isize];
        // offset of the cell index from coordinate x to x - 1 (up: x + 1) along axis dd, wrapped
        // or 0 where clamped (a face on the box side sees its own cell there)
        let shift = |dd: usize, x: usize, up: bool| -> isize {
            match wrap(x as isize + if up { 1 } else { -1 }, n[dd], n[dd], per[dd]) {
                Some(xn) => (xn as isize - x as isize) * stride[dd],
                None => 0,
            }
        };
        for (comp, links) in self.comps.iter().zip(&mut self.link_eddy_m2_s) {
            links.resize(comp.active.len(), [0.0; 6]);
            let nu_t = &self.eddy_viscosity_cell_m2_s;
            // the shifts along x of the cells at x = i (i < n[0]: the faces of components 1 and 2)
            let x_shift = |i: usize| if i >= 1 && i + 1 < n[0] { [-1, 1] } else { [shift(0, i, false), shift(0, i, true)] };
            for_rows(links, comp.dims[0], |row, out| {
                // across the component's own axis the face grid's coordinates are the cells'
                let c = [0, row % comp.dims[1], row / comp.dims[1]];
                let row_shift = [1, 2].map(|dd| [shift(dd, c[dd], false), shift(dd, c[dd], true)]);
                let [lo, hi] = comp.span[row];
                // The upper x link of the face before, when it was done and shares its cells:
                // the same four cells summed in an order that differs only within pairs (a + b
                // and b + a are the same value), so the same value. (Along a row the faces' cell
                // coordinate along the axis is fixed: either every face has both its cells or none.)
                let mut x_up_before: Option<(usize, f64)> = None;
                for (i, l) in out.iter_mut().enumerate().take(hi).skip(lo) {
                    let f = i + comp.dims[0] * row;
                    if !comp.active[f] {
                        continue;
                    }
                    let (cell_lo, cell_hi) = (comp.cell_lo[f], comp.cell_hi[f]);
                    if cell_lo != NONE && cell_hi != NONE {
                        // both cells along the axis: `edge_eddy_viscosity`'s four-cell mean, the
                        // cells' own values read once
                        let (cl, ch) = (cell_lo as isize, cell_hi as isize);
                        let (nl, nh) = (nu_t[cl as usize], nu_t[ch as usize]);
                        let edge = |sh: isize| {
                            let mut s = 0.0;
                            s += nl + nu_t[(cl + sh) as usize];
                            s += nh + nu_t[(ch + sh) as usize];
                            s * 0.25
                        };
                        for dd in 0..3 {
                            if dd == comp.axis {
                                [l[2 * dd], l[2 * dd + 1]] = [nl, nh];
                                continue;
                            }
                            let [down, up] = if dd == 0 { x_shift(i) } else { row_shift[dd - 1] };
                            l[2 * dd] = match x_up_before {
                                Some((before, v)) if dd == 0 && before + 1 == i && down == -1 && x_shift(before)[1] == 1 => v,
                                _ => edge(down),
                            };
                            l[2 * dd + 1] = edge(up);
                        }
                        if comp.axis != 0 {
                            x_up_before = Some((i, l[1]));
                        }
                        continue;
                    }
                    for (dir, l) in l.iter_mut().enumerate() {
                        let (dd, up) = (dir / 2, dir % 2 == 1);
                        *l = if dd == comp.axis {
                            let cell = if up { comp.cell_hi[f] } else { comp.cell_lo[f] };
                            if cell != NONE { nu_t[cell as usize] } else { Self::face_eddy_viscosity(comp, nu_t, f) }
                        } else {
                            let sh = if dd == 0 { x_shift(i) } else { row_shift[dd - 1] };
                            Self::edge_eddy_viscosity(comp, nu_t, f, sh[usize::from(up)])
                        };
                    }
                }
            });
        }
        Ok(())
    }

    /// Eddy viscosity on the link from face f of `comp` across an edge, to the face whose cells
    /// are `shift` further in the cell index: the mean of the (two or four) cells around the
    /// edge. (Along the component's own axis a link crosses a cell centre and takes its value.)
    #[inline]
    fn edge_eddy_viscosity(comp: &Component, nu_t: &[f64], f: usize, shift: isize) -> f64 {
        let mut s = 0.0;
        let mut m = 0;
        for cell in [comp.cell_lo[f], comp.cell_hi[f]] {
            if cell != NONE {
                s += nu_t[cell as usize] + nu_t[(cell as isize + shift) as usize];
                m += 2;
            }
        }
        // the mean of 2 or 4 values: 1/2 and 1/4 are exact, so this is s / m to the bit
        s * if m == 4 { 0.25 } else { 0.5 }
    }

    /// Sets a momentum source on the faces of component `axis` (a particle drag, a porous
    /// resistance): the acceleration `explicit_m_s2[f] - implicit_per_s[f] u_f`. The first part is
    /// explicit, the second implicit like the wall shear (backward Euler in stage 1, Crank-Nicolson
    /// in stage 2), so a stiff drag (beta dt >> 1, a packed bed) stays stable. Arrays are on the
    /// face grid of `axis`; `implicit_per_s` must be finite and >= 0.
    pub fn set_momentum_source(&mut self, axis: usize, explicit_m_s2: &[f64], implicit_per_s: &[f64]) -> Result<(), FluidError> {
        let size = self.comps.get(axis).map(|c| c.active.len()).ok_or_else(|| FluidError::InvalidParams(format!("axis {axis}")))?;
        if explicit_m_s2.len() != size || implicit_per_s.len() != size {
            return Err(FluidError::InvalidParams(format!(
                "momentum source on axis {axis}: {} and {} entries, the face grid has {size}",
                explicit_m_s2.len(),
                implicit_per_s.len()
            )));
        }
        if explicit_m_s2.iter().any(|v| !v.is_finite()) || implicit_per_s.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
            return Err(FluidError::InvalidParams(format!("momentum source on axis {axis} is not finite (or beta < 0)")));
        }
        self.source_face_m_s2[axis].clear();
        self.source_face_m_s2[axis].extend_from_slice(explicit_m_s2);
        self.drag_face_per_s[axis].clear();
        self.drag_face_per_s[axis].extend_from_slice(implicit_per_s);
        Ok(())
    }

    /// Removes all momentum sources.
    pub fn clear_momentum_sources(&mut self) {
        for a in 0..3 {
            self.source_face_m_s2[a].clear();
            self.drag_face_per_s[a].clear();
        }
    }

    /// Eddy viscosity on face f of `comp`: the mean of its (one or two) cells.
    #[inline]
    fn face_eddy_viscosity(comp: &Component, nu_t: &[f64], f: usize) -> f64 {
        let (lo, hi) = (comp.cell_lo[f], comp.cell_hi[f]);
        match (lo != NONE, hi != NONE) {
            (true, true) => 0.5 * (nu_t[lo as usize] + nu_t[hi as usize]),
            (true, false) => nu_t[lo as usize],
            (false, true) => nu_t[hi as usize],
            _ => 0.0,
        }
    }

    /// Sets the value of a pressure patch (Pa) for the steps to come: the drive of a run sets it
    /// before each step to its value at the end of that step.
    pub fn set_patch_pressure(&mut self, patch: u16, pressure_pa: f64) -> Result<(), FluidError> {
        match self.domain.patches.get_mut(patch as usize) {
            Some(PatchBc::Pressure { pressure_pa: p }) if pressure_pa.is_finite() => {
                *p = pressure_pa;
                self.patch_pressure_pa[patch as usize] = pressure_pa;
                Ok(())
            }
            Some(PatchBc::Pressure { .. }) => Err(FluidError::InvalidParams(format!("pressure {pressure_pa} Pa on patch {patch} is not finite"))),
            other => Err(FluidError::InvalidDomain(format!("patch {patch} is {other:?}, not a pressure patch"))),
        }
    }

    /// Makes a pressure patch follow `p(t)` (Pa), evaluated at the end time of each step.
    pub fn set_pressure_function(
        &mut self,
        patch: u16,
        pressure_pa: Box<dyn Fn(f64) -> f64 + Send + Sync>,
    ) -> Result<(), FluidError> {
        match self.domain.patches.get(patch as usize) {
            Some(PatchBc::Pressure { .. }) => {
                self.pressure_functions[patch as usize] = Some(pressure_pa);
                Ok(())
            }
            other => Err(FluidError::InvalidDomain(format!("patch {patch} is {other:?}, not a pressure patch"))),
        }
    }

    fn refresh_patch_values(&mut self) {
        for (p, bc) in self.domain.patches.iter().enumerate() {
            if let PatchBc::Pressure { pressure_pa } = bc {
                self.patch_pressure_pa[p] = *pressure_pa;
            }
        }
        let vel = |p: u16, a: usize| match &self.domain.patches[p as usize] {
            PatchBc::Velocity { velocity_m_s } => velocity_m_s[a],
            _ => 0.0,
        };
        for a in 0..3 {
            // only faces named in the link lists carry patch values: reset and refill those
            let c = &mut self.comps[a];
            for &(f, _, _) in &c.wall_links {
                c.wall_src[f as usize] = 0.0;
            }
            for &(f, p, w) in &c.wall_links {
                c.wall_src[f as usize] += w * vel(p, a);
            }
            for &(f, p) in &c.fixed_links {
                c.fixed_value[f as usize] = vel(p, a);
            }
        }
    }

    fn build_component(d: &FluidDomain, a: usize) -> Component {
        let n = d.n_cells;
        let dims = d.face_dims(a);
        let size = dims.iter().product::<usize>();
        let per = d.periodic;
        let cell = |c: [usize; 3]| c[0] + n[0] * (c[1] + n[1] * c[2]);
        let aperture = d.aperture(a).to_vec();
        let mut comp = Component {
            axis: a,
            dims,
            active: vec![false; size],
            mirror: vec![false; size],
            mirror_faces: Vec::new(),
            aperture,
            lap_nbr: vec![[NONE; 6]; size],
            plain: vec![false; size],
            interior: vec![false; size],
            lap_regular: vec![false; size],
            span: Vec::new(),
            wall_coef: vec![0.0; size],
            wall_src: vec![0.0; size],
            wall_links: Vec::new(),
            fixed_value: vec![0.0; size],
            fixed_links: Vec::new(),
            cell_lo: vec![NONE; size],
            cell_hi: vec![NONE; size],
            boundary_patch: vec![0; size],
        };
        let mut phi_face = vec![0.0; size];
        let mut fixed_patch: Vec<Option<u16>> = vec![None; size];
        for f in 0..size {
            let c = comp.coords(f);
            let lo = wrap(c[a] as isize - 1, n[a], n[a], per[a]);
            let hi = if c[a] < n[a] { Some(c[a]) } else if per[a] { Some(0) } else { None };
            let cell_at = |x: usize| {
                let mut q = c;
                q[a] = x;
                cell(q)
            };
            let mut phi = 0.0;
            let mut cnt = 0.0;
            if let Some(x) = lo {
                comp.cell_lo[f] = cell_at(x) as u32;
                phi += d.wall_distance_cell_m[cell_at(x)];
                cnt += 1.0;
            }
            if let Some(x) = hi {
                comp.cell_hi[f] = cell_at(x) as u32;
                phi += d.wall_distance_cell_m[cell_at(x)];
                cnt += 1.0;
            }
            phi /= cnt;
            phi_face[f] = phi;
            let open = comp.aperture[f] > 0.0 && phi > 0.0;
            if per[a] && c[a] == n[a] {
                comp.mirror[f] = true;
            } else if !per[a] && (c[a] == 0 || c[a] == n[a]) {
                let side = Side::from_axis(a, c[a] == n[a]);
                let mut q = c;
                q[a] = if c[a] == 0 { 0 } else { n[a] - 1 };
                let patch = d.boundary_patch[side.index()][d.boundary_face_index(side, q)];
                comp.boundary_patch[f] = patch;
                match d.patches[patch as usize] {
                    PatchBc::Pressure { .. } => comp.active[f] = open,
                    PatchBc::Wall => {}
                    PatchBc::Velocity { .. } => {
                        fixed_patch[f] = Some(patch);
                        comp.fixed_links.push((f as u32, patch));
                    }
                }
            } else {
                comp.active[f] = open;
            }
        }
        // A periodic mirror face is face 0: same aperture (whatever the caller filled in).
        let stride_a = [1, dims[0], dims[0] * dims[1]][a];
        comp.mirror_faces = (0..size as u32).filter(|f| comp.mirror[*f as usize]).collect();
        for &f in &comp.mirror_faces {
            let f = f as usize;
            comp.aperture[f] = comp.aperture[f - n[a] * stride_a];
        }
        // Neighbour classification of the unknowns.
        for f in 0..size {
            if !comp.active[f] {
                continue;
            }
            let c = comp.coords(f);
            for dir in 0..6 {
                let dd = dir / 2;
                let s: isize = if dir % 2 == 0 { -1 } else { 1 };
                let x = c[dd] as isize + s;
                match wrap(x, dims[dd], n[dd], per[dd]) {
                    Some(xn) => {
                        let mut q = c;
                        q[dd] = xn;
                        let nb = comp.index(q);
                        if nb == f {
                            continue; // one periodic cell: the neighbour is itself
                        }
                        if comp.active[nb] {
                            comp.lap_nbr[f][dir] = nb as u32;
                        } else {
                            let (pf, pn) = (phi_face[f], phi_face[nb]);
                            let theta = if pn < 0.0 { pf / (pf - pn) } else { 1.0 };
                            let w = 1.0 / theta.clamp(THETA_MIN, 1.0);
                            comp.wall_coef[f] += w;
                            if let Some(p) = fixed_patch[nb] {
                                comp.wall_links.push((f as u32, p, w));
                            }
                        }
                    }
                    None if dd == a => {} // open boundary face: zero gradient outward
                    None => {
                        // Tangential neighbour across a side of the box.
                        let side = Side::from_axis(dd, s > 0);
                        let mut patches = [0u16; 2];
                        let mut m = 0;
                        for xa in [c[a] as isize - 1, c[a] as isize] {
                            if let Some(xa) = wrap(xa, n[a], n[a], per[a]) {
                                let mut q = c;
                                q[a] = xa;
                                let p = d.boundary_patch[side.index()][d.boundary_face_index(side, q)];
                                if m < 2 && !(m == 1 && per[a] && n[a] == 1) {
                                    patches[m] = p;
                                    m += 1;
                                }
                            }
                        }
                        let pressure =
                            patches[..m].iter().any(|p| matches!(d.patches[*p as usize], PatchBc::Pressure { .. }));
                        if pressure || m == 0 {
                            continue;
                        }
                        // Wall half a cell away (theta = 1/2), wall velocity the mean of the patches.
                        comp.wall_coef[f] += 2.0;
                        for p in &patches[..m] {
                            comp.wall_links.push((f as u32, *p, 2.0 / m as f64));
                        }
                    }
                }
            }
        }
        let strides = [1, dims[0], dims[0] * dims[1]];
        let uniform_x = n[0] == 1 && per[0];
        for f in 0..size {
            let c = comp.coords(f);
            comp.plain[f] = comp.active[f] && c[a] >= 1 && c[a] < n[a] && (uniform_x || (c[0] >= 2 && c[0] + 2 < n[0]));
            comp.interior[f] = comp.active[f] && c[a] >= 1 && c[a] < n[a] && comp.wall_coef[f] == 0.0;
            comp.lap_regular[f] = (0..3).all(|dd| {
                let nb = &comp.lap_nbr[f][2 * dd..2 * dd + 2];
                (n[dd] == 1 && per[dd]) || (nb[0] as usize == f.wrapping_sub(strides[dd]) && nb[1] as usize == f + strides[dd])
            });
        }
        comp.span = comp
            .active
            .chunks(dims[0])
            .map(|row| match (row.iter().position(|x| *x), row.iter().rposition(|x| *x)) {
                (Some(lo), Some(hi)) => [lo, hi + 1],
                _ => [0, 0],
            })
            .collect();
        comp
    }

    /// `FluidSolver::transpose_known` of component a.
    fn transpose_known(comps: &[Component; 3], d: &FluidDomain, a: usize) -> Vec<u8> {
        let (n, per) = (d.n_cells, d.periodic);
        let comp = &comps[a];
        (0..comp.active.len())
            .map(|f| {
                let c = comp.coords(f);
                let Some(xs) = cells_along(c[a], n[a], per[a]) else {
                    return 0;
                };
                let mut bits = 0u8;
                for dd in (0..3).filter(|dd| *dd != a) {
                    let cd = &comps[dd];
                    let known = |g: usize| cd.active[g] || cd.mirror[g];
                    for up in [false, true] {
                        let (gl, gh) = transpose_edge_faces(c, a, xs, cd.dims, dd, up);
                        if known(gl) && known(gh) {
                            bits |= 1 << (2 * dd + usize::from(up));
                        }
                    }
                }
                bits
            })
            .collect()
    }

    /// Inactive faces get their fixed values, periodic mirrors the value of face 0.
    fn apply_fixed(comps: &[Component; 3], state: &mut FluidState) {
        for a in 0..3 {
            let c = &comps[a];
            let u = state.velocity_mut(a);
            for f in 0..u.len() {
                if !c.active[f] && !c.mirror[f] {
                    u[f] = c.fixed_value[f];
                }
            }
            Self::sync_mirrors(c, u);
        }
    }

    fn sync_mirrors(c: &Component, u: &mut [f64]) {
        let a = c.axis;
        let stride = match a {
            0 => 1,
            1 => c.dims[0],
            _ => c.dims[0] * c.dims[1],
        };
        let n_a = c.dims[a] - 1;
        for &f in &c.mirror_faces {
            let f = f as usize;
            u[f] = u[f - n_a * stride];
        }
    }

    /// The explicit terms F(u) = -div(u u) + nu lap_interior(u) + g for component `a`.
    fn explicit_terms(&mut self, state: &FluidState, a: usize, params: &FluidParams, out: &mut [f64]) {
        let mut carry = std::mem::take(&mut self.work.edge_carry);
        self.explicit_terms_into(state, a, params, out, &mut carry, None);
        self.work.edge_carry = carry;
    }

    /// `explicit_terms` into `out`, or with `corrector = Some((m, f_n))` each row's terms F_1
    /// kept in the block's scratch and the row's corrector update written to `out` at once,
    /// `m.row` with the Heun average `dt (f_n + F_1) / 2` (F_1 never goes through memory).
    fn explicit_terms_into(
        &self,
        state: &FluidState,
        a: usize,
        params: &FluidParams,
        out: &mut [f64],
        carry: &mut [RowScratch],
        corrector: Option<(&MomentumRows, &[f64])>,
    ) {
        match params.limiter {
            Limiter::VanLeer => self.explicit_terms_with::<VanLeer>(state, a, params, out, carry, corrector),
            Limiter::Koren => self.explicit_terms_with::<Koren>(state, a, params, out, carry, corrector),
            Limiter::Quick => self.explicit_terms_with::<Quick>(state, a, params, out, carry, corrector),
        }
    }

    fn explicit_terms_with<L: LimiterFn>(
        &self,
        state: &FluidState,
        a: usize,
        params: &FluidParams,
        out: &mut [f64],
        edge_carry: &mut [RowScratch],
        corrector: Option<(&MomentumRows, &[f64])>,
    ) {
        let comp = &self.comps[a];
        let n = self.domain.n_cells;
        let per = self.domain.periodic;
        let h = self.domain.cell_size_m;
        // Products with the reciprocals: a division per term would cost more than the stencils.
        let (inv_h, inv_h2) = (1.0 / h, 1.0 / (h * h));
        let nu = params.kinematic_viscosity_m2_s();
        let g = params.body_acceleration_m_s2[a];
        let dims_of = |b: usize| {
            let mut d = n;
            d[b] += 1;
            d
        };
        let dims_all = [dims_of(0), dims_of(1), dims_of(2)];
        let vel = [state.velocity(0), state.velocity(1), state.velocity(2)];
        let ua = vel[a];
        let da = comp.dims;
        let stride_a = [1isize, da[0] as isize, (da[0] * da[1]) as isize];
        let nx_f = da[0];
        let ny_f = da[1];
        let eddy = self.eddy_viscosity_max_m2_s > 0.0;
        let nu_t = &self.eddy_viscosity_cell_m2_s;
        let links = &self.link_eddy_m2_s[a];
        // The transpose part of the Reynolds stress, h^2 div(nu_t (grad u)^T) on face f:
        // sum_d D_d(nu_t D_a u_d), nu_t d_a u_a at the two cell centres for d = a, nu_t d_a u_d on
        // the two edges along d (the links of the Laplacian) otherwise. An edge whose d-faces are
        // not both unknowns (a wall or a patch beside it) is left out, as are uniform axes.
        let known = &self.transpose_known[a];
        let eddy_transpose = |f: usize, c: [usize; 3]| -> f64 {
            if n[a] == 1 && per[a] {
                return 0.0; // d_a of anything vanishes along a uniform axis
            }
            let mut t = 0.0;
            let (lo, hi) = (comp.cell_lo[f], comp.cell_hi[f]);
            if lo != NONE && hi != NONE {
                let along = |off: isize| {
                    let x = wrap_clamp(c[a] as isize + off, da[a], n[a], per[a]) as isize;
                    ua[(f as isize + (x - c[a] as isize) * stride_a[a]) as usize]
                };
                t += nu_t[hi as usize] * (along(1) - ua[f]) - nu_t[lo as usize] * (ua[f] - along(-1));
            }
            let Some(xs) = cells_along(c[a], n[a], per[a]) else {
                return t;
            };
            for dd in 0..3 {
                if dd == a || (n[dd] == 1 && per[dd]) {
                    continue;
                }
                let ud = vel[dd];
                for up in [false, true] {
                    let bit = 2 * dd + usize::from(up);
                    if known[f] & (1 << bit) != 0 {
                        let (gl, gh) = transpose_edge_faces(c, a, xs, dims_all[dd], dd, up);
                        let term = links[f][bit] * (ud[gh] - ud[gl]);
                        t += if up { term } else { -term };
                    }
                }
            }
            t
        };
        // The upwind-biased flux of u_a through an edge with advecting velocity `adv`.
        let flux = upwind_flux::<L>;
        let kernel = PlainRuns {
            a,
            n,
            per,
            stride: stride_a.map(|x| x as usize),
            dims_all,
            vel,
            links,
            lap_nbr: &comp.lap_nbr,
            lap_regular: &comp.lap_regular,
            eddy,
            nu_t,
            cell_lo: &comp.cell_lo,
            cell_hi: &comp.cell_hi,
            known,
            nu,
            inv_h,
            inv_h2,
            g,
        };
        // The explicit terms of any active face f at c: the faces that are not `plain` (within
        // two faces of an x side, or on a side along a), and the reference of `PlainRuns::run`.
        // `carry` is (face, flux through its upper x edge) of the face done last along this row.
        let general = |f: usize, c: [usize; 3], carry: &mut Option<(usize, f64)>| -> f64 {
            let mut div = 0.0;
            for dd in 0..3 {
                if n[dd] == 1 && per[dd] {
                    continue; // uniform along this axis
                }
                // u_a along dd at offsets -2..=2 (wrapped, or clamped: zero-gradient ghost)
                let x0 = c[dd] as isize;
                let line = |off: isize| -> f64 {
                    let x = wrap_clamp(x0 + off, da[dd], n[dd], per[dd]) as isize;
                    ua[(f as isize + (x - x0) * stride_a[dd]) as usize]
                };
                let q = [line(-2), line(-1), ua[f], line(1), line(2)];
                // advecting velocities at the lower (e = c[dd]) and upper (e = c[dd] + 1) edges:
                // the means of the dd-velocities on the two cells across face f along a
                let (adv_lo, adv_hi) = if dd == a {
                    (0.5 * (q[1] + q[2]), 0.5 * (q[2] + q[3]))
                } else {
                    let dg = dims_all[dd];
                    let ud = vel[dd];
                    let sg = [1, dg[0], dg[0] * dg[1]];
                    let mut lo = 0.0;
                    let mut hi = 0.0;
                    let mut m = 0.0;
                    for xa in [c[a] as isize - 1, c[a] as isize] {
                        if let Some(xa) = wrap(xa, n[a], n[a], per[a]) {
                            let mut q2 = c;
                            q2[a] = xa;
                            let base = q2[0] + dg[0] * (q2[1] + dg[1] * q2[2]);
                            lo += ud[base];
                            hi += ud[base + sg[dd]];
                            m += 1.0;
                        }
                    }
                    // x / 2 and x * 0.5 are the same correctly rounded value (m is 1 or 2)
                    let s = if m == 2.0 { 0.5 } else { 1.0 / m };
                    (lo * s, hi * s)
                };
                let hi = flux(adv_hi, q[1], q[2], q[3], q[4]);
                // Along x the lower edge of face i is the upper edge of face i - 1, whose
                // flux is the same function of the same values: carried over, not redone.
                let lo = match *carry {
                    Some((prev, v)) if dd == 0 && prev + 1 == c[0] => v,
                    _ => flux(adv_lo, q[0], q[1], q[2], q[3]),
                };
                if dd == 0 {
                    *carry = Some((c[0], hi));
                }
                div += hi - lo;
            }
            let mut lap = kernel.linked_laplacian(f);
            if eddy {
                lap += eddy_transpose(f, c);
            } else {
                lap *= nu;
            }
            -div * inv_h + lap * inv_h2 + g
        };
        // Blocks of whole planes, each done row by row in order with its own `EdgeCarry`.
        let plane = nx_f * ny_f;
        let rows_per_block = ny_f * par::TASK_LEN.div_ceil(plane);
        par::for_row_blocks(out, nx_f, rows_per_block, edge_carry, |first_row, block, scratch| {
            let RowScratch { edges: carry, terms } = scratch;
            carry.row[0][..nx_f].fill(0);
            carry.row[1][..plane].fill(0);
            for (r, out_row) in block.chunks_mut(nx_f).enumerate() {
                let row = first_row + r;
                let (o, target) = match corrector {
                    Some(_) => (&mut terms[..nx_f], Some(out_row)),
                    None => (out_row, None),
                };
                let (j, k) = (row % ny_f, row / ny_f);
                // The stencil offsets -2, -1, 1, 2 along each axis for this row's faces: wrapped or
                // clamped as in `general` along y and z (the same for the whole row), plain along x.
                let mut offsets = [[0isize; 4]; 3];
                for (dd, o) in offsets.iter_mut().enumerate() {
                    let x0 = [0, j, k][dd] as isize;
                    for (slot, off) in o.iter_mut().zip([-2, -1, 1, 2]) {
                        *slot = if dd == 0 {
                            off
                        } else {
                            wrap_clamp(x0 + off, da[dd], n[dd], per[dd]) as isize - x0
                        } * stride_a[dd];
                    }
                }
                let mut x_carry: Option<(usize, f64)> = None;
                // outside the row's span every face is inactive: no terms
                let [lo, hi] = comp.span[row];
                o[..lo].fill(0.0);
                o[hi.max(lo)..].fill(0.0);
                let mut i = lo;
                while i < hi {
                    let f = i + nx_f * row;
                    if comp.plain[f] {
                        let mut end = i + 1;
                        while end < hi && comp.plain[end + nx_f * row] {
                            end += 1;
                        }
                        kernel.run::<L>(&offsets, f, [i, j, k], row, carry, &mut o[i..end]);
                        x_carry = None;
                        i = end;
                    } else {
                        o[i] = if comp.active[f] { general(f, [i, j, k], &mut x_carry) } else { 0.0 };
                        i += 1;
                    }
                }
                if let (Some((m, fnn)), Some(target)) = (corrector, target) {
                    let half_dt = 0.5 * m.dt;
                    m.row(row, target, true, |f, i| half_dt * (fnn[f] + o[i]));
                }
            }
        });
    }

    /// The momentum update of component a's faces (`MomentumRows`), with the pressure of `p`,
    /// weight `theta` on the implicit terms.
    fn momentum_rows<'a>(&'a self, p: &'a [f64], a: usize, dt: f64, rho: f64, params: &FluidParams, theta: f64) -> MomentumRows<'a> {
        let h = self.domain.cell_size_m;
        let (src, drag) = (&self.source_face_m_s2[a], &self.drag_face_per_s[a]);
        MomentumRows {
            comp: &self.comps[a],
            un: &self.work.u_n[a],
            p,
            pp: &self.patch_pressure_pa,
            nu_t: &self.eddy_viscosity_cell_m2_s,
            src,
            drag,
            coupled: !src.is_empty(),
            eddy: self.eddy_viscosity_max_m2_s > 0.0,
            nu: params.kinematic_viscosity_m2_s(),
            inv_h2: 1.0 / (h * h),
            dt,
            // dt / rho times the pressure gradient is dp_scale times `pressure_jump`
            dp_scale: dt / (rho * h),
            theta,
            n: self.domain.n_cells,
        }
    }

    /// The predictor: `MomentumRows` with theta = 1 and the explicit terms `dt f_n`, in place.
    fn predict(&mut self, state: &mut FluidState, a: usize, dt: f64, rho: f64, params: &FluidParams) {
        let m = self.momentum_rows(&state.p_cell_pa, a, dt, rho, params, 1.0);
        let fnn = &self.work.f_n[a];
        let u = match a {
            0 => &mut state.u_face_x,
            1 => &mut state.v_face_y,
            _ => &mut state.w_face_z,
        };
        for_rows(u, m.comp.dims[0], |row, ur| m.row(row, ur, false, |f, _| dt * fnn[f]));
        Self::sync_mirrors(m.comp, u);
    }

    /// The pressure difference across face f of component a (Pa) over the distance h between
    /// the cell centres: at a boundary face the patch value sits half a cell from the centre, so
    /// its difference counts twice. Times 1/(rho h) it is the gradient term of the momentum
    /// equation.
    #[inline(always)]
    fn pressure_jump(comp: &Component, p: &[f64], patch_p: &[f64], f: usize) -> f64 {
        let (lo, hi) = (comp.cell_lo[f], comp.cell_hi[f]);
        if lo == NONE {
            2.0 * (p[hi as usize] - patch_p[comp.boundary_patch[f] as usize])
        } else if hi == NONE {
            2.0 * (patch_p[comp.boundary_patch[f] as usize] - p[lo as usize])
        } else {
            p[hi as usize] - p[lo as usize]
        }
    }

    /// Time step and the limit that set it, from the face speeds of `state`.
    pub fn stable_dt(&self, state: &FluidState, params: &FluidParams) -> (f64, DtLimit, f64) {
        let umax = max_abs(&state.u_face_x).max(max_abs(&state.v_face_y)).max(max_abs(&state.w_face_z));
        let h = self.domain.cell_size_m;
        let nu = params.kinematic_viscosity_m2_s() + self.eddy_viscosity_max_m2_s;
        let dims = self.domain.n_cells.iter().filter(|n| **n > 1).count().max(1) as f64;
        let dt_adv = if umax > 0.0 { params.cfl * h / umax } else { f64::INFINITY };
        let dt_diff = if nu > 0.0 { params.diffusion_number * h * h / (2.0 * dims * nu) } else { f64::INFINITY };
        let mut dt = params.dt_max_s;
        let mut lim = DtLimit::Cap;
        if dt_adv < dt {
            dt = dt_adv;
            lim = DtLimit::Advection;
        }
        if dt_diff < dt {
            dt = dt_diff;
            lim = DtLimit::Diffusion;
        }
        (dt, lim, umax)
    }

    /// Advances `state` by one adaptive step.
    pub fn step(&mut self, state: &mut FluidState, params: &FluidParams) -> Result<StepInfo, FluidError> {
        self.check_params(params)?;
        self.check_sizes(state)?;
        let clock = std::time::Instant::now();
        let mut times = StageTimes::default();
        let lap = |acc: &mut f64, since: &mut std::time::Instant| {
            let now = std::time::Instant::now();
            *acc += (now - *since).as_secs_f64();
            *since = now;
        };
        let mut since = clock;
        self.check_finite(state)?;
        // Stage 0: drive. Boundary values at the end of the step.
        Self::apply_fixed(&self.comps, state);
        let (dt, dt_limit, umax0) = self.stable_dt(state, params);
        let t_new = state.time_s + dt;
        for (p, fun) in self.pressure_functions.iter().enumerate() {
            if let Some(fun) = fun {
                self.patch_pressure_pa[p] = fun(t_new);
            }
        }
        let h = self.domain.cell_size_m;
        let rho = params.density_kg_m3;
        let nu = params.kinematic_viscosity_m2_s();
        let mut iterations = 0;
        let mut residual: f64 = 0.0;

        lap(&mut times.checks_s, &mut since);
        // Stage 1: explicit terms at t^n, predictor with implicit wall shear, projection (unless
        // `Projection::Final`).
        for a in 0..3 {
            self.work.u_n[a].copy_from_slice(state.velocity(a));
            let mut f = std::mem::take(&mut self.work.f_n[a]);
            self.explicit_terms(state, a, params, &mut f);
            self.work.f_n[a] = f;
        }
        for a in 0..3 {
            self.predict(state, a, dt, rho, params);
        }
        lap(&mut times.momentum_s, &mut since);
        if params.projection == Projection::EachStage {
            let r = self.project(state, dt, rho, umax0, params)?;
            iterations += r.0;
            residual = residual.max(r.1);
            lap(&mut times.pressure_s, &mut since);
        }

        // Stage 2: explicit terms at u1, Heun average, Crank-Nicolson wall shear, projection.
        // Each row's corrector update is done as its explicit terms are, into `u_next` (the terms
        // of the other rows and components still read u1 from the state); then the state takes
        // the new velocities.
        let mut carry = std::mem::take(&mut self.work.edge_carry);
        let mut next = std::mem::take(&mut self.work.u_next);
        for (a, next_a) in next.iter_mut().enumerate() {
            let m = self.momentum_rows(&state.p_cell_pa, a, dt, rho, params, 0.5);
            self.explicit_terms_into(state, a, params, next_a, &mut carry, Some((&m, &self.work.f_n[a])));
            Self::sync_mirrors(&self.comps[a], next_a);
        }
        for (a, next) in next.iter_mut().enumerate() {
            std::mem::swap(state.velocity_mut(a), next);
        }
        self.work.u_next = next;
        self.work.edge_carry = carry;
        lap(&mut times.momentum_s, &mut since);
        let r = self.project(state, dt, rho, umax0, params)?;
        iterations += r.0;
        residual = residual.max(r.1);
        lap(&mut times.pressure_s, &mut since);
        state.time_s = t_new;

        // Stage 3: NaN check and report.
        self.check_finite(state)?;
        let umax = max_abs(&state.u_face_x).max(max_abs(&state.v_face_y)).max(max_abs(&state.w_face_z));
        let divergence_max_per_s = self.divergence_max_per_s(state);
        lap(&mut times.checks_s, &mut since);
        Ok(StepInfo {
            dt_s: dt,
            time_s: t_new,
            dt_limit,
            courant: dt * umax0 / h,
            diffusion_number: dt * (nu + self.eddy_viscosity_max_m2_s) / (h * h),
            max_face_speed_m_s: umax,
            divergence_max_per_s,
            pressure_iterations: iterations,
            pressure_residual: residual,
            stage_times: times,
        })
    }

    /// Steady mode: steps (the same transient step, used as pseudo-time) until the relative rate
    /// of change `max_f |u^{n+1}_f - u^n_f| / (dt max_f |u_f|)` (1/s) falls below
    /// `steady.tolerance_per_s`. The criterion is scale-free in velocity; in time it is a rate, so
    /// pick it against the flow's time scale (e.g. 1e-4 U/L).
    pub fn run_to_steady(
        &mut self,
        state: &mut FluidState,
        params: &FluidParams,
        steady: &SteadyParams,
    ) -> Result<SteadyReport, FluidError> {
        let mut rate = f64::INFINITY;
        for steps in 1..=steady.max_steps {
            let info = self.step(state, params)?;
            rate = self.change_rate_per_s(state, info.dt_s);
            if rate < steady.tolerance_per_s {
                return Ok(SteadyReport { steps, time_s: state.time_s, change_rate_per_s: rate });
            }
            if state.time_s >= steady.max_time_s {
                break;
            }
        }
        Err(FluidError::NotSteady { time_s: state.time_s, change_rate_per_s: rate })
    }

    /// The steady-state residual of the last step: `max_f |u^{n+1}_f - u^n_f| / (dt max_f |u_f|)`
    /// (1/s), `u^n` the velocities at the start of the last `step` and `dt` its step. The
    /// criterion of `run_to_steady`; 0 before the first step or for fluid at rest.
    pub fn change_rate_per_s(&self, state: &FluidState, dt_s: f64) -> f64 {
        let mut change: f64 = 0.0;
        let mut umax: f64 = 0.0;
        for a in 0..3 {
            for (new, old) in state.velocity(a).iter().zip(&self.work.u_n[a]) {
                change = change.max((new - old).abs());
                umax = umax.max(new.abs());
            }
        }
        if umax > 0.0 && dt_s > 0.0 { change / (dt_s * umax) } else { 0.0 }
    }

    /// Net aperture-weighted outflow of each cell (m/s; times h^2 it is m^3/s) into `out`.
    fn net_outflow(comps: &[Component; 3], n: [usize; 3], state: &FluidState, out: &mut [f64]) {
        let (nx, ny) = (n[0], n[1]);
        let vel = [state.velocity(0), state.velocity(1), state.velocity(2)];
        for_rows(out, nx, |row, o| {
            let (j, k) = (row % ny, row / ny);
            // per axis, the lower face of the row's first cell and the step to its upper face
            let lo0 = [0, 1, 2].map(|a| comps[a].index([0, j, k]));
            let up = [1, nx, nx * ny];
            for (i, oi) in o.iter_mut().enumerate() {
                let mut s = 0.0;
                for a in 0..3 {
                    let c = &comps[a];
                    let f_lo = lo0[a] + i;
                    let f_hi = f_lo + up[a];
                    s += c.aperture[f_hi] * vel[a][f_hi] - c.aperture[f_lo] * vel[a][f_lo];
                }
                *oi = s;
            }
        });
    }

    /// Projection: solves K psi = -net_outflow(u*), u <- u* - grad psi, p <- p + rho h psi / dt.
    fn project(
        &mut self,
        state: &mut FluidState,
        dt: f64,
        rho: f64,
        umax: f64,
        params: &FluidParams,
    ) -> Result<(usize, f64), FluidError> {
        let n = self.domain.n_cells;
        let h = self.domain.cell_size_m;
        Self::net_outflow(&self.comps, n, state, &mut self.work.rhs);
        self.work.rhs.iter_mut().for_each(|v| *v = -*v);
        let mut pp = params.pressure.clone();
        let cells = self.domain.n_cells_total() as f64;
        pp.absolute_tolerance =
            pp.absolute_tolerance.max(params.pressure_absolute_tolerance_relative_to_speed * umax * cells.sqrt());
        let mut psi = std::mem::take(&mut state.pressure_correction);
        psi.resize(self.domain.n_cells_total(), 0.0);
        let report = match self.poisson.solve(&mut self.work.rhs, &mut psi, &pp) {
            Ok(r) => r,
            Err(e) => {
                state.pressure_correction = psi;
                self.check_finite(state)?;
                return Err(e);
            }
        };
        for a in 0..3 {
            let comp = &self.comps[a];
            let u = state.velocity_mut(a);
            for_rows(u, comp.dims[0], |row, ur| {
                let (f0, cell0, cell_stride) = comp.row_cells(row, n);
                for (i, uf) in ur.iter_mut().enumerate() {
                    let f = f0 + i;
                    if comp.interior[f] {
                        let hi = cell0 + i;
                        *uf -= psi[hi] - psi[hi - cell_stride];
                    } else if comp.active[f] {
                        let (lo, hi) = (comp.cell_lo[f], comp.cell_hi[f]);
                        *uf -= if lo == NONE {
                            2.0 * psi[hi as usize]
                        } else if hi == NONE {
                            -2.0 * psi[lo as usize]
                        } else {
                            psi[hi as usize] - psi[lo as usize]
                        };
                    }
                }
            });
            Self::sync_mirrors(comp, u);
        }
        let scale = rho * h / dt;
        for_each(&mut state.p_cell_pa, |c, p| *p += scale * psi[c]);
        state.pressure_correction = psi;
        Ok((report.iterations, report.relative_residual))
    }

    /// max over pressure unknowns of |net aperture-weighted outflow| / h (1/s).
    pub fn divergence_max_per_s(&mut self, state: &FluidState) -> f64 {
        let n = self.domain.n_cells;
        Self::net_outflow(&self.comps, n, state, &mut self.work.rhs);
        let h = self.domain.cell_size_m;
        let mut m: f64 = 0.0;
        for (c, v) in self.work.rhs.iter().enumerate() {
            if self.poisson.is_unknown(c) {
                m = m.max(v.abs());
            }
        }
        m / h
    }

    fn check_params(&self, p: &FluidParams) -> Result<(), FluidError> {
        let ok = p.density_kg_m3 > 0.0
            && p.viscosity_pa_s >= 0.0
            && p.cfl > 0.0
            && p.diffusion_number > 0.0
            && p.dt_max_s > 0.0
            && p.body_acceleration_m_s2.iter().all(|g| g.is_finite());
        if ok {
            Ok(())
        } else {
            Err(FluidError::InvalidParams(format!("{p:?}")))
        }
    }

    /// Refuses a state whose fields do not fit this grid (a step's input, a checkpoint's state).
    pub fn check_sizes(&self, s: &FluidState) -> Result<(), FluidError> {
        for a in 0..3 {
            if s.velocity(a).len() != self.comps[a].active.len() {
                return Err(FluidError::InvalidDomain(format!(
                    "state velocity component {a} has {} entries, the domain needs {}",
                    s.velocity(a).len(),
                    self.comps[a].active.len()
                )));
            }
        }
        let cells = self.domain.n_cells_total();
        if s.p_cell_pa.len() != cells {
            return Err(FluidError::InvalidDomain(format!("state pressure has {} entries, the domain needs {cells}", s.p_cell_pa.len())));
        }
        if !s.pressure_correction.is_empty() && s.pressure_correction.len() != cells {
            return Err(FluidError::InvalidDomain(format!(
                "state pressure correction has {} entries, the domain needs {cells}",
                s.pressure_correction.len()
            )));
        }
        Ok(())
    }

    /// NaN policy: the first non-finite value stops the run with its field, place and time.
    pub fn check_finite(&self, state: &FluidState) -> Result<(), FluidError> {
        const NAMES: [&str; 3] = ["u_face_x", "v_face_y", "w_face_z"];
        for a in 0..3 {
            if let Some(f) = state.velocity(a).iter().position(|v| !v.is_finite()) {
                let c = self.comps[a].coords(f);
                let x = self.domain.face_centre_m(a, c);
                return Err(FluidError::NonFinite {
                    field: NAMES[a],
                    index: c,
                    position_m: [x[0], x[1], x[2]],
                    time_s: state.time_s,
                });
            }
        }
        if let Some(cidx) = state.p_cell_pa.iter().position(|v| !v.is_finite()) {
            let n = self.domain.n_cells;
            let c = [cidx % n[0], (cidx / n[0]) % n[1], cidx / (n[0] * n[1])];
            let x = self.domain.cell_centre_m(c[0], c[1], c[2]);
            return Err(FluidError::NonFinite {
                field: "p_cell_pa",
                index: c,
                position_m: [x[0], x[1], x[2]],
                time_s: state.time_s,
            });
        }
        Ok(())
    }

    // ----- diagnostics -------------------------------------------------------------------------

    /// Volume flux (m^3/s) out of the box through the boundary faces of `patch` (outward positive).
    pub fn boundary_flux_m3_s(&self, state: &FluidState, patch: u16) -> f64 {
        let h2 = self.domain.cell_size_m.powi(2);
        let mut q = 0.0;
        for side in Side::ALL {
            let a = side.axis();
            if self.domain.periodic[a] {
                continue;
            }
            let comp = &self.comps[a];
            let n_a = self.domain.n_cells[a];
            let u = state.velocity(a);
            for f in comp.plane_faces(if side.is_max() { n_a } else { 0 }) {
                if comp.boundary_patch[f] == patch {
                    let sign = if side.is_max() { 1.0 } else { -1.0 };
                    q += sign * comp.aperture[f] * u[f] * h2;
                }
            }
        }
        q
    }

    /// Volume flux (m^3/s) in +axis through the plane of faces `index` normal to `axis`.
    pub fn plane_flux_m3_s(&self, state: &FluidState, axis: usize, index: usize) -> f64 {
        let comp = &self.comps[axis];
        let u = state.velocity(axis);
        let h2 = self.domain.cell_size_m.powi(2);
        comp.plane_faces(index).map(|f| comp.aperture[f] * u[f] * h2).sum()
    }

    /// Aperture-weighted mean pressure (Pa) on the boundary faces of `patch`: the prescribed value
    /// on a pressure patch; elsewhere the cell pressures extrapolated linearly to the face from the
    /// two cells inwards (the adjacent cell alone where the next one is closed).
    pub fn patch_mean_pressure_pa(&self, state: &FluidState, patch: u16) -> f64 {
        let n = self.domain.n_cells;
        let mut s = 0.0;
        let mut w = 0.0;
        for side in Side::ALL {
            let a = side.axis();
            if self.domain.periodic[a] {
                continue;
            }
            let comp = &self.comps[a];
            let n_a = self.domain.n_cells[a];
            for f in comp.plane_faces(if side.is_max() { n_a } else { 0 }) {
                if comp.boundary_patch[f] == patch {
                    let cell = if side.is_max() { comp.cell_lo[f] } else { comp.cell_hi[f] } as usize;
                    // the next cell inwards, for a linear extrapolation to the face
                    let stride = [1, n[0], n[0] * n[1]][a];
                    let inner = if n_a < 2 {
                        None
                    } else if side.is_max() {
                        Some(cell - stride)
                    } else {
                        Some(cell + stride)
                    };
                    let p = match self.domain.patches[patch as usize] {
                        PatchBc::Pressure { .. } => self.patch_pressure_pa[patch as usize],
                        _ => match inner {
                            Some(c2) if self.poisson.is_unknown(c2) && self.poisson.is_unknown(cell) => {
                                1.5 * state.p_cell_pa[cell] - 0.5 * state.p_cell_pa[c2]
                            }
                            _ => state.p_cell_pa[cell],
                        },
                    };
                    s += comp.aperture[f] * p;
                    w += comp.aperture[f];
                }
            }
        }
        if w > 0.0 { s / w } else { f64::NAN }
    }

    /// Kinetic energy (J) of the face velocities, each face carrying the volume A h^3:
    /// sum_a sum_f rho/2 A_f u_f^2 h^3 (periodic mirrors counted once).
    pub fn kinetic_energy_j(&self, state: &FluidState, density_kg_m3: f64) -> f64 {
        let h3 = self.domain.cell_size_m.powi(3);
        let mut e = 0.0;
        for a in 0..3 {
            let c = &self.comps[a];
            for (f, u) in state.velocity(a).iter().enumerate() {
                if c.active[f] {
                    e += 0.5 * density_kg_m3 * c.aperture[f] * u * u * h3;
                }
            }
        }
        e
    }

    /// Velocity at the centre of cell (i, j, k): the mean of the two face values per component.
    pub fn cell_velocity_m_s(&self, state: &FluidState, c: [usize; 3]) -> Vec3 {
        let mut v = Vec3::zeros();
        for a in 0..3 {
            let comp = &self.comps[a];
            let mut q = c;
            let lo = comp.index(q);
            q[a] += 1;
            let hi = comp.index(q);
            v[a] = 0.5 * (state.velocity(a)[lo] + state.velocity(a)[hi]);
        }
        v
    }

    /// Whether the face velocity `f` of component `axis` is an unknown.
    pub fn is_active_face(&self, axis: usize, f: usize) -> bool {
        self.comps[axis].active[f]
    }

    /// Adds a smooth, deterministic perturbation of amplitude `amplitude_m_s` to the unknown face
    /// velocities off the box sides: component `a` gets
    /// `A sin(2 pi x_b / L_b + phi) sin(2 pi x_c / L_c + psi)` (`b`, `c` the other two axes, `L` the
    /// box lengths, fixed phases that match none of the box's mirror planes), periodic mirror
    /// faces the value of face 0. It seeds the modes that break a geometric symmetry, which
    /// round-off alone seeds at ~1e-16 (a symmetric but unstable state then persists for tens of
    /// ms of pseudo-time); the first projection removes its divergence.
    pub fn add_perturbation(&self, state: &mut FluidState, amplitude_m_s: f64) {
        const PHASES: [[f64; 2]; 3] = [[0.37, 1.91], [2.53, 0.84], [1.22, 2.96]];
        let d = &self.domain;
        let length = |a: usize| d.n_cells[a] as f64 * d.cell_size_m;
        for (a, comp) in self.comps.iter().enumerate() {
            let (b, c) = ((a + 1) % 3, (a + 2) % 3);
            let u = state.velocity_mut(a);
            for (f, uf) in u.iter_mut().enumerate() {
                let idx = comp.coords(f);
                let side = idx[a] == 0 || idx[a] == d.n_cells[a];
                if !(comp.active[f] || comp.mirror[f]) || (side && !d.periodic[a]) {
                    continue;
                }
                let x = d.face_centre_m(a, idx) - d.origin_m;
                let wave = |axis: usize, phase: f64| (std::f64::consts::TAU * x[axis] / length(axis) + phase).sin();
                *uf += amplitude_m_s * wave(b, PHASES[a][0]) * wave(c, PHASES[a][1]);
            }
        }
    }
}

fn max_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0f64, |m, x| m.max(x.abs()))
}

/// The momentum update of one component's faces, row by row: `u = (u^n + explicit - dt grad p
/// / rho + wall and drag terms) / den`, the wall shear (links to walls, `wall_coef` and
/// `wall_src`) and the particles' drag implicit with weight `theta` and explicit at u^n with
/// `1 - theta` (1: the predictor's backward Euler; 0.5: the corrector's Crank-Nicolson).
struct MomentumRows<'a> {
    comp: &'a Component,
    un: &'a [f64],
    p: &'a [f64],
    /// Pressure of each patch (Pa).
    pp: &'a [f64],
    nu_t: &'a [f64],
    src: &'a [f64],
    drag: &'a [f64],
    coupled: bool,
    eddy: bool,
    nu: f64,
    inv_h2: f64,
    dt: f64,
    dp_scale: f64,
    theta: f64,
    /// Cells along each axis.
    n: [usize; 3],
}

impl MomentumRows<'_> {
    /// Row `row` of the face grid into `ur`, `explicit(f, i)` the explicit part of face f (at i
    /// along the row). Inactive faces are left as they are, or take u^n with `copy_inactive`
    /// (an output buffer that is not the state).
    #[inline(always)]
    fn row(&self, row: usize, ur: &mut [f64], copy_inactive: bool, explicit: impl Fn(usize, usize) -> f64) {
        let MomentumRows { comp, un, p, pp, nu_t, src, drag, coupled, eddy, nu, inv_h2, dt, dp_scale, theta, n } = *self;
        let (f0, cell0, cell_stride) = comp.row_cells(row, n);
        // outside the row's span every face is inactive
        let [lo, hi] = comp.span[row];
        if copy_inactive {
            let (hi, len) = (hi.max(lo), ur.len());
            ur[..lo].copy_from_slice(&un[f0..f0 + lo]);
            ur[hi..].copy_from_slice(&un[f0 + hi..f0 + len]);
        }
        for (i, uf) in ur.iter_mut().enumerate().take(hi).skip(lo) {
            let f = f0 + i;
            let interior = comp.interior[f];
            if !interior && !comp.active[f] {
                if copy_inactive {
                    *uf = un[f];
                }
                continue;
            }
            let jump = if interior {
                let hi = cell0 + i;
                p[hi] - p[hi - cell_stride]
            } else {
                FluidSolver::pressure_jump(comp, p, pp, f)
            };
            let mut rhs = un[f] + explicit(f, i) - dp_scale * jump;
            let mut den = 1.0;
            let wall = if interior { 0.0 } else { comp.wall_coef[f] };
            if wall != 0.0 {
                let nu_f = if eddy { nu + FluidSolver::face_eddy_viscosity(comp, nu_t, f) } else { nu };
                let k = dt * nu_f * inv_h2;
                let ws = comp.wall_src[f];
                rhs += (1.0 - theta) * k * (ws - wall * un[f]) + theta * k * ws;
                den += theta * k * wall;
            }
            if coupled {
                rhs += dt * src[f] - (1.0 - theta) * dt * drag[f] * un[f];
                den += theta * dt * drag[f];
            }
            // most faces have neither wall links nor drag: no division
            *uf = if den == 1.0 { rhs } else { rhs / den };
        }
    }
}

/// What the explicit terms of a run of plain faces (`Component::plain`) along x read.
struct PlainRuns<'a> {
    a: usize,
    n: [usize; 3],
    per: [bool; 3],
    /// Strides of component a's face grid.
    stride: [usize; 3],
    dims_all: [[usize; 3]; 3],
    vel: [&'a [f64]; 3],
    /// `FluidSolver::link_eddy_m2_s[a]` (empty when laminar).
    links: &'a [[f64; 6]],
    lap_nbr: &'a [[u32; 6]],
    lap_regular: &'a [bool],
    eddy: bool,
    /// Eddy viscosity per cell.
    nu_t: &'a [f64],
    cell_lo: &'a [u32],
    cell_hi: &'a [u32],
    /// `FluidSolver::transpose_known[a]`.
    known: &'a [u8],
    nu: f64,
    inv_h: f64,
    inv_h2: f64,
    g: f64,
}

impl PlainRuns<'_> {
    /// The Laplacian sum of face f over its unknown neighbours (`lap_nbr`, the wall links left
    /// out, their order -x, +x, -y, ...): weighted by nu + nu_t on each link when `eddy`, the
    /// plain differences otherwise (the caller multiplies by nu).
    #[inline]
    fn linked_laplacian(&self, f: usize) -> f64 {
        let ua = self.vel[self.a];
        let mut lap = 0.0;
        for (dir, nb) in self.lap_nbr[f].iter().enumerate() {
            if *nb != NONE {
                let d = ua[*nb as usize] - ua[f];
                lap += if self.eddy { (self.nu + self.links[f][dir]) * d } else { d };
            }
        }
        lap
    }

    /// The explicit terms of the run `o` of plain faces along x from face f0 at c0, with the
    /// stencil offsets (-2, -1, 1, 2) of its row along each axis: the same operations in the
    /// same order as the general path of `explicit_terms_with`, every stencil a fixed offset
    /// along the run, one axis at a time (the divergence summed in `o`, then the Laplacian), so
    /// that the compiler can vectorise the loops.
    /// `row` is the run's row of the face grid and `carry` its block's `EdgeCarry`.
    #[allow(clippy::too_many_arguments)]
    fn run<L: LimiterFn>(&self, offsets: &[[isize; 4]; 3], f0: usize, c0: [usize; 3], row: usize, carry: &mut EdgeCarry, o: &mut [f64]) {
        let PlainRuns { a, n, per, stride, dims_all, vel, links, lap_nbr: _, lap_regular, eddy, nu_t, cell_lo, cell_hi, known, nu, inv_h, inv_h2, g } =
            *self;
        let flux = upwind_flux::<L>;
        let ua = vel[a];
        let len = o.len();
        let mut first = true;
        for dd in 0..3 {
            if n[dd] == 1 && per[dd] {
                continue;
            }
            // Along x the stencils of the run's len + 1 edges, along y and z of its len faces.
            let m = if dd == 0 { len + 1 } else { len };
            // u_a at offset -2, -1, 0, 1, 2 (k = 0..5) along dd from each face of the run
            let q = |k: usize| {
                let off = if k == 2 { 0 } else { offsets[dd][if k < 2 { k } else { k - 1 }] };
                &ua[(f0 as isize + off) as usize..][..m]
            };
            // The advecting velocity on the lower edge along dd of each face is the mean of
            // (lo_a, lo_b); on the upper edge of (hi_a, hi_b).
            let (lo_a, lo_b, hi_a, hi_b) = if dd == a {
                (q(1), q(2), q(2), q(3))
            } else {
                let dg = dims_all[dd];
                let sg = [1, dg[0], dg[0] * dg[1]];
                let b0 = c0[0] + dg[0] * (c0[1] + dg[1] * c0[2]);
                let ud = vel[dd];
                let at = |i: usize| &ud[i..][..m];
                (at(b0 - sg[a]), at(b0), at(b0 - sg[a] + sg[dd]), at(b0 + sg[dd]))
            };
            let (q_2, q_1, q0, q1) = (q(0), q(1), q(2), q(3));
            let mut acc = |t: usize, d: f64| {
                if first { o[t] = d } else { o[t] += d }
            };
            if dd == 0 {
                // Each x edge once: the upper edge of face t is the lower edge of face t + 1.
                let mut lo = flux(0.5 * (lo_a[0] + lo_b[0]), q_2[0], q_1[0], q0[0], q1[0]);
                for t in 0..len {
                    let hi = flux(0.5 * (lo_a[t + 1] + lo_b[t + 1]), q_2[t + 1], q_1[t + 1], q0[t + 1], q1[t + 1]);
                    acc(t, hi - lo);
                    lo = hi;
                }
            } else {
                let q2 = q(4);
                // The row before along dd, and where this run's edges sit in `carry`.
                let dg = dims_all[a];
                let (before, at) = if dd == 1 { (c0[1].checked_sub(1).map(|_| row - 1), c0[0]) } else {
                    (c0[2].checked_sub(1).map(|_| row - dg[1]), c0[0] + dg[0] * c0[1])
                };
                let s = stride[dd] as isize;
                let plain = offsets[dd] == [-2 * s, -s, s, 2 * s];
                let (vals, rows) = (&mut carry.flux[dd - 1][at..at + len], &mut carry.row[dd - 1][at..at + len]);
                let carried = plain && before.is_some_and(|b| rows.iter().all(|r| *r as usize == b + 1));
                if carried {
                    for t in 0..len {
                        let hi = flux(0.5 * (hi_a[t] + hi_b[t]), q_1[t], q0[t], q1[t], q2[t]);
                        acc(t, hi - vals[t]);
                        vals[t] = hi;
                    }
                } else {
                    for t in 0..len {
                        let hi = flux(0.5 * (hi_a[t] + hi_b[t]), q_1[t], q0[t], q1[t], q2[t]);
                        let lo = flux(0.5 * (lo_a[t] + lo_b[t]), q_2[t], q_1[t], q0[t], q1[t]);
                        acc(t, hi - lo);
                        vals[t] = hi;
                    }
                }
                rows.fill(if plain { row as u32 + 1 } else { 0 });
            }
            first = false;
        }
        if first {
            o.fill(0.0); // uniform along every axis: no advection
        }
        let u0 = &ua[f0..][..len];
        // The Laplacian in blocks of up to LAP_BLOCK faces: over a block whose faces are all
        // `lap_regular`, one axis at a time across the block (each face's sum in the same
        // order as face by face, so the same values), a loop the compiler vectorises.
        const LAP_BLOCK: usize = 64;
        let mut lap_block = [0.0f64; LAP_BLOCK];
        let mut tr_block = [0.0f64; LAP_BLOCK];
        // the `known` bits of the edges along the axes other than a that are not uniform
        let known_all = (0..3).filter(|dd| *dd != a && !(n[*dd] == 1 && per[*dd])).fold(0u8, |m, dd| m | (3 << (2 * dd)));
        // The plain offsets of the Laplacian stay on the face grid from every face of this row
        // when its row has a row either side along y and z (along x and a a plain face has its
        // neighbours): then a block with faces that are not `lap_regular` takes the loops too,
        // and those faces are redone by `linked_laplacian`.
        let dims_a = dims_all[a];
        let inside = |dd: usize| (n[dd] == 1 && per[dd]) || dd == a || (c0[dd] >= 1 && c0[dd] + 1 < dims_a[dd]);
        let row_inside = inside(1) && inside(2);
        for b0 in (0..len).step_by(LAP_BLOCK) {
            let m = LAP_BLOCK.min(len - b0);
            let regular = lap_regular[f0 + b0..f0 + b0 + m].iter().all(|r| *r);
            let lb = &mut lap_block[..m];
            if regular || row_inside {
                lb.fill(0.0);
                let c = &u0[b0..b0 + m];
                for dd in 0..3 {
                    if n[dd] == 1 && per[dd] {
                        continue;
                    }
                    let s = stride[dd];
                    let (lo, hi) = (&ua[f0 + b0 - s..][..m], &ua[f0 + b0 + s..][..m]);
                    if eddy {
                        let l = &links[f0 + b0..f0 + b0 + m];
                        for t in 0..m {
                            lb[t] += (nu + l[t][2 * dd]) * (lo[t] - c[t]);
                            lb[t] += (nu + l[t][2 * dd + 1]) * (hi[t] - c[t]);
                        }
                    } else {
                        for t in 0..m {
                            lb[t] += lo[t] - c[t];
                            lb[t] += hi[t] - c[t];
                        }
                    }
                }
                if !regular {
                    for (t, l) in lb.iter_mut().enumerate() {
                        if !lap_regular[f0 + b0 + t] {
                            *l = self.linked_laplacian(f0 + b0 + t);
                        }
                    }
                }
            } else {
                for (t, l) in lb.iter_mut().enumerate() {
                    *l = self.linked_laplacian(f0 + b0 + t);
                }
            }
            // The eddy-viscosity transpose term of `explicit_terms_with` for each face of the
            // block: both cells along a exist and need no wrap (a plain face: the cells and the
            // edges' faces are linear in t). Over a block whose faces all have every edge of
            // `known`, one edge at a time across the block, each face's sum in the same order
            // as face by face (the same values).
            let tr_block = &mut tr_block[..m];
            if eddy {
                let fb = f0 + b0;
                let sa = stride[a];
                let (hi0, lo0) = (cell_hi[fb] as usize, cell_lo[fb] as usize);
                debug_assert!((0..m).all(|t| cell_hi[fb + t] as usize == hi0 + t && cell_lo[fb + t] as usize == lo0 + t));
                let (nu_hi, nu_lo) = (&nu_t[hi0..hi0 + m], &nu_t[lo0..lo0 + m]);
                let (u_up, u_c, u_dn) = (&ua[fb + sa..][..m], &u0[b0..b0 + m], &ua[fb - sa..][..m]);
                for t in 0..m {
                    tr_block[t] = 0.0;
                    tr_block[t] += nu_hi[t] * (u_up[t] - u_c[t]) - nu_lo[t] * (u_c[t] - u_dn[t]);
                }
                let every_edge = known[fb..fb + m].iter().all(|k| k & known_all == known_all);
                for dd in 0..3 {
                    if dd == a || (n[dd] == 1 && per[dd]) {
                        continue;
                    }
                    let dg = dims_all[dd];
                    let sg = [1, dg[0], dg[0] * dg[1]];
                    let gh = c0[0] + b0 + dg[0] * (c0[1] + dg[1] * c0[2]);
                    let gl = gh - sg[a];
                    let ud = vel[dd];
                    let lk = &links[fb..fb + m];
                    for (up, off) in [(0, 0), (1, sg[dd])] {
                        let bit = 2 * dd + up;
                        let (uh, ul) = (&ud[gh + off..][..m], &ud[gl + off..][..m]);
                        // x + (-y) and x - y are the same correctly rounded value
                        let sign = if up == 1 { 1.0 } else { -1.0 };
                        if every_edge {
                            for t in 0..m {
                                tr_block[t] += sign * (lk[t][bit] * (uh[t] - ul[t]));
                            }
                        } else {
                            for t in 0..m {
                                if known[fb + t] & (1 << bit) != 0 {
                                    tr_block[t] += sign * (lk[t][bit] * (uh[t] - ul[t]));
                                }
                            }
                        }
                    }
                }
            }
            for (tb, ot) in o[b0..b0 + m].iter_mut().enumerate() {
                let mut lap = lb[tb];
                if eddy {
                    lap += tr_block[tb];
                } else {
                    lap *= nu;
                }
                *ot = -*ot * inv_h + lap * inv_h2 + g;
            }
        }
    }
}

/// The flux `adv q_f` of an upwind-biased face value: from (l2, l1, r1) for `adv >= 0`, else
/// from (r2, r1, l1), the values two and one faces to the left and right of the edge.
#[inline(always)]
fn upwind_flux<L: LimiterFn>(adv: f64, l2: f64, l1: f64, r1: f64, r2: f64) -> f64 {
    let (u, c, d) = if adv >= 0.0 { (l2, l1, r1) } else { (r2, r1, l1) };
    adv * L::face_value(u, c, d)
}

/// Limited face value from upwind-upwind `qu`, upwind `qc`, downwind `qd`:
/// q_f = q_c + psi(r) (q_d - q_c) / 2, r = (q_c - q_u) / (q_d - q_c).
trait LimiterFn: Sync {
    fn face_value(qu: f64, qc: f64, qd: f64) -> f64;
}

struct VanLeer;
impl LimiterFn for VanLeer {
    #[inline]
    fn face_value(qu: f64, qc: f64, qd: f64) -> f64 {
        let up = qc - qu;
        let dn = qd - qc;
        // Both branches computed and one selected: no data-dependent jump, so the loops over a
        // run vectorise (an unused quotient of 0/0 is discarded, not trapped).
        let r = up * dn;
        let limited = r / (up + dn);
        qc + if r > 0.0 { limited } else { 0.0 }
    }
}

struct Koren;
impl LimiterFn for Koren {
    #[inline]
    fn face_value(qu: f64, qc: f64, qd: f64) -> f64 {
        let up = qc - qu;
        let dn = qd - qc;
        if up * dn <= 0.0 {
            return qc;
        }
        // psi dn = min(2 up, (dn + 2 up)/3, 2 dn) in magnitude, with the common sign
        let s = dn.signum();
        let (up, dn) = (up.abs(), dn.abs());
        qc + 0.5 * s * (2.0 * up).min((dn + 2.0 * up) / 3.0).min(2.0 * dn)
    }
}

struct Quick;
impl LimiterFn for Quick {
    #[inline]
    fn face_value(qu: f64, qc: f64, qd: f64) -> f64 {
        qc + 0.125 * (3.0 * (qd - qc) + (qc - qu))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The eddy part of the explicit terms: F with `nu_t` minus F with `nu_t = 0` (the advection
    /// and molecular viscosity are the same in both).
    fn eddy_force(solver: &mut FluidSolver, state: &FluidState, nu_t: &[f64], a: usize) -> Vec<f64> {
        let params = FluidParams::default();
        let mut with = vec![0.0; state.velocity(a).len()];
        let mut without = with.clone();
        solver.set_eddy_viscosity(nu_t).unwrap();
        solver.explicit_terms(state, a, &params, &mut with);
        solver.set_eddy_viscosity(&vec![0.0; nu_t.len()]).unwrap();
        solver.explicit_terms(state, a, &params, &mut without);
        with.iter().zip(&without).map(|(w, o)| w - o).collect()
    }

    /// The strided path (`PlainRuns`, runs of `Component::plain` faces) computes what the
    /// general per-face path computes, to the bit: every face of a walled box with a periodic
    /// axis, closed faces inside (wall links) and an uneven eddy viscosity, for every limiter,
    /// laminar and with the eddy terms. Bitwise, because both are meant to do the
    /// same operations in the same order; any reordering would show as round-off here.
    #[test]
    fn strided_runs_give_bitwise_the_general_stencil() {
        let n = [14, 11, 9];
        let mut d = FluidDomain::new_box(n, 1e-3, Vec3::zeros());
        d.periodic[2] = true;
        for f in [6 + 15 * (5 + 11 * 4), 7 + 15 * (5 + 11 * 4), 3 + 15 * (8 + 11 * 2)] {
            d.aperture_face_x[f] = 0.0;
        }
        let mut solver = FluidSolver::new(&d).unwrap();
        let mut state = FluidState::at_rest(&d);
        solver.add_perturbation(&mut state, 1.0);
        let plain: usize = solver.comps.iter().map(|c| c.plain.iter().filter(|p| **p).count()).sum();
        let active: usize = solver.comps.iter().map(|c| c.active.iter().filter(|p| **p).count()).sum();
        assert!(plain > active / 2, "{plain} plain faces of {active}: the test would not exercise the strided path");
        let nu_t: Vec<f64> = (0..d.n_cells_total()).map(|c| 1e-5 * (1.0 + (c as f64 * 0.7).sin())).collect();
        let laminar = vec![0.0; nu_t.len()];
        for limiter in [Limiter::VanLeer, Limiter::Koren, Limiter::Quick] {
            let params = FluidParams { limiter, ..FluidParams::default() };
            for eddy in [false, true] {
                solver.set_eddy_viscosity(if eddy { &nu_t } else { &laminar }).unwrap();
                for a in 0..3 {
                    let mut strided = vec![0.0; state.velocity(a).len()];
                    solver.explicit_terms(&state, a, &params, &mut strided);
                    let kept = std::mem::replace(&mut solver.comps[a].plain, vec![false; strided.len()]);
                    let mut general = vec![0.0; strided.len()];
                    solver.explicit_terms(&state, a, &params, &mut general);
                    solver.comps[a].plain = kept;
                    for (f, (x, y)) in strided.iter().zip(&general).enumerate() {
                        assert!(x.to_bits() == y.to_bits() || x == y, "{limiter:?} eddy {eddy} axis {a} face {f}: {x:e} vs {y:e}");
                    }
                }
            }
        }
    }

    /// Law: each reconstruction is exact for the polynomials of its order: QUICK for parabolas (the
    /// parabola through the three upwind-biased values, at the face) and the bounded limiters for
    /// lines where smooth. Cells at x = -1, 0, 1 and the face at x = 1/2; exact to round-off
    /// (1e-12 of values of order 1).
    #[test]
    fn face_reconstructions_are_exact_for_polynomials_of_their_order() {
        let at = |f: &dyn Fn(f64) -> f64, rec: fn(f64, f64, f64) -> f64| rec(f(-1.0), f(0.0), f(1.0));
        let line = |x: f64| 0.3 + 1.7 * x;
        let parabola = |x: f64| 0.3 + 1.7 * x - 0.9 * x * x;
        let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
        assert!(close(at(&parabola, Quick::face_value), parabola(0.5)));
        assert!(close(at(&line, VanLeer::face_value), line(0.5)));
        assert!(close(at(&line, Koren::face_value), line(0.5)));
        // through an extremum QUICK keeps the parabola, the bounded ones fall to the cell value
        let peak = |x: f64| 1.0 - x * x;
        assert!(close(at(&peak, Quick::face_value), peak(0.5)));
        assert!(close(at(&peak, VanLeer::face_value), peak(0.0)));
        assert!(close(at(&peak, Koren::face_value), peak(0.0)));
    }

    /// Law: the seed of `FluidSolver::add_perturbation` has a part that is odd under each mirror of the box
    /// and each composition of mirrors (the 180-degree rotations about the axes, the inversion),
    /// so it seeds any mode that breaks a symmetry of a device placed symmetrically in the box;
    /// it stays within its amplitude and leaves boundary faces and faces that are not unknowns at rest. Tolerance: the
    /// odd part is at least 20 % of the field (L2 norm; measured 53-97 %), so a phase that puts a
    /// mirror plane on the box's middle fails.
    #[test]
    fn seed_perturbation_breaks_every_mirror_symmetry_of_the_box() {
        let n = [12, 10, 8];
        let mut d = FluidDomain::new_box(n, 1e-3, Vec3::zeros());
        let closed = 5 + 13 * (4 + 10 * 3);
        d.aperture_face_x[closed] = 0.0;
        let solver = FluidSolver::new(&d).unwrap();
        let mut state = FluidState::at_rest(&d);
        let amplitude = 0.1;
        solver.add_perturbation(&mut state, amplitude);
        assert_eq!(state.u_face_x[closed], 0.0);
        for mirrored in 1..8usize {
            let flip = |b: usize| mirrored & (1 << b) != 0;
            let (mut odd, mut all) = (0.0, 0.0);
            for a in 0..3 {
                let dims = d.face_dims(a);
                let u = state.velocity(a);
                for (f, uf) in u.iter().enumerate() {
                    let c = [f % dims[0], (f / dims[0]) % dims[1], f / (dims[0] * dims[1])];
                    assert!(uf.abs() <= amplitude);
                    if c[a] == 0 || c[a] == n[a] {
                        assert_eq!(*uf, 0.0, "boundary face {c:?} of axis {a}");
                    }
                    let mut m = c;
                    for b in 0..3 {
                        if flip(b) {
                            m[b] = if b == a { n[b] - c[b] } else { n[b] - 1 - c[b] };
                        }
                    }
                    let image = u[m[0] + dims[0] * (m[1] + dims[1] * m[2])] * if flip(a) { -1.0 } else { 1.0 };
                    odd += (uf - image).powi(2) / 4.0;
                    all += uf * uf;
                }
            }
            let ratio = (odd / all).sqrt();
            println!("mirrors {mirrored:03b}: odd part {ratio:.2}");
            assert!(ratio > 0.2, "mirrors {mirrored:03b}: odd part {ratio}");
        }
    }

    /// Faces at least two cells from every side of the box: all their links are interior.
    fn interior_faces(d: &FluidDomain, a: usize) -> Vec<(usize, [usize; 3])> {
        let dims = d.face_dims(a);
        let mut out = Vec::new();
        for k in 2..dims[2] - 2 {
            for j in 2..dims[1] - 2 {
                for i in 2..dims[0] - 2 {
                    out.push((i + dims[0] * (j + dims[1] * k), [i, j, k]));
                }
            }
        }
        out
    }

    /// Law: the Reynolds stress nu_t (grad u + grad u^T) of a rigid rotation is zero for any
    /// nu_t field, so it exerts no force; and a simple shear u = gamma y under nu_t(y) feels
    /// d(nu_t gamma)/dy. Tolerance 1e-9 of nu_t Omega / h (round-off of differences of O(1)
    /// terms); the Laplacian form alone (without the transpose part) leaves 9.7 m/s2 against the
    /// scale's 10 here (measured).
    #[test]
    fn rigid_rotation_carries_no_eddy_stress() {
        let (n, h) = (12, 1e-3);
        let d = FluidDomain::new_box([n, n, n], h, Vec3::zeros());
        let mut solver = FluidSolver::new(&d).unwrap();
        let mut state = FluidState::at_rest(&d);
        let (omega, centre, nu0) = (100.0, 0.5 * n as f64 * h, 1e-4);
        let nu_t: Vec<f64> = (0..d.n_cells_total())
            .map(|ci| {
                let (i, j, k) = (ci % n, (ci / n) % n, ci / (n * n));
                let x = d.cell_centre_m(i, j, k);
                let r2 = (x.x - centre).powi(2) + (x.y - centre).powi(2);
                nu0 * (1.0 + 5.0 * r2 / (centre * centre) + 0.3 * (x.z / h).sin())
            })
            .collect();
        for a in 0..2 {
            let dims = d.face_dims(a);
            let u = state.velocity_mut(a);
            for (f, v) in u.iter_mut().enumerate() {
                let c = [f % dims[0], (f / dims[0]) % dims[1], f / (dims[0] * dims[1])];
                let x = d.face_centre_m(a, c);
                *v = if a == 0 { -omega * (x.y - centre) } else { omega * (x.x - centre) };
            }
        }
        let scale = nu0 * omega / h;
        for a in 0..3 {
            let force = eddy_force(&mut solver, &state, &nu_t, a);
            let worst = interior_faces(&d, a).iter().map(|(f, _)| force[*f].abs()).fold(0.0, f64::max);
            assert!(worst < 1e-9 * scale, "axis {a}: eddy force {worst:e} m/s2 on a rigid rotation (scale {scale:e})");
        }
        // Simple shear u = gamma y with nu_t linear in y: force d(nu_t)/dy gamma on u, 0 on v, w.
        let gamma = 1e3;
        let slope = nu0 / (n as f64 * h);
        let nu_t: Vec<f64> = (0..d.n_cells_total()).map(|ci| nu0 + slope * d.cell_centre_m(0, (ci / n) % n, 0).y).collect();
        let mut state = FluidState::at_rest(&d);
        let dims = d.face_dims(0);
        for (f, v) in state.velocity_mut(0).iter_mut().enumerate() {
            *v = gamma * d.face_centre_m(0, [f % dims[0], (f / dims[0]) % dims[1], f / (dims[0] * dims[1])]).y;
        }
        for a in 0..3 {
            let force = eddy_force(&mut solver, &state, &nu_t, a);
            let want = if a == 0 { slope * gamma } else { 0.0 };
            for (f, c) in interior_faces(&d, a) {
                assert!((force[f] - want).abs() < 1e-9 * slope * gamma, "axis {a}, face {c:?}: {} against {want}", force[f]);
            }
        }
    }
}
