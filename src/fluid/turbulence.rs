//! k-omega SST (Menter, Kuntz & Langtry, "Ten years of industrial experience with the SST
//! turbulence model", Turbulence, Heat and Mass Transfer 4, 2003) on the cell centres, with the
//! wall treatment of the paper's solver: omega in the wall cells from the automatic (viscous/log
//! blended) value, nu_t there from Spalding's law (OpenFOAM's `omegaWallFunction` and
//! `nutUSpaldingWallFunction`).
//!
//! ## Equations
//! ```text
//!   dk/dt + div(u k) = P - beta* k omega + div((nu + sigma_k nu_t) grad k)
//!   domega/dt + div(u omega) = gamma P / nu_t - beta omega^2 + div((nu + sigma_w nu_t) grad omega)
//!                              + 2 (1 - F1) sigma_w2 grad k . grad omega / omega
//!   nu_t = a1 k / max(a1 omega, S F2),   P = min(nu_t S^2, 10 beta* k omega),   S = sqrt(2 S_ij S_ij)
//! ```
//! with each coefficient `phi = F1 phi_1 + (1 - F1) phi_2`,
//! `F1 = tanh(min(max(sqrt(k)/(beta* omega y), 500 nu/(y^2 omega)), 4 sigma_w2 k/(CD y^2))^4)`,
//! `CD = max(2 sigma_w2 grad k . grad omega / omega, 1e-10)`,
//! `F2 = tanh(max(2 sqrt(k)/(beta* omega y), 500 nu/(y^2 omega))^2)`, `y` the wall distance (the
//! SDF at the cell centres).
//!
//! ## Discretisation
//! Finite volume on the cells whose centre is in the fluid (cut cells with their centre inside
//! the wall are closed to k and omega: nu_t = 0 there), fluxes through the faces weighted by their
//! apertures (closed faces carry nothing: zero flux of k and omega into walls), first-order upwind
//! advection with the face velocities of the MAC grid (bounded; TVD to come), diffusion with the
//! face mean of the diffusivity, sinks point-implicit (`k <- (k + dt (T + P)) / (1 + dt beta*
//! omega)`), so k and omega stay positive; explicit in time with the fluid step's dt (whose viscous
//! limit includes max nu_t). `S` from the cell-centred velocity gradient (central differences of
//! the cell-centre velocities, the face difference along each component's own axis).
//!
//! ## Wall treatment
//! Wall cells are the fluid cells within one spacing of the wall (0 < SDF < h). There, from the
//! cell-centre speed `|u|` and distance `y`, Spalding's law gives `u_tau` (bisection), and
//! - omega is set to `sqrt(omega_vis^2 + omega_log^2)`, `omega_vis = 6 nu/(beta1 y^2)`,
//!   `omega_log = u_tau/(sqrt(beta*) kappa y)` (automatic wall treatment);
//! - the production of k is the law of the wall's, `tau_w dU/dy nu_t/(nu + nu_t)` with
//!   `nu + nu_t = nu Y'(u+)` from Spalding (-> u_tau^3/(kappa y) in the log layer, -> 0 in the
//!   sublayer), not the resolved `nu_t S^2`, which the wall cell cannot represent;
//! - nu_t is `y u_tau^2 / |u| - nu`, so that the solver's wall term `(nu + nu_t) u / y` carries the
//!   wall shear `u_tau^2` of the law of the wall (the paper's `nutUSpaldingWallFunction`).
//!
//! Not yet: TVD advection of k and omega, box sides as walls (the wall distance is the SDF of the
//! embedded walls only).
//!
//! Verification (`tests/fluid.rs`): homogeneous decay against the exact solution (k to 1.8e-5,
//! omega to round-off), Spalding's inversion, channel friction against Dean (+2.2% at
//! Re_tau = 395 with 20 cells; -0.2% at 1000 with 40), pipe friction against Blasius (ignored
//! study: +1.7% at Re = 1.7e4 with 20.6 cells across, -3.1% at 3.8e4 with 30.6).

use serde::{Deserialize, Serialize};

use super::FluidError;
use super::domain::FluidDomain;
use super::par::{for_each, for_rows};
use super::solver::FluidState;

/// Model constants (Menter 2003) and the law-of-the-wall constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SstConstants {
    pub sigma_k1: f64,
    pub sigma_omega1: f64,
    pub beta1: f64,
    pub sigma_k2: f64,
    pub sigma_omega2: f64,
    pub beta2: f64,
    pub beta_star: f64,
    pub a1: f64,
    pub kappa: f64,
    /// Log-law intercept B in u+ = ln(y+)/kappa + B (Spalding's law).
    pub log_law_b: f64,
}

impl Default for SstConstants {
    fn default() -> Self {
        SstConstants {
            sigma_k1: 0.85,
            sigma_omega1: 0.5,
            beta1: 0.075,
            sigma_k2: 1.0,
            sigma_omega2: 0.856,
            beta2: 0.0828,
            beta_star: 0.09,
            a1: 0.31,
            kappa: 0.41,
            log_law_b: 5.2,
        }
    }
}

impl SstConstants {
    fn gamma1(&self) -> f64 {
        self.beta1 / self.beta_star - self.sigma_omega1 * self.kappa.powi(2) / self.beta_star.sqrt()
    }
    fn gamma2(&self) -> f64 {
        self.beta2 / self.beta_star - self.sigma_omega2 * self.kappa.powi(2) / self.beta_star.sqrt()
    }

    /// Spalding (1961): y+ as a function of u+.
    pub fn spalding_y_plus(&self, u_plus: f64) -> f64 {
        self.spalding().y_plus(u_plus)
    }

    /// Friction velocity (m/s) from Spalding's law for a speed `u` (m/s) at wall distance `y` (m)
    /// ([`Spalding::friction_velocity`]).
    pub fn friction_velocity(&self, u: f64, y: f64, nu: f64) -> f64 {
        self.spalding().friction_velocity(u, y, nu)
    }

    /// Spalding's law with its constant factors evaluated, for the loops over the wall cells.
    fn spalding(&self) -> Spalding {
        let e = (-self.kappa * self.log_law_b).exp();
        let mut law = Spalding { kappa: self.kappa, log_law_b: self.log_law_b, e, y_plus_at_1: 0.0 };
        law.y_plus_at_1 = law.y_plus(1.0);
        law
    }
}

/// Spalding's law of the wall, `y+ = u+ + e (exp(kappa u+) - 1 - kappa u+ - (kappa u+)^2/2 -
/// (kappa u+)^3/6)` with `e = exp(-kappa B)`: the constants of [`SstConstants`] and the two values
/// every inversion needs (`e`, y+ at u+ = 1), computed once by [`SstConstants::spalding`].
#[derive(Clone, Copy, Debug)]
struct Spalding {
    kappa: f64,
    log_law_b: f64,
    /// exp(-kappa B).
    e: f64,
    y_plus_at_1: f64,
}

impl Spalding {
    fn y_plus(&self, u_plus: f64) -> f64 {
        let ku = self.kappa * u_plus;
        u_plus + self.e * (ku.exp() - 1.0 - ku - ku * ku / 2.0 - ku.powi(3) / 6.0)
    }

    /// Friction velocity (m/s) for a speed `u` (m/s) at wall distance `y` (m).
    /// With `Re_y = y u / nu` and `y+ = Re_y / u+`, the root in u+ of `F(u+) = u+ Y(u+) - Re_y`
    /// (increasing and convex: Y, Y' > 0 increase) lies between 1 (where `F <= 0` unless
    /// `Re_y <= Y(1)`, the wall point inside the sublayer: `u_tau = u`) and `sqrt(Re_y)` (where
    /// `F >= 0`, since Y(u+) >= u+). Newton from the log-law estimate, kept inside that bracket
    /// (a bisection where a step would leave it), to a relative step of 1e-15.
    fn friction_velocity(&self, u: f64, y: f64, nu: f64) -> f64 {
        self.friction_velocity_newton(u, y, nu).0
    }

    /// [`Self::friction_velocity`] and the Newton steps it took (0 outside the iteration).
    fn friction_velocity_newton(&self, u: f64, y: f64, nu: f64) -> (f64, u32) {
        if u <= 0.0 || y <= 0.0 {
            return (0.0, 0);
        }
        let re_y = y * u / nu;
        let e = self.e;
        // F(u+) and F'(u+) = Y + u+ Y'
        let f_df = |up: f64| {
            let ku = self.kappa * up;
            let ex = ku.exp();
            let y_plus = up + e * (ex - 1.0 - ku - ku * ku / 2.0 - ku.powi(3) / 6.0);
            let dy = 1.0 + e * self.kappa * (ex - 1.0 - ku - ku * ku / 2.0);
            (up * y_plus - re_y, y_plus + up * dy)
        };
        let (mut lo, mut hi) = (1.0, re_y.sqrt());
        // F(1) = Y(1) - Re_y
        if hi <= lo || self.y_plus_at_1 - re_y >= 0.0 {
            return (u, 0); // u+ <= 1
        }
        // log-law estimate u+ = ln(Re_y / u+) / kappa + B, two fixed-point passes from 20
        let mut up = 20.0f64;
        for _ in 0..2 {
            up = (re_y / up).ln() / self.kappa + self.log_law_b;
        }
        if !(up > lo && up < hi) {
            up = 0.5 * (lo + hi);
        }
        for step in 1..=100 {
            let (f, df) = f_df(up);
            if f > 0.0 {
                hi = up;
            } else {
                lo = up;
            }
            let newton = up - f / df;
            // Converged once the Newton step is within the tolerance, taken as it is: at the
            // root the step rounds to zero and lands on the end of the bracket that `up` has
            // just become, where a bisection would throw the converged value away (and take
            // ~50 steps to close the bracket again).
            if (newton - up).abs() <= 1e-15 * up {
                return (u / newton, step);
            }
            let next = if newton > lo && newton < hi { newton } else { 0.5 * (lo + hi) };
            if hi - lo <= 1e-15 * hi {
                return (u / next, step);
            }
            up = next;
        }
        (u / up, 100)
    }
}

/// The turbulence state: k (m^2/s^2) and omega (1/s) at the cell centres. Plain data.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TurbulenceState {
    pub k_cell_m2_s2: Vec<f64>,
    pub omega_cell_per_s: Vec<f64>,
}

impl TurbulenceState {
    pub fn uniform(domain: &FluidDomain, k_m2_s2: f64, omega_per_s: f64) -> TurbulenceState {
        let n = domain.n_cells_total();
        TurbulenceState { k_cell_m2_s2: vec![k_m2_s2; n], omega_cell_per_s: vec![omega_per_s; n] }
    }
}

const K_MIN: f64 = 1e-14;
const OMEGA_MIN: f64 = 1e-8;

/// `x.max(min)`, except that a NaN stays NaN (`f64::max` would return `min`), so that the
/// finiteness check after the update sees it instead of a silently floored value.
#[inline]
fn floor_at(x: f64, min: f64) -> f64 {
    if x < min { min } else { x }
}

/// Workspace of the SST model; buffers sized in `new`.
pub struct KOmegaSst {
    n: [usize; 3],
    h: f64,
    origin_m: crate::Vec3,
    periodic: [bool; 3],
    /// Apertures of the faces between two cells (0 on the non-periodic box sides).
    open: [Vec<f64>; 3],
    fluid: Vec<bool>,
    wall_distance_m: Vec<f64>,
    wall_cell: Vec<bool>,
    /// Per row of cells, the range of x with a cell in the fluid (empty where none): the
    /// gradient and transport passes skip the rest of the row.
    fluid_span: Vec<(u32, u32)>,
    nu_t: Vec<f64>,
    f1: Vec<f64>,
    u_cell: [Vec<f64>; 3],
    /// Wall cells: production of k, omega and nu_t from the law of the wall.
    wall_values: Vec<WallValues>,
    /// Scratch of the parallel passes.
    derived: Vec<Derived>,
    kw_new: Vec<[f64; 2]>,
    /// The neighbours of each coordinate along each axis.
    neighbours: [Vec<AxisNeighbours>; 3],
    constants: SstConstants,
}

impl KOmegaSst {
    pub fn new(domain: &FluidDomain, constants: SstConstants) -> Result<KOmegaSst, FluidError> {
        domain.validate()?;
        let n = domain.n_cells;
        let h = domain.cell_size_m;
        let cells = domain.n_cells_total();
        let open = [0, 1, 2].map(|a| {
            let d = domain.face_dims(a);
            let mut v = domain.aperture(a).to_vec();
            if !domain.periodic[a] {
                for (f, x) in v.iter_mut().enumerate() {
                    let c = [f % d[0], (f / d[0]) % d[1], f / (d[0] * d[1])];
                    if c[a] == 0 || c[a] == n[a] {
                        *x = 0.0;
                    }
                }
            }
            v
        });
        // Turbulence lives on the cells whose centre is in the fluid; cut cells with their centre
        // inside the wall are closed to it (zero flux, nu_t = 0).
        let fluid: Vec<bool> =
            (0..cells).map(|c| domain.fluid_fraction_cell[c] > 0.0 && domain.wall_distance_cell_m[c] > 0.0).collect();
        let wall_cell: Vec<bool> = (0..cells).map(|c| fluid[c] && domain.wall_distance_cell_m[c] < h).collect();
        let wall_distance_m = domain.wall_distance_cell_m.iter().map(|y| y.max(0.05 * h)).collect();
        let fluid_span = fluid
            .chunks(n[0])
            .map(|row| match (row.iter().position(|f| *f), row.iter().rposition(|f| *f)) {
                (Some(lo), Some(hi)) => (lo as u32, hi as u32 + 1),
                _ => (0, 0),
            })
            .collect();
        let grid = Grid { n, periodic: domain.periodic };
        Ok(KOmegaSst {
            n,
            h,
            origin_m: domain.origin_m,
            periodic: domain.periodic,
            open,
            fluid,
            wall_distance_m,
            wall_cell,
            fluid_span,
            nu_t: vec![0.0; cells],
            f1: vec![0.0; cells],
            u_cell: [vec![0.0; cells], vec![0.0; cells], vec![0.0; cells]],
            wall_values: vec![WallValues::default(); cells],
            derived: vec![Derived::default(); cells],
            kw_new: vec![[0.0; 2]; cells],
            neighbours: [0, 1, 2].map(|a| grid.axis_neighbours(a, h)),
            constants,
        })
    }

    /// Eddy viscosity at the cell centres (m^2/s) from the last `update`, for
    /// `FluidSolver::set_eddy_viscosity`.
    pub fn eddy_viscosity(&self) -> &[f64] {
        &self.nu_t
    }

    /// Blending function F1 at the cell centres from the last `update`.
    pub fn blending_f1(&self) -> &[f64] {
        &self.f1
    }
}

/// Grid shape and index maps of the cell centres (a copy is handed to the parallel loops).
#[derive(Clone, Copy)]
struct Grid {
    n: [usize; 3],
    periodic: [bool; 3],
}

/// The two neighbours of a cell along one axis, as offsets of the cell index (wrapped, or 0
/// where the neighbour is clamped to the cell itself), and the distance between their centres.
#[derive(Clone, Copy)]
struct AxisNeighbours {
    lo: isize,
    hi: isize,
    /// 1 / (the distance between the two neighbours, m): the central differences multiply (a
    /// division per term would cost more than the stencils).
    inv_span: f64,
}

impl Grid {
    fn coords(&self, ci: usize) -> [usize; 3] {
        [ci % self.n[0], (ci / self.n[0]) % self.n[1], ci / (self.n[0] * self.n[1])]
    }

    /// Neighbour coordinate of x along axis a in direction s (+1/-1): wrapped, or clamped to x.
    fn nb(&self, x: usize, a: usize, s: isize) -> usize {
        let y = x as isize + s;
        if y >= 0 && (y as usize) < self.n[a] {
            y as usize
        } else if self.periodic[a] {
            y.rem_euclid(self.n[a] as isize) as usize
        } else {
            x
        }
    }

    /// The neighbours of each coordinate along axis a (h: the cell size), for the central
    /// differences: their span is 2h, or h where one of them is clamped.
    fn axis_neighbours(&self, a: usize, h: f64) -> Vec<AxisNeighbours> {
        let stride = [1, self.n[0], self.n[0] * self.n[1]][a] as isize;
        (0..self.n[a])
            .map(|x| {
                let (m, p) = (self.nb(x, a, -1), self.nb(x, a, 1));
                let span = (p as f64 - m as f64).rem_euclid(self.n[a] as f64).max(1.0) * h;
                let span_m = if self.periodic[a] && self.n[a] == 2 { 2.0 * h } else { span };
                AxisNeighbours { lo: (m as isize - x as isize) * stride, hi: (p as isize - x as isize) * stride, inv_span: 1.0 / span_m }
            })
            .collect()
    }

    fn face(&self, a: usize, c: [usize; 3]) -> usize {
        let mut d = self.n;
        d[a] += 1;
        c[0] + d[0] * (c[1] + d[1] * c[2])
    }

    /// Index offset between face a of a cell and the face above it along a.
    fn face_up(&self, a: usize) -> usize {
        self.face(a, [usize::from(a == 0), usize::from(a == 1), usize::from(a == 2)])
    }
}

/// Per-cell results of the gradient pass: S^2, grad k . grad omega / omega, F1, nu_t.
#[derive(Clone, Copy, Default)]
struct Derived {
    strain2: f64,
    cross: f64,
    f1: f64,
    nu_t: f64,
}

/// Per-wall-cell results of the law of the wall: production of k, omega, nu_t.
#[derive(Clone, Copy, Default)]
struct WallValues {
    production: f64,
    omega: f64,
    nu_t: f64,
}

impl KOmegaSst {
    /// Advances k and omega by `dt` (s) in the velocity field of `fluid`, with molecular
    /// kinematic viscosity `nu` (m^2/s), and updates the eddy viscosity. Each pass writes one
    /// result per cell from read-only inputs (rayon over rows or cells, `par::for_rows` and
    /// `for_each`), so the result does not depend on the thread count.
    pub fn update(&mut self, fluid: &FluidState, turb: &mut TurbulenceState, dt: f64, nu: f64) -> Result<(), FluidError> {
        let n = self.n;
        let h = self.h;
        let inv_h = 1.0 / h;
        let cells = n[0] * n[1] * n[2];
        let grid = Grid { n, periodic: self.periodic };
        let cs = self.constants.clone();
        // index offset from face a of a cell to the face above it along a
        let face_up = [0, 1, 2].map(|a| grid.face_up(a));
        // cell-centre velocities
        for a in 0..3 {
            let v = fluid.velocity(a);
            // face a of cell (i, j, k) and the one above it along a, row by row (no index division)
            let up = face_up[a];
            for_rows(&mut self.u_cell[a], n[0], |row, out| {
                let lo0 = grid.face(a, [0, row % n[1], row / n[1]]);
                for (i, o) in out.iter_mut().enumerate() {
                    *o = 0.5 * (v[lo0 + i] + v[lo0 + i + up]);
                }
            });
        }
        // strain rate S^2 = 2 S_ij S_ij, cross-diffusion grad k . grad omega / omega, F1, nu_t
        let (kf, wf) = (&turb.k_cell_m2_s2, &turb.omega_cell_per_s);
        {
            let (u_cell, is_fluid, wall_distance, nbs, spans) =
                (&self.u_cell, &self.fluid, &self.wall_distance_m, &self.neighbours, &self.fluid_span);
            let v = [fluid.velocity(0), fluid.velocity(1), fluid.velocity(2)];
            // Cells outside the fluid (in a row's span or not) keep their `Derived::default()` (nu_t = 0).
            for_rows(&mut self.derived, n[0], |row, out| {
                let (j, k) = (row % n[1], row / n[1]);
                let face0 = [0, 1, 2].map(|a| grid.face(a, [0, j, k]));
                let (lo, hi) = spans[row];
                for (i, out) in out.iter_mut().enumerate().take(hi as usize).skip(lo as usize) {
                    let ci = i + n[0] * row;
                    if !is_fluid[ci] {
                        continue;
                    }
                    let c = [i, j, k];
                    let mut grad = [[0.0; 3]; 3]; // grad[a][b] = d u_a / d x_b
                    let mut gk = [0.0; 3];
                    let mut gw = [0.0; 3];
                    for b in 0..3 {
                        if n[b] == 1 {
                            continue;
                        }
                        let nb = nbs[b][c[b]];
                        let inv_span = nb.inv_span;
                        let (mi, pi) = ((ci as isize + nb.lo) as usize, (ci as isize + nb.hi) as usize);
                        for a in 0..3 {
                            grad[a][b] = if a == b {
                                let lo = face0[a] + i;
                                (v[a][lo + face_up[a]] - v[a][lo]) * inv_h
                            } else {
                                (u_cell[a][pi] - u_cell[a][mi]) * inv_span
                            };
                        }
                        gk[b] = (kf[pi] - kf[mi]) * inv_span;
                        gw[b] = (wf[pi] - wf[mi]) * inv_span;
                    }
                    let mut s2 = 0.0;
                    for a in 0..3 {
                        for b in 0..3 {
                            let sab = 0.5 * (grad[a][b] + grad[b][a]);
                            s2 += 2.0 * sab * sab;
                        }
                    }
                    let (kk, ww) = (kf[ci].max(K_MIN), wf[ci].max(OMEGA_MIN));
                    let dot = gk[0] * gw[0] + gk[1] * gw[1] + gk[2] * gw[2];
                    let y = wall_distance[ci];
                    let cd = (2.0 * cs.sigma_omega2 * dot / ww).max(1e-10);
                    let a1 = ((kk.sqrt() / (cs.beta_star * ww * y)).max(500.0 * nu / (y * y * ww)))
                        .min(4.0 * cs.sigma_omega2 * kk / (cd * y * y));
                    let a2 = (2.0 * kk.sqrt() / (cs.beta_star * ww * y)).max(500.0 * nu / (y * y * ww));
                    let f2 = (a2 * a2).tanh();
                    *out = Derived {
                        strain2: s2,
                        cross: dot / ww,
                        f1: (a1.powi(4)).tanh(),
                        nu_t: cs.a1 * kk / (cs.a1 * ww).max(s2.sqrt() * f2),
                    };
                }
            });
        }
        // wall cells: the law of the wall (Spalding) at the cell-centre speed and distance gives
        // u_tau, the local total viscosity nu Y'(u+), the production tau_w dU/dy nu_t/(nu + nu_t),
        // omega = sqrt(omega_vis^2 + omega_log^2) and the wall-function nu_t = y u_tau^2/|u| - nu
        {
            let (u_cell, wall_cell, wall_distance) = (&self.u_cell, &self.wall_cell, &self.wall_distance_m);
            let law = cs.spalding();
            for_each(&mut self.wall_values, |ci, out| {
                if !wall_cell[ci] {
                    return;
                }
                let y = wall_distance[ci];
                let speed = (u_cell[0][ci].powi(2) + u_cell[1][ci].powi(2) + u_cell[2][ci].powi(2)).sqrt();
                let ut = law.friction_velocity(speed, y, nu);
                let w_vis = 6.0 * nu / (cs.beta1 * y * y);
                let w_log = ut / (cs.beta_star.sqrt() * cs.kappa * y);
                out.omega = (w_vis * w_vis + w_log * w_log).sqrt();
                out.nu_t = if speed > 0.0 { (y * ut * ut / speed - nu).max(0.0) } else { 0.0 };
                out.production = if ut > 0.0 {
                    let ku = cs.kappa * speed / ut;
                    let dy_du = 1.0 + law.e * cs.kappa * (ku.exp() - 1.0 - ku - ku * ku / 2.0);
                    let du_dy = ut * ut / (nu * dy_du);
                    ut * ut * du_dy * (dy_du - 1.0) / dy_du
                } else {
                    0.0
                };
            });
        }
        // transport and sources, omega in the wall cells from the law of the wall
        let blend = |f1: f64, p1: f64, p2: f64| f1 * p1 + (1.0 - f1) * p2;
        let (gamma1, gamma2) = (cs.gamma1(), cs.gamma2());
        {
            let (is_fluid, open, derived, wall_cell, wall_values, nbs, spans) =
                (&self.fluid, &self.open, &self.derived, &self.wall_cell, &self.wall_values, &self.neighbours, &self.fluid_span);
            let v = [fluid.velocity(0), fluid.velocity(1), fluid.velocity(2)];
            // Outside the fluid (and the rows' spans) k and omega stay as they are.
            for_rows(&mut self.kw_new, n[0], |row, out| {
                let (j, k) = (row % n[1], row / n[1]);
                let face0 = [0, 1, 2].map(|a| grid.face(a, [0, j, k]));
                let (lo, hi) = spans[row];
                for (i, out) in out.iter_mut().enumerate().take(hi as usize).skip(lo as usize) {
                    let ci = i + n[0] * row;
                    if !is_fluid[ci] {
                        continue;
                    }
                    let c = [i, j, k];
                    let mut tk = 0.0;
                    let mut tw = 0.0;
                    let Derived { strain2: s2, cross, f1: f1c, nu_t: nut } = derived[ci];
                    for a in 0..3 {
                        if n[a] == 1 && grid.periodic[a] {
                            continue;
                        }
                        let nb = nbs[a][c[a]];
                        for s in [-1isize, 1] {
                            let f = face0[a] + i + if s > 0 { face_up[a] } else { 0 };
                            let ap = open[a][f];
                            if ap == 0.0 {
                                continue;
                            }
                            let ni = (ci as isize + if s > 0 { nb.hi } else { nb.lo }) as usize;
                            if !is_fluid[ni] || ni == ci {
                                continue;
                            }
                            // outward velocity and upwind values
                            let un = v[a][f] * s as f64;
                            let (k_up, w_up) = if un > 0.0 { (kf[ci], wf[ci]) } else { (kf[ni], wf[ni]) };
                            let dn = &derived[ni];
                            let f1f = 0.5 * (f1c + dn.f1);
                            let ntf = 0.5 * (nut + dn.nu_t);
                            let gk = nu + blend(f1f, cs.sigma_k1, cs.sigma_k2) * ntf;
                            let gw = nu + blend(f1f, cs.sigma_omega1, cs.sigma_omega2) * ntf;
                            tk += ap * (-un * k_up + gk * (kf[ni] - kf[ci]) * inv_h) * inv_h;
                            tw += ap * (-un * w_up + gw * (wf[ni] - wf[ci]) * inv_h) * inv_h;
                        }
                    }
                    let (kk, ww) = (kf[ci].max(K_MIN), wf[ci].max(OMEGA_MIN));
                    let prod = if wall_cell[ci] { wall_values[ci].production } else { (nut * s2).min(10.0 * cs.beta_star * kk * ww) };
                    let gamma = blend(f1c, gamma1, gamma2);
                    let beta = blend(f1c, cs.beta1, cs.beta2);
                    let prod_w = if nut > 0.0 { gamma * prod / nut } else { gamma * s2 };
                    let cdw = 2.0 * (1.0 - f1c) * cs.sigma_omega2 * cross;
                    let k_new = floor_at((kf[ci] + dt * (tk + prod)) / (1.0 + dt * cs.beta_star * ww), K_MIN);
                    let (src, sink) = if cdw >= 0.0 { (cdw, 0.0) } else { (0.0, -cdw / ww) };
                    let omega_new = if wall_cell[ci] {
                        wall_values[ci].omega
                    } else {
                        floor_at((wf[ci] + dt * (tw + prod_w + src)) / (1.0 + dt * (beta * ww + sink)), OMEGA_MIN)
                    };
                    *out = [k_new, omega_new];
                }
            });
        }
        // nu_t (the wall function's in the wall cells), F1, k and omega, written only once all
        // are finite, so that a failed update leaves the state and the model's outputs as they were
        let (derived, wall_cell, wall_values, is_fluid, kw_new) = (&self.derived, &self.wall_cell, &self.wall_values, &self.fluid, &self.kw_new);
        let nu_t_of = |ci: usize| if wall_cell[ci] { wall_values[ci].nu_t } else { derived[ci].nu_t };
        let bad = |ci: usize| is_fluid[ci] && !(kw_new[ci][0].is_finite() && kw_new[ci][1].is_finite() && nu_t_of(ci).is_finite());
        if let Some(ci) = (0..cells).find(|&ci| bad(ci)) {
            let c = grid.coords(ci);
            let field = if !kw_new[ci][0].is_finite() {
                "k_cell_m2_s2"
            } else if !kw_new[ci][1].is_finite() {
                "omega_cell_per_s"
            } else {
                "eddy_viscosity_cell_m2_s"
            };
            let x = |a: usize| self.origin_m[a] + (c[a] as f64 + 0.5) * h;
            return Err(FluidError::NonFinite { field, index: c, position_m: [x(0), x(1), x(2)], time_s: fluid.time_s });
        }
        for ci in 0..cells {
            self.nu_t[ci] = nu_t_of(ci);
            self.f1[ci] = derived[ci].f1;
            if is_fluid[ci] {
                [turb.k_cell_m2_s2[ci], turb.omega_cell_per_s[ci]] = kw_new[ci];
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Law: Newton's method on the increasing convex `F(u+) = u+ Y(u+) - Re_y` converges
    /// quadratically, so from the log-law seed (or the bracket's middle) the inversion of
    /// Spalding's law takes a handful of steps over the sublayer, buffer and log layer
    /// (u+ = 1.01 ... 35 on a geometric grid of 400 points): at most 10 here, 8 measured. Fails
    /// if the iteration throws a converged root away: before the fix a step that rounded onto
    /// the bracket's end was replaced by a bisection (on this grid 241 of the 400 took more than
    /// 10 steps, up to 55, by a replica of that loop; on a 3 ms rig run 150,000 of 2.4 million
    /// wall-cell inversions took 53-55 steps, 18.5 on average).
    #[test]
    fn spalding_inversion_converges_in_a_few_newton_steps() {
        let c = SstConstants::default();
        let (nu, y) = (1.575e-5, 5e-4);
        let mut worst = 0;
        for i in 0..400 {
            let u_plus = 1.01 * (35.0f64 / 1.01).powf(i as f64 / 399.0);
            let u_tau = c.spalding_y_plus(u_plus) * nu / y;
            let (got, steps) = c.spalding().friction_velocity_newton(u_plus * u_tau, y, nu);
            assert!((got / u_tau - 1.0).abs() < 1e-12, "u+ {u_plus}: {got} vs {u_tau}");
            worst = worst.max(steps);
        }
        assert!((1..=10).contains(&worst), "{worst} Newton steps");
    }

    /// Law: a central difference along an axis spans the two neighbours' centres. Inside the
    /// grid they are x - 1 and x + 1 (2h apart); a periodic axis wraps them (2h, also on a
    /// periodic axis of 2 cells, where both are the other cell); a closed side clamps the missing
    /// one to the cell itself (h). Exact: offsets are integers, spans h or 2h.
    #[test]
    fn axis_neighbours_wrap_or_clamp_for_central_differences() {
        let h = 0.5;
        let grid = Grid { n: [4, 2, 3], periodic: [true, true, false] };
        let stride = [1isize, 4, 8];
        // (axis, x): (lower neighbour, upper neighbour, span in h)
        let expect: [(usize, usize, usize, usize, f64); 9] = [
            (0, 0, 3, 1, 2.0),
            (0, 1, 0, 2, 2.0),
            (0, 2, 1, 3, 2.0),
            (0, 3, 2, 0, 2.0),
            (1, 0, 1, 1, 2.0),
            (1, 1, 0, 0, 2.0),
            (2, 0, 0, 1, 1.0),
            (2, 1, 0, 2, 2.0),
            (2, 2, 1, 2, 1.0),
        ];
        let nbs = [0, 1, 2].map(|a| grid.axis_neighbours(a, h));
        for (a, x, lo, hi, span_h) in expect {
            let nb = nbs[a][x];
            assert_eq!(nb.lo, (lo as isize - x as isize) * stride[a], "axis {a}, x {x}: lower");
            assert_eq!(nb.hi, (hi as isize - x as isize) * stride[a], "axis {a}, x {x}: upper");
            assert_eq!(nb.inv_span, 1.0 / (span_h * h), "axis {a}, x {x}: span");
        }
    }
}
