//! The Tracers stage: sub-stepped exact-relaxation integration, eddy interaction, walls, exits
//! (equations in the module doc of [`crate::tracers`]).

use rayon::prelude::*;

use crate::Vec3;
use crate::case::{Dispersion, FinesConfig, FluidConfig};
use crate::dem::SplitMix64;

use super::env::{Exit, FlowField, TracerDomain};
use super::set::{Departure, Fate, LossReason, TracerSet};

/// `beta*` of `eps = beta* k omega`.
pub const BETA_STAR: f64 = 0.09;
/// `C_mu^(3/4)` (C_mu = 0.09) of the eddy length `L_e = C_mu^(3/4) k^(3/2) / eps`.
pub const C_MU_3_4: f64 = 0.16432;
/// Below this k (m^2/s^2) the flow is taken as laminar: no fluctuation.
pub const K_MIN: f64 = 1e-12;
/// Most pieces (eddies) per sub-step; past that the last eddy runs to the sub-step's end.
pub const MAX_PIECES: usize = 16;
/// Most wall reflections per sub-step before a tracer is put back at the sub-step's start.
pub const MAX_REFLECTIONS: usize = 8;

/// Parameters of the tracers, SI.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TracerParams {
    pub diameter_m: f64,
    pub density_kg_m3: f64,
    pub restitution: f64,
    pub sliding_friction: f64,
    /// Largest sub-step, s.
    pub dt_s: f64,
    pub dispersion: Dispersion,
    pub air_density_kg_m3: f64,
    pub air_viscosity_pa_s: f64,
    pub gravity_m_s2: Vec3,
}

impl TracerParams {
    /// From the case's `[fines]` and `[fluid]` sections and the gravity vector.
    pub fn from_case(fines: &FinesConfig, fluid: &FluidConfig, gravity_m_s2: Vec3) -> Self {
        Self {
            diameter_m: fines.diameter_um * 1e-6,
            density_kg_m3: fines.density_kg_m3,
            restitution: fines.restitution,
            sliding_friction: fines.sliding_friction,
            dt_s: fines.dt_s,
            dispersion: fines.dispersion,
            air_density_kg_m3: fluid.density_kg_m3,
            air_viscosity_pa_s: fluid.viscosity_pa_s,
            gravity_m_s2,
        }
    }

    /// Stokes relaxation time `rho_p d^2 / (18 mu)`, s.
    pub fn stokes_relaxation_time_s(&self) -> f64 {
        self.density_kg_m3 * self.diameter_m * self.diameter_m / (18.0 * self.air_viscosity_pa_s)
    }

    /// Relaxation time at slip speed `slip_m_s` under Schiller-Naumann, s.
    pub fn relaxation_time_s(&self, slip_m_s: f64) -> f64 {
        Kernel::new(self).tau(slip_m_s)
    }

    /// Eddy interaction time, s, for turbulence `k` (m^2/s^2), `omega` (1/s) and the slip speed
    /// to the new eddy `slip_m_s`: `min(T_e, t_cross)` (module doc; needs `k > 0`, `omega > 0`).
    pub fn eddy_interaction_time_s(&self, k: f64, omega: f64, slip_m_s: f64) -> f64 {
        Kernel::new(self).interaction_time(k, omega, slip_m_s)
    }
}

/// What one call of [`TracerStepper::step`] did.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TracerStepReport {
    pub substeps: usize,
    pub substep_s: f64,
    pub emitted: u64,
    pub lost: u64,
    /// Wall impacts (approaching tracers rebounded).
    pub impacts: u64,
    /// Mean k at the tracers over all tracer sub-steps of the call (the turbulence the fines
    /// feel), m^2/s^2; `None` without tracers.
    pub mean_k_m2_s2: Option<f64>,
    /// Boundary checks done (wall and exit checks, each one or more evaluations).
    pub boundary_checks: u64,
}

#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TracerError {
    #[error("the fluid step must be finite and >= 0, got {dt_s} s")]
    InvalidStep { dt_s: f64 },
    #[error("fines.dt_s must be finite and > 0, got {dt_s} s")]
    InvalidSubstep { dt_s: f64 },
}

/// Per-tracer result of a call (scratch).
#[derive(Debug, Clone, Copy, Default)]
struct Outcome {
    departure: Option<Departure>,
    impacts: u32,
    checks: u32,
    /// Sum of k over the tracer's sub-steps, and their number.
    k_sum: f64,
    k_samples: u32,
}

/// The stage: parameters and scratch.
pub struct TracerStepper {
    pub params: TracerParams,
    outcomes: Vec<Outcome>,
}

/// Constants of the kernel, derived once per call.
#[derive(Clone, Copy)]
struct Kernel {
    radius_m: f64,
    tau_stokes_s: f64,
    /// `rho_f d / mu`: Re per unit slip speed.
    re_per_slip: f64,
    gravity: Vec3,
    restitution: f64,
    friction: f64,
}

impl Kernel {
    fn new(p: &TracerParams) -> Self {
        Self {
            radius_m: 0.5 * p.diameter_m,
            tau_stokes_s: p.stokes_relaxation_time_s(),
            re_per_slip: p.air_density_kg_m3 * p.diameter_m / p.air_viscosity_pa_s,
            gravity: p.gravity_m_s2,
            restitution: p.restitution,
            friction: p.sliding_friction,
        }
    }

    /// Eddy interaction time `min(T_e, t_cross)` at slip `s0` to the new eddy (module doc).
    #[inline]
    fn interaction_time(&self, k: f64, omega: f64, s0: f64) -> f64 {
        let eps = BETA_STAR * k * omega;
        let lifetime = k / eps;
        let length = C_MU_3_4 * k * k.sqrt() / eps;
        let tau = self.tau(s0);
        let reach = tau * s0;
        if length < reach { lifetime.min(-tau * (-length / reach).ln_1p()) } else { lifetime }
    }

    /// Schiller-Naumann relaxation time at slip speed `s`: `tau_St / f(Re)`.
    #[inline]
    fn tau(&self, s: f64) -> f64 {
        let re = self.re_per_slip * s;
        let f = if re < 1000.0 { 1.0 + 0.15 * re.powf(0.687) } else { 0.44 * re / 24.0 };
        self.tau_stokes_s / f
    }
}

/// Standard normal by Box-Muller (one of the pair used; two uniforms per draw).
#[inline]
fn normal(rng: &mut SplitMix64) -> f64 {
    let u1 = 1.0 - rng.next_f64(); // (0, 1]
    let u2 = rng.next_f64();
    (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos()
}

/// Hard-sphere rebound of a point particle without rotation on a wall of unit normal `n` (into
/// the fluid), for an approaching velocity (`v.n < 0`): the normal component times `-e`, the
/// tangential one reduced by at most `mu (1 + e) |v_n|` (Coulomb), to zero if that suffices
/// (sticking). A velocity not approaching is returned unchanged.
pub fn rebound(v: Vec3, n: &Vec3, restitution: f64, sliding_friction: f64) -> Vec3 {
    let vn = v.dot(n);
    if vn >= 0.0 {
        return v;
    }
    let vt = v - vn * n;
    let vt_mag = vt.norm();
    let max_change = sliding_friction * (1.0 + restitution) * (-vn);
    let vt_after = if vt_mag <= max_change { Vec3::zeros() } else { vt * (1.0 - max_change / vt_mag) };
    vt_after - restitution * vn * n
}

/// Mean k at the active tracers' positions, m^2/s^2 (`None` without tracers).
pub fn mean_k_at_tracers(set: &TracerSet, flow: &impl FlowField) -> Option<f64> {
    (!set.is_empty()).then(|| set.position.iter().map(|x| flow.k_omega(x).0).sum::<f64>() / set.len() as f64)
}

/// One tracer's mutable state.
struct Tracer<'a> {
    x: &'a mut Vec3,
    v: &'a mut Vec3,
    up: &'a mut Vec3,
    eddy_left: &'a mut f64,
    rng: &'a mut SplitMix64,
    wall_checked_at: &'a mut Vec3,
    wall_clearance: &'a mut f64,
    exit_checked_at: &'a mut Vec3,
    exit_clearance: &'a mut f64,
}

impl TracerStepper {
    pub fn new(params: TracerParams) -> Self {
        Self { params, outcomes: Vec::new() }
    }

    /// Advances the tracers over the fluid step `[t_start_s, t_start_s + dt_fluid_s]` in
    /// `ceil(dt_fluid / dt_s)` equal sub-steps with the flow frozen; removes and records those
    /// that left. Parallel over tracers; the result does not depend on the thread count.
    pub fn step(
        &mut self,
        set: &mut TracerSet,
        flow: &impl FlowField,
        domain: &impl TracerDomain,
        t_start_s: f64,
        dt_fluid_s: f64,
    ) -> Result<TracerStepReport, TracerError> {
        if !(dt_fluid_s.is_finite() && dt_fluid_s >= 0.0) {
            return Err(TracerError::InvalidStep { dt_s: dt_fluid_s });
        }
        if !(self.params.dt_s.is_finite() && self.params.dt_s > 0.0) {
            return Err(TracerError::InvalidSubstep { dt_s: self.params.dt_s });
        }
        let n_sub = (dt_fluid_s / self.params.dt_s).ceil() as usize;
        if n_sub == 0 || set.is_empty() {
            return Ok(TracerStepReport { substeps: n_sub, ..Default::default() });
        }
        let h = dt_fluid_s / n_sub as f64;
        let kernel = Kernel::new(&self.params);
        let n = set.len();
        self.outcomes.clear();
        self.outcomes.resize(n, Outcome::default());
        // `match` once: the kernel is generic over the dispersion model.
        let run = match self.params.dispersion {
            Dispersion::None => advance::<false, _, _>,
            Dispersion::GosmanIoannides => advance::<true, _, _>,
        };
        let ids = &set.id;
        (
            set.position.par_iter_mut(),
            set.velocity.par_iter_mut(),
            set.fluctuation.par_iter_mut(),
            set.eddy_time_left_s.par_iter_mut(),
            set.rng.par_iter_mut(),
            set.wall_checked_at.par_iter_mut(),
            set.wall_clearance_m.par_iter_mut(),
            set.exit_checked_at.par_iter_mut(),
            set.exit_clearance_m.par_iter_mut(),
            self.outcomes.par_iter_mut(),
        )
            .into_par_iter()
            .enumerate()
            .with_min_len(32)
            .for_each(|(i, (x, v, up, eddy_left, rng, wall_checked_at, wall_clearance, exit_checked_at, exit_clearance, out))| {
                let tr = Tracer { x, v, up, eddy_left, rng, wall_checked_at, wall_clearance, exit_checked_at, exit_clearance };
                *out = run(&kernel, flow, domain, tr, t_start_s, h, n_sub);
                if let Some(d) = out.departure.as_mut() {
                    d.id = ids[i];
                }
            });
        // Serial, in storage order: deterministic sums and departure order.
        let mut report = TracerStepReport { substeps: n_sub, substep_s: h, ..Default::default() };
        let mut k_sum = 0.0;
        let mut leaving = Vec::new();
        for (i, o) in self.outcomes.iter().enumerate() {
            report.impacts += o.impacts as u64;
            report.boundary_checks += o.checks as u64;
            k_sum += o.k_sum;
            if let Some(d) = o.departure {
                match d.fate {
                    Fate::Emitted { .. } => report.emitted += 1,
                    _ => report.lost += 1,
                }
                leaving.push((i, d));
            }
        }
        let samples: u64 = self.outcomes.iter().map(|o| o.k_samples as u64).sum();
        report.mean_k_m2_s2 = (samples > 0).then(|| k_sum / samples as f64);
        set.depart(&leaving);
        Ok(report)
    }
}

/// One tracer over `n_sub` sub-steps of `h` from `t0`.
fn advance<const DISPERSE: bool, F: FlowField, D: TracerDomain>(
    kn: &Kernel,
    flow: &F,
    domain: &D,
    tr: Tracer<'_>,
    t0: f64,
    h: f64,
    n_sub: usize,
) -> Outcome {
    let mut out = Outcome::default();
    let Tracer { x, v, up, eddy_left, rng, wall_checked_at, wall_clearance, exit_checked_at, exit_clearance } = tr;
    let r = kn.radius_m;
    for s in 0..n_sub {
        let t_end = t0 + (s + 1) as f64 * h;
        let x_start = *x;
        let u = flow.velocity(x);
        // k is read without dispersion too: the mean k felt by the fines is an output.
        let (k, omega) = flow.k_omega(x);
        out.k_sum += k;
        out.k_samples += 1;
        let turbulent = DISPERSE && k > K_MIN && omega > 0.0;
        if DISPERSE && !turbulent {
            *up = Vec3::zeros();
            *eddy_left = 0.0;
        }
        let mut left = h;
        let mut pieces = 0;
        while left > 0.0 {
            if turbulent && *eddy_left <= 0.0 {
                // A new eddy (module doc): u' ~ N(0, 2k/3) per component; interaction time
                // min(T_e, t_cross) with the relaxing-particle crossing time.
                let sigma = (2.0 * k / 3.0).sqrt();
                *up = sigma * Vec3::new(normal(rng), normal(rng), normal(rng));
                *eddy_left = kn.interaction_time(k, omega, (*v - u - *up).norm());
            }
            pieces += 1;
            let piece = if turbulent && pieces < MAX_PIECES { left.min(*eddy_left) } else { left };
            // Exact relaxation over the piece with u_s and tau frozen (module doc).
            let us = u + *up;
            let tau = kn.tau((*v - us).norm());
            let a = us + kn.gravity * tau;
            let e = -(-piece / tau).exp_m1();
            let dv = *v - a;
            *x += a * piece + dv * (tau * e);
            *v = a + dv * (1.0 - e);
            if turbulent {
                *eddy_left -= piece;
            }
            left -= piece;
        }
        if !(x.iter().all(|c| c.is_finite()) && v.iter().all(|c| c.is_finite())) {
            out.departure = Some(departure(Fate::Lost { time_s: t_end, patch: None, reason: LossReason::NonFinite }, x, v));
            return out;
        }
        // No wall within reach since the last wall check: no rebound possible.
        if (*x - *wall_checked_at).norm() >= *wall_clearance {
            out.checks += 1;
            let (mut d, mut n) = domain.wall(x);
            let mut reflections = 0;
            while d < r {
                if reflections == MAX_REFLECTIONS {
                    *x = x_start;
                    (d, _) = domain.wall(x);
                    break;
                }
                *x += (2.0 * (r - d)) * n;
                if v.dot(&n) < 0.0 {
                    *v = rebound(*v, &n, kn.restitution, kn.friction);
                    out.impacts += 1;
                }
                (d, n) = domain.wall(x);
                reflections += 1;
            }
            *wall_checked_at = *x;
            *wall_clearance = d - r;
        }
        // Not further from the last exit check than the boundary was: still inside.
        if (*x - *exit_checked_at).norm() < *exit_clearance {
            continue;
        }
        out.checks += 1;
        match domain.exit(x) {
            Exit::Inside { clearance_m } => {
                *exit_checked_at = *x;
                *exit_clearance = clearance_m;
            }
            Exit::Outlet { patch } => {
                out.departure = Some(departure(Fate::Emitted { time_s: t_end, patch }, x, v));
                return out;
            }
            Exit::Lost { patch, reason } => {
                out.departure = Some(departure(Fate::Lost { time_s: t_end, patch, reason }, x, v));
                return out;
            }
        }
    }
    out
}

fn departure(fate: Fate, x: &Vec3, v: &Vec3) -> Departure {
    Departure { id: 0, fate, position: *x, velocity: *v }
}
