//! Fluid <-> particle exchange (paper §2.2.3): the CFDEMcoupling "model A" forces of the air on
//! the carriers and their reaction on the air, and the fluid fraction of the particles.
//!
//! - [`laws`]: the drag laws (Di Felice 1994, Gidaspow 1994, Koch & Hill 2001 in the form of
//!   van Buijtenen et al. 2011, Schiller & Naumann 1933) as zero-sized types implementing
//!   [`DragLaw`], and the Saffman-Mei (Mei 1992) and Magnus (Rubinow & Keller 1961; Oesterlé &
//!   Bui Dinh 1998) lifts. Equations in its doc.
//! - [`exchange`]: the workspace [`Exchange`]: solid fraction on the cells, forces on the
//!   particles (`to_particles`), the reaction as face momentum sources (`to_fluid`), and a
//!   [`ExchangeReport`].
//!
//! ## Model A (Zhou, Kuang, Chu & Yu, J. Fluid Mech. 661 (2010) 482)
//! Per particle `F = F_drag + F_lift + F_Magnus - V_s grad p + V_s div tau`; the fluid's
//! momentum equation carries `-eps grad p + div(eps tau) - sum_p F_p / V_cell`. Here the fluid
//! solver's unknown is read as the **superficial** velocity `U = n u` (its `div U = 0` is then
//! the volume-averaged continuity `div(n u) = 0` of a bed whose `n` does not change in time),
//! and the interstitial velocity at a particle is `u_f = U(x_p) / n(x_p)`. The reaction of
//! `-V_s grad p` and `V_s div tau` turns the solver's `-grad p + mu lap U` into
//! `-(1 - phi) grad p + ...`, i.e. model A's `-eps grad p`. With this reading a packed bed gives
//! Ergun's pressure drop with Gidaspow's law at `eps <= 0.8` by construction (test
//! `packed_bed_pressure_drop_follows_ergun`).
//!
//! ## Solid fraction (`Exchange::update_fluid_fraction`)
//! Each particle's volume `V_s` goes to the eight cell centres around it with trilinear
//! (cloud-in-cell) weights `w_c`, scaled by the fluid volume `V_c = h^3 fluid_fraction_cell` and
//! renormalised: `phi_c += V_s w_c / sum_k (w_k V_k)`. So `sum_c phi_c V_c = sum_p V_s` exactly
//! (a cell without fluid gets nothing, its share goes to its fluid neighbours; a small cut cell
//! does not get a huge fraction). Then the implicit smoothing of length `l_s`
//! (`coupling.smoothing_length_um`, 0 = off):
//!
//! ```text
//!   V_c phi_c - l_s^2 h sum_nb A_cn (phi_nb - phi_c) = V_c phi_raw_c
//! ```
//!
//! `A_cn` the aperture of the face between two fluid cells (zero flux to cells without fluid and
//! through non-periodic box sides). Solved by Jacobi-preconditioned CG to `||r|| <= 1e-6 ||b||`
//! (`SmoothingParams`), from `phi_raw`; the result is then written in flux form,
//! `phi = phi_raw - (l_s^2 h / V_c) L x`, which conserves `sum phi V` to round-off whatever the
//! iterate `x`. CG started from `phi_raw` reaches one more cell per iteration, so `phi` is
//! exactly zero beyond (iterations + 1) cells of any particle. Finally `n = 1 - phi` clipped to
//! `[FLUID_FRACTION_MIN, 1]` (0.3: below random close packing; see the constant); `n = 1`
//! exactly where no particle deposits.
//!
//! ## Interpolation and forces (`Exchange::to_particles`)
//! Component `a` of `U` at a particle is trilinear over the eight `a`-faces around its centre,
//! **renormalised over the unknown faces** (`FluidSolver::is_active_face`): near a wall the
//! particle sees the mean of the unknowns, not the wall's zero (a difference within the last
//! cell). The same weights `w_pf` carry the reaction, which is what makes the exchange exactly
//! conservative. `n` at the centre is trilinear over the fluid cells. The laws get
//! `Ur = U/n - u_p` and `n`. `grad p`: component `a` trilinear from `(p_hi - p_lo) / h` on the
//! `a`-faces with a cell on both sides. Vorticity (the lifts): `curl(U) / n`, each derivative a
//! central difference of the interpolated `U` over `+-h/2`. Viscous force `V_s mu lap(U) / n`,
//! `lap` the 7-point Laplacian of the face values (a face that is not an unknown holds its wall
//! or patch value; zero gradient past a box side), interpolated with `w_pf`: a rough form near
//! walls, and a force of order `(d / L)^2` of the drag for a carrier in a flow of scale `L`.
//! A component with no unknown face around the particle exchanges nothing (its force component
//! is set to zero). Each particle is independent: rayon over particles, results independent of
//! the thread count.
//!
//! ## Reaction (`Exchange::to_fluid`)
//! Semi-implicit in the drag, on the faces of each axis (`rho h^3` the face's control mass; the
//! solver keeps full-cell momentum volumes in cut cells):
//!
//! ```text
//!   beta_f = sum_p w_pf beta_p / n_p / (rho h^3),
//!   s_f    = sum_p w_pf (beta_p u_p,a - F_other,p,a) / (rho h^3),
//! ```
//!
//! so the fluid feels `-beta_p (U/n_p - u_p) - F_other` and
//! `sum_f rho h^3 (s_f - beta_f U_f) = -sum_p F_p` at the same `U_f`, to round-off
//! (test `exchange_conserves_momentum_in_a_closed_box`). Deposition is serial in particle
//! order. The reaction is the last `to_particles`'s (CFDEM's order: forces on both sides from
//! one instant, then the DEM sub-steps hold the particle force).
//!
//! ## Not done
//! - The continuity equation stays `div U = 0`: `dn/dt` (a moving bed's displacement flow) is
//!   not in the pressure equation; `n` enters the closures, the interstitial velocity and the
//!   exchange only.
//! - The advection and viscosity of the solver are those of `U`, not `div(U U / n)` and
//!   `div(n tau)`: exact for uniform `n`, an `O(grad n)` error at the edges of dense regions.
//! - The face source fields are not smoothed (only the solid fraction is).
//! - Buoyancy (Archimedes), added mass and Basset forces are neglected, as in the paper.

pub mod exchange;
pub mod laws;

pub use exchange::{Exchange, ExchangeReport, FLUID_FRACTION_MIN, ParticleExchange, SmoothingParams};
pub use laws::{Air, DiFelice, DragLaw, Gidaspow, KochHill, SchillerNaumann};

use crate::fluid::FluidError;

/// Errors of the exchange.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum CouplingError {
    #[error("solid-fraction smoothing did not converge: relative residual {residual:e} after {iterations} iterations")]
    SmoothingNoConvergence { residual: f64, iterations: usize },
    #[error("non-finite {quantity} on particle {index} at {position_m:?} m")]
    NonFinite { quantity: &'static str, index: usize, position_m: [f64; 3] },
    #[error("invalid coupling input: {0}")]
    InvalidInput(String),
    #[error(transparent)]
    Fluid(#[from] FluidError),
}

#[cfg(test)]
mod tests;
