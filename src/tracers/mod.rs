//! Fine API particles (paper §2.2.4, Appendix C): one-way Lagrangian point tracers with
//! Schiller-Naumann drag, gravity, Gosman-Ioannides stochastic eddy interaction and hard-sphere
//! wall rebound, as OpenFOAM's `icoUncoupledKinematicCloud` with `StochasticDispersionRAS` that
//! the paper ran. The tracers see the fluid; the fluid does not see them.
//!
//! State and workspace apart: [`TracerSet`] is plain serialisable data (struct of arrays with
//! stable ids, each tracer's RNG state, the departures); [`TracerStepper`] holds the parameters
//! and per-step scratch. The environment is two small traits, [`FlowField`] (velocity, k, omega
//! at a point) and [`TracerDomain`] (walls and open boundaries), with the real implementations
//! [`GridFlow`] (the MAC grid and the SST fields) and [`DeviceDomain`] (the device and its wall
//! SDF), so the laws are testable without a device.
//!
//! ## Drag and gravity (Schiller & Naumann 1933)
//! With the seen velocity `u_s = u(x) + u'` (mean flow plus the eddy fluctuation), slip
//! `w = v - u_s`, `Re = rho_f d |w| / mu`:
//!
//! ```text
//! dv/dt = (u_s - v) / tau + g,   tau = tau_St / f(Re),   tau_St = rho_p d^2 / (18 mu),
//! f(Re) = C_D Re / 24 = 1 + 0.15 Re^0.687 (Re < 1000),  0.44 Re / 24 (Re >= 1000).
//! ```
//!
//! Gravity acts in full (no buoyancy: `rho_f / rho_p` = 8e-4 for lactose in air, as the paper's
//! tracers). Pressure-gradient, added-mass, Basset and lift forces are neglected, as in the paper.
//!
//! **Update** over a piece of length `h` with `u_s` and `tau` frozen at its start (exact for that
//! linear ODE, so stable and accurate for `tau` far below `h`: `tau_St` = 42 us for 3 um lactose,
//! the paper's step 5 us, the fluid step ~25 us). With the asymptote `a = u_s + g tau` and
//! `E = 1 - exp(-h / tau)` (computed as `-expm1(-h / tau)`):
//!
//! ```text
//! v(h) = a + (v0 - a)(1 - E),      x(h) = x0 + a h + (v0 - a) tau E.
//! ```
//!
//! A fluid step of length `dt_fluid` is cut into `n = ceil(dt_fluid / fines.dt_s)` equal
//! sub-steps; `u` and `k, omega` are read once per sub-step at its start position, the flow is
//! frozen over the fluid step (the state handed in). A sub-step is further cut at the end of an
//! eddy (below), so that each piece has one `u'` (at most [`MAX_PIECES`] pieces; past that the
//! last eddy runs to the end of the sub-step).
//!
//! ## Stochastic eddy interaction (Gosman & Ioannides 1983; OpenFOAM StochasticDispersionRAS)
//! Constants: `beta* = 0.09`, `C_mu^(3/4) = 0.16432`. At the tracer, from the SST fields:
//!
//! ```text
//! eps = beta* k omega,   T_e = k / eps = 1 / (beta* omega)   (eddy lifetime),
//! L_e = C_mu^(3/4) k^(3/2) / eps                            (eddy length),
//! u'  = sqrt(2k/3) (N1, N2, N3),   N_i independent standard normals (Box-Muller),
//! ```
//!
//! drawn when the time left in the current eddy has run out. The interaction time is
//! `min(T_e, t_cross)`, with the eddy-crossing time of Gosman & Ioannides for a particle that
//! relaxes towards the eddy velocity: starting with slip `s0 = |v - u - u'|`, its displacement
//! relative to the eddy is `tau s0 (1 - exp(-t / tau))`, which reaches `L_e` at
//!
//! ```text
//! t_cross = -tau ln(1 - L_e / (tau s0))   if L_e < tau s0,   else never (the particle is
//! trapped in the eddy and t_int = T_e).
//! ```
//!
//! For `tau s0 >> L_e` (heavy particles) this is `L_e / s0`, OpenFOAM's form; for the fines
//! (`tau s0` ~ 40 um against `L_e` ~ mm) it is the eddy lifetime, so the seen velocity is
//! piecewise constant over intervals of `T_e`. Its Lagrangian integral time is then `T_e / 2`
//! (autocorrelation `1 - s/T_e` for `s < T_e`) and the mean-square displacement per component
//! grows as `2 (2k/3) (T_e/2) t = (2k/3) T_e t` (tested). Two deliberate differences from
//! OpenFOAM's StochasticDispersionRAS: OpenFOAM draws `u' = sqrt(2k/3) |N| e` with `e` a uniform
//! unit vector, which gives a variance of `2k/9` per component, not the `2k/3` of an isotropic
//! fluctuation; and it uses `L_e / |u - v|` without the relaxation, which for a tracer that
//! follows the eddy is a spurious ~0.2 `T_e`. Where `k <= K_MIN` or `omega <= 0` (laminar
//! flow, `GridFlow` without turbulence) `u' = 0`. `Dispersion::None` switches all of this off.
//!
//! Each tracer has its own SplitMix64 stream, seeded from (case seed, tracer id), so the tracks
//! do not depend on the thread count nor on which other tracers exist (tested bitwise).
//!
//! ## Walls and open boundaries
//! After each sub-step, a tracer whose centre is within its radius `r` of a wall (wall SDF `d`,
//! unit normal `n` into the fluid; `d < 0` if it crossed) is reflected to `x + 2 (r - d) n` and,
//! if it is approaching (`v_n = v.n < 0`), rebounds as a hard sphere without rotation:
//!
//! ```text
//! v_n' = -e v_n;   normal impulse per mass J = (1 + e) |v_n|;
//! |v_t| <= mu J:   v_t' = 0                       (sticking impact),
//! else:            v_t' = v_t (1 - mu J / |v_t|)  (sliding impact, Coulomb).
//! ```
//!
//! So `|v_n'| <= |v_n|` and `|v_t'| <= |v_t|`: the kinetic energy never grows at an impact. A
//! reflection is repeated (corners) up to [`MAX_REFLECTIONS`] times; should the tracer still be
//! within `r` of a wall it is put back where the sub-step started. Then the open boundaries: a
//! tracer outside the device's fluid domain has left it, through the patch `Device::fluid` names:
//! an `outlet` patch counts it once as emitted, anything else (an inlet, a wall it went through,
//! the domain box) as lost with the reason; a non-finite position or velocity is lost too. A
//! departed tracer leaves the active arrays; its departure (time = end of the sub-step, patch,
//! position, velocity) is kept. `released = in_device + emitted + lost` holds at every call.
//!
//! Cost: each tracer keeps the point of its last wall check and its clearance there, `d - r`,
//! and the point of its last exit check and the distance to the domain boundary there
//! (`-Device::fluid`, walls included); both distances are 1-Lipschitz lower bounds, so while it
//! has moved less than the one, no rebound, and less than the other, no exit, is possible and
//! that check is skipped (exact: a skipped check would have done nothing). A tracer resting on a
//! wall is wall-checked every sub-step but exit-checked only once it has moved about its radius.
//!
//! ## Outputs
//! [`TracerSet::counts`], [`TracerSet::take_interval`] (emitted in an output interval),
//! [`TracerSet::emission_summary`] (peak of the outlet emission histogram, times to 10/50/90 %
//! of the released tracers emitted), and the mean k felt by the fines
//! ([`TracerStepReport::mean_k_m2_s2`], [`mean_k_at_tracers`]).

mod env;
mod set;
mod step;
#[cfg(test)]
mod tests;

pub use env::{DeviceDomain, Exit, FlowField, GridFlow, TracerDomain};
pub use set::{
    Counts, Departure, EMISSION_BIN_WIDTH_S, EmissionSummary, Fate, LossReason, ReleaseError, TracerId, TracerInterval, TracerSet,
    sample_uniform_in,
};
pub use step::{
    BETA_STAR, C_MU_3_4, K_MIN, MAX_PIECES, MAX_REFLECTIONS, TracerError, TracerParams, TracerStepReport, TracerStepper, mean_k_at_tracers,
    rebound,
};
