//! Fluid solver: incompressible Navier-Stokes on a staggered Cartesian grid with an embedded
//! boundary (DESIGN.md §4). This is the laminar core: k-omega SST, wall functions, the
//! volume-averaged (particle-laden) form and the wiring into case files come later (issue 3).
//!
//! - [`domain`]: the grid and the embedded boundary as plain arrays ([`FluidDomain`]): cell fluid
//!   fractions, face apertures, the signed distance at cell centres, and one patch id per boundary
//!   face naming a [`PatchBc`] (wall, prescribed pressure, prescribed velocity); periodic axes.
//! - [`solver`]: the state ([`FluidState`], plain data) apart from the workspace ([`FluidSolver`]),
//!   and the step: Heun (RK2) with a projection per stage, van Leer / Koren TVD advection,
//!   explicit interior viscosity, Crank-Nicolson wall shear from the wall distance, adaptive
//!   dt (CFL, viscous limit, cap). The equations and their discretisation are in its docs.
//! - [`poisson`]: the pressure Poisson equation with aperture coefficients, by conjugate gradients
//!   preconditioned with a geometric multigrid V-cycle.
//!
//! Verification: `tests/fluid.rs` (plane and circular Poiseuille with walls off the grid and
//! their orders of convergence, start-up of channel flow, Ghia's cavity, Taylor-Green decay and
//! its orders, mass conservation, determinism across thread counts).

pub mod domain;
mod par;
pub mod poisson;
pub mod solver;

pub use domain::{FluidDomain, PatchBc, Side};
pub use poisson::{PoissonParams, PoissonReport, PoissonSolver};
pub use solver::{DtLimit, FluidParams, FluidSolver, FluidState, Limiter, StepInfo};

/// Errors of the fluid solver.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum FluidError {
    #[error("pressure solve did not converge: relative residual {residual:e} after {iterations} iterations")]
    NoConvergence { residual: f64, iterations: usize },
    #[error("non-finite {field} at index {index:?} (position {position_m:?} m) at time {time_s} s")]
    NonFinite { field: &'static str, index: [usize; 3], position_m: [f64; 3], time_s: f64 },
    #[error("invalid fluid domain: {0}")]
    InvalidDomain(String),
    #[error("invalid fluid parameters: {0}")]
    InvalidParams(String),
}
