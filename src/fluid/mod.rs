//! Fluid solver: incompressible Navier-Stokes on a staggered Cartesian grid with an embedded
//! boundary (DESIGN.md §4), with k-omega SST: a library with its verification tests, run from
//! case files by the fluid-only scene (`sim::FluidScene`). The volume-averaged (particle-laden)
//! continuity and the inhaler calibration come later (issue 3).
//!
//! - [`domain`]: the grid and the embedded boundary as plain arrays ([`FluidDomain`]): cell fluid
//!   fractions, face apertures, the signed distance at cell centres, and one patch id per boundary
//!   face naming a [`PatchBc`] (wall, prescribed pressure, prescribed velocity); periodic axes.
//! - [`solver`]: the state ([`FluidState`], plain data) apart from the workspace ([`FluidSolver`]),
//!   and the step: Heun (RK2) with a projection per stage (or after the corrector only), van
//!   Leer / Koren TVD or QUICK advection,
//!   explicit interior viscosity, Crank-Nicolson wall shear from the wall distance, adaptive dt
//!   (CFL, viscous limit, cap); an eddy-viscosity field and per-face momentum sources with an
//!   implicit drag part (hooks for the turbulence model and the particle coupling); a steady mode (the same step as pseudo-time, stopped on a relative
//!   rate of change). The equations and their discretisation are in its docs.
//! - [`turbulence`]: k-omega SST (Menter 2003) on the cell centres with Spalding wall functions
//!   and the automatic wall omega ([`KOmegaSst`], state [`TurbulenceState`]); it hands an eddy
//!   viscosity to the solver (`FluidSolver::set_eddy_viscosity`) after each step.
//! - [`poisson`]: the pressure Poisson equation with aperture coefficients, by conjugate gradients
//!   preconditioned with a geometric multigrid V-cycle.
//!
//! ## Choices and their order
//! | part | method | order |
//! |---|---|---|
//! | continuity, pressure | aperture-weighted cut-cell finite volume (Kirkpatrick et al. 2003) | exact discrete div = 0 |
//! | wall shear in cut cells | linear extrapolation through the wall at `theta h` from the SDF (Gibou et al. 2002) | 2 in the solution |
//! | advection | conservative MAC fluxes, van Leer or Koren limiter, or QUICK (unbounded) | 2 where smooth, 1 at extrema (limiters); 2 (QUICK) |
//! | time | Heun for explicit terms, Crank-Nicolson for wall shear, projection per stage | 2 (velocity) |
//! | Poisson | MG-preconditioned CG, symmetric red-black GS, aperture coarsening | to tolerance |
//!
//! Cut cells keep full-cell momentum control volumes: `fluid_fraction_cell` is carried for the
//! coupling and diagnostics but the laminar core does not need it (the apertures and the wall
//! distance carry the geometry).
//!
//! ## Verification (tests/fluid.rs, measured on this machine)
//! | law | grid | measured |
//! |---|---|---|
//! | plane Poiseuille, walls at cell fractions 0.3/0.7 | 10, 20 across | +0.52%, +0.13%, order 1.97 |
//! | same, pressure inlet/outlet | 10 across | identical to body force |
//! | Hagen-Poiseuille in an SDF pipe | 10.6, 21.2, 42.4 across | +0.149%, +0.063%, +0.016% |
//! | start-up, channel (Fourier) / pipe (Bessel) | 20 / 10.6 across | max 0.13% / 0.13% of Q_s |
//! | Ghia cavity Re 100 / 400 | 48^2 / 64^2 / 128^2 | max 0.0070 / 0.0089 / 0.0040 of U |
//! | channel with nu(y) = nu0 (1 + 2 s) as eddy viscosity | 10, 20, 40 | -1.17%, -0.37%, -0.10% |
//! | hydrostatic balance with a tilted cut wall | 16^2 | dp exact to 6e-11, remnant 3.6e-6 g dt |
//! | TVD: top hat advected one period | 64 | stays in [0, 1] |
//! | Brinkman channel, implicit drag source (m H = 6; stiff m H = 100) | 10-80; 20 | +1.2e-4 ... +1.2e-5; Darcy speed exact |
//! | SST homogeneous decay (exact) / Spalding inversion | 4^3 | k 1.8e-5, omega 1e-16 / 1e-10 |
//! | SST channel friction vs Dean | Re_tau 395, 20; 1000, 40 | +2.2%; -0.2% |
//! | SST pipe friction vs Blasius (ignored, 8 min) | Re 1.7e4, 20.6; 3.8e4, 30.6 | +1.7%; -3.1% |
//! | Taylor-Green decay, space | 16-32-64 | orders 2.7, 3.1 (pre-asymptotic, limiter) |
//! | Taylor-Green, time | 32^2, dt 0.08-0.02 | orders 2.02, 2.09 |
//! | mass conservation with a cut cylinder | 48 x 18 | div h/U 4e-10, in/out 2e-14 |

pub mod domain;
pub mod from_voxels;
mod par;
pub mod poisson;
pub mod solver;
pub mod turbulence;

pub use domain::{FluidDomain, PatchBc, Side};
pub use poisson::{PoissonParams, PoissonReport, PoissonSolver};
pub use solver::{
    DtLimit, FluidParams, FluidSolver, FluidState, Limiter, Projection, StageTimes, SteadyParams, SteadyReport, StepInfo,
};
pub use turbulence::{KOmegaSst, SstConstants, TurbulenceState};

/// Errors of the fluid solver.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FluidError {
    #[error("pressure solve did not converge: relative residual {residual:e} after {iterations} iterations")]
    NoConvergence { residual: f64, iterations: usize },
    #[error("non-finite {field} at index {index:?} (position {position_m:?} m) at time {time_s} s")]
    NonFinite { field: &'static str, index: [usize; 3], position_m: [f64; 3], time_s: f64 },
    #[error("no steady state by t = {time_s} s: relative rate of change {change_rate_per_s:e} /s")]
    NotSteady { time_s: f64, change_rate_per_s: f64 },
    #[error("invalid fluid domain: {0}")]
    InvalidDomain(String),
    #[error("invalid fluid parameters: {0}")]
    InvalidParams(String),
}
