//! The fluid-particle force laws, one function (or one zero-sized type) per published law.
//!
//! Notation as in `/work/shared/reference/coupling_formulas.md`: `Ur = u_f - u_p` the slip (the
//! interstitial fluid velocity at the particle centre minus the particle's), `eps` the fluid
//! (void) fraction, `phi = 1 - eps`, `d` the diameter, `V_s = pi d^3 / 6`, `rho`, `mu` the air's
//! density and viscosity, `Re_p = eps rho d |Ur| / mu` (the paper's definition, §2.2.3).
//!
//! ## Drag: `F = beta_p Ur`, `beta_p` in kg/s
//! - Di Felice (1994): `C_d = (0.63 + 4.8 / sqrt(Re_p))^2`,
//!   `chi = 3.7 - 0.65 exp(-(1.5 - log10 Re_p)^2 / 2)`,
//!   `beta_p = (1/8) C_d rho pi d^2 eps^(2 - chi) |Ur|`.
//! - Gidaspow (1994): for `eps > 0.8` Wen-Yu, `beta_p = V_s (3/4) rho C_D |Ur| eps^(-1.65) / d`
//!   with `C_D = 24 / Re_p (1 + 0.15 Re_p^0.687)` (no 0.44 cap, as CFDEMcoupling); for
//!   `eps <= 0.8` Ergun, `beta_p = V_s (150 phi mu / (eps d^2) + 1.75 rho |Ur| / d)`.
//! - Koch and Hill (2001) in the form of van Buijtenen et al. (2011), CFDEMcoupling's
//!   `KochHill`: `F0 = [1 + 3 sqrt(phi/2) + (135/64) phi ln(phi) + 16.14 phi] /
//!   [1 + 0.681 phi - 8.48 phi^2 + 8.16 phi^3]` for `phi < 0.4`, else `F0 = 10 phi / eps^3`;
//!   `F3 = 0.0673 + 0.212 phi + 0.0232 / eps^5`; `F* = eps (F0 + F3 Re_p / 2)` (Koch and Hill
//!   use the radius in Re); `beta_p = V_s 18 mu eps F* / d^2`.
//! - Schiller and Naumann (1933), a single sphere (`eps` not used): `Re = rho d |Ur| / mu`,
//!   `C_D = 24 / Re (1 + 0.15 Re^0.687)` for `Re < 1000`, 0.44 above;
//!   `beta_p = (1/8) C_D rho pi d^2 |Ur|`.
//!
//! Each law is written with `C_D |Ur|` (or `|Ur| / Re_p = mu / (eps rho d)`) in closed form, so
//! that `|Ur| = 0` gives the finite Stokes-like limit and never `0 / 0`: Schiller-Naumann
//! `3 pi mu d`; Di Felice (`chi -> 3.7`) `2.88 pi mu d eps^(-2.7)`, 4 % below Stokes at `eps = 1`.
//!
//! ## Lift (single-sphere fits; `Re = rho d |Ur| / mu` without `eps`, as the fits were made)
//! - Saffman-Mei (Mei 1992; OpenFOAM's `SaffmanMeiLiftForce`): `Re_w = rho |w_f| d^2 / mu`,
//!   `beta = Re_w / (2 Re)`, `alpha = 0.3314 sqrt(beta)`, `f = (1 - alpha) exp(-0.1 Re) + alpha`
//!   for `Re < 40`, else `f = 0.0524 sqrt(beta Re)`; `C_ld = 6.46 f`,
//!   `C_l = 3 C_ld / (2 pi sqrt(Re_w))`, `F = V_s rho C_l (Ur x w_f)`. Mei's fit covers
//!   `0.005 < beta < 0.4`; outside it the formula is extrapolated.
//! - Magnus, with `Omega = w_f / 2 - w_p`: Rubinow and Keller (1961) for `Re < 0.1`,
//!   `F = pi r^3 rho (Omega x Ur)`; Oesterlé and Bui Dinh (1998) above (fitted to `Re < 140`,
//!   extrapolated beyond): `Re_r = |Omega| d^2 / nu`,
//!   `C_LR = 0.45 + (Re_r / Re - 0.45) exp(-0.05684 Re_r^0.4 Re^0.3)`,
//!   `F = (1/2) rho pi r^2 C_LR |Ur| (Omega x Ur) / |Omega|`. As `Re -> 0` the second tends to
//!   the first.
//!
//! Both lifts are exactly zero when the vorticity (the rotation) or the slip is zero.

use crate::Vec3;
use crate::case::DragModel;

/// The carrier gas as the laws see it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Air {
    pub density_kg_m3: f64,
    pub viscosity_pa_s: f64,
}

impl Air {
    /// The paper's air at 20 °C (Table 3).
    pub const PAPER: Air = Air { density_kg_m3: 1.16, viscosity_pa_s: 18.27e-6 };
}

/// A drag law: the particle drag coefficient `beta_p` (kg/s) with `F_drag = beta_p Ur`.
/// Implemented by zero-sized types so that a loop generic over the law has no per-particle
/// dispatch.
pub trait DragLaw: Send + Sync {
    /// `beta_p` (kg/s) for slip `slip_m_s` (`u_f - u_p`), diameter `diameter_m`, fluid fraction
    /// `fluid_fraction` in (0, 1]. Finite for zero slip.
    fn coefficient_kg_s(slip_m_s: &Vec3, diameter_m: f64, fluid_fraction: f64, air: &Air) -> f64;
}

/// Di Felice (1994), the paper's (and the case file's default) law.
pub struct DiFelice;
/// Gidaspow (1994): Wen-Yu above `eps = 0.8`, Ergun at and below.
pub struct Gidaspow;
/// Koch and Hill (2001) in the form of van Buijtenen et al. (2011).
pub struct KochHill;
/// Schiller and Naumann (1933): a single sphere, no dependence on `eps`.
pub struct SchillerNaumann;

/// The fluid fraction at and below which Gidaspow's law switches from Wen-Yu to Ergun.
pub const GIDASPOW_SWITCH_FLUID_FRACTION: f64 = 0.8;

/// `Re_p = eps rho d |Ur| / mu`.
pub fn particle_reynolds(slip_speed_m_s: f64, diameter_m: f64, fluid_fraction: f64, air: &Air) -> f64 {
    fluid_fraction * air.density_kg_m3 * diameter_m * slip_speed_m_s / air.viscosity_pa_s
}

fn sphere_volume_m3(diameter_m: f64) -> f64 {
    std::f64::consts::PI * diameter_m.powi(3) / 6.0
}

impl DragLaw for DiFelice {
    fn coefficient_kg_s(slip_m_s: &Vec3, d: f64, eps: f64, air: &Air) -> f64 {
        let speed = slip_m_s.norm();
        let re = particle_reynolds(speed, d, eps, air);
        // C_d |Ur| = (0.63 sqrt|Ur| + 4.8 sqrt(|Ur| / Re_p))^2, |Ur| / Re_p = mu / (eps rho d)
        let speed_over_re = air.viscosity_pa_s / (eps * air.density_kg_m3 * d);
        let cd_speed = (0.63 * speed.sqrt() + 4.8 * speed_over_re.sqrt()).powi(2);
        // chi -> 3.7 as Re_p -> 0 (log10 -> -inf)
        let chi = if re > 0.0 { 3.7 - 0.65 * (-(1.5 - re.log10()).powi(2) / 2.0).exp() } else { 3.7 };
        0.125 * cd_speed * air.density_kg_m3 * std::f64::consts::PI * d * d * eps.powf(2.0 - chi)
    }
}

impl DragLaw for Gidaspow {
    fn coefficient_kg_s(slip_m_s: &Vec3, d: f64, eps: f64, air: &Air) -> f64 {
        let speed = slip_m_s.norm();
        let (rho, mu) = (air.density_kg_m3, air.viscosity_pa_s);
        let beta_volume = if eps > GIDASPOW_SWITCH_FLUID_FRACTION {
            let re = particle_reynolds(speed, d, eps, air);
            // C_D |Ur| = 24 mu / (eps rho d) (1 + 0.15 Re_p^0.687)
            let cd_speed = 24.0 * mu / (eps * rho * d) * (1.0 + 0.15 * re.powf(0.687));
            0.75 * rho * cd_speed * eps.powf(-1.65) / d
        } else {
            150.0 * (1.0 - eps) * mu / (eps * d * d) + 1.75 * rho * speed / d
        };
        sphere_volume_m3(d) * beta_volume
    }
}

impl DragLaw for KochHill {
    fn coefficient_kg_s(slip_m_s: &Vec3, d: f64, eps: f64, air: &Air) -> f64 {
        let re = particle_reynolds(slip_m_s.norm(), d, eps, air);
        let phi = 1.0 - eps;
        let f0 = if phi < 0.4 {
            // phi ln(phi) -> 0 as phi -> 0
            let phi_ln_phi = if phi > 0.0 { phi * phi.ln() } else { 0.0 };
            (1.0 + 3.0 * (phi / 2.0).sqrt() + 135.0 / 64.0 * phi_ln_phi + 16.14 * phi)
                / (1.0 + 0.681 * phi - 8.48 * phi * phi + 8.16 * phi.powi(3))
        } else {
            10.0 * phi / eps.powi(3)
        };
        let f3 = 0.0673 + 0.212 * phi + 0.0232 / eps.powi(5);
        let f_star = eps * (f0 + 0.5 * f3 * re);
        sphere_volume_m3(d) * 18.0 * air.viscosity_pa_s * eps * f_star / (d * d)
    }
}

impl DragLaw for SchillerNaumann {
    fn coefficient_kg_s(slip_m_s: &Vec3, d: f64, _eps: f64, air: &Air) -> f64 {
        let speed = slip_m_s.norm();
        let re = particle_reynolds(speed, d, 1.0, air);
        let cd_speed = if re < 1000.0 {
            24.0 * air.viscosity_pa_s / (air.density_kg_m3 * d) * (1.0 + 0.15 * re.powf(0.687))
        } else {
            0.44 * speed
        };
        0.125 * cd_speed * air.density_kg_m3 * std::f64::consts::PI * d * d
    }
}

/// `beta_p` (kg/s) of the law `model`: one `match` per call, for use outside particle loops
/// (the exchange matches once and runs a loop generic over [`DragLaw`]).
pub fn drag_coefficient_kg_s(model: DragModel, slip_m_s: &Vec3, diameter_m: f64, fluid_fraction: f64, air: &Air) -> f64 {
    match model {
        DragModel::DiFelice => DiFelice::coefficient_kg_s(slip_m_s, diameter_m, fluid_fraction, air),
        DragModel::Gidaspow => Gidaspow::coefficient_kg_s(slip_m_s, diameter_m, fluid_fraction, air),
        DragModel::KochHill => KochHill::coefficient_kg_s(slip_m_s, diameter_m, fluid_fraction, air),
        DragModel::SchillerNaumann => SchillerNaumann::coefficient_kg_s(slip_m_s, diameter_m, fluid_fraction, air),
    }
}

/// Saffman-Mei shear lift (N) for slip `slip_m_s` and fluid vorticity `vorticity_per_s` at the
/// particle (module doc). Zero when either is zero.
pub fn saffman_mei_lift_n(slip_m_s: &Vec3, vorticity_per_s: &Vec3, diameter_m: f64, air: &Air) -> Vec3 {
    let (speed, w) = (slip_m_s.norm(), vorticity_per_s.norm());
    if speed == 0.0 || w == 0.0 {
        return Vec3::zeros();
    }
    let (rho, mu, d) = (air.density_kg_m3, air.viscosity_pa_s, diameter_m);
    let re = rho * d * speed / mu;
    let re_w = rho * w * d * d / mu;
    let beta = re_w / (2.0 * re);
    let alpha = 0.3314 * beta.sqrt();
    let f = if re < 40.0 { (1.0 - alpha) * (-0.1 * re).exp() + alpha } else { 0.0524 * (beta * re).sqrt() };
    let c_ld = 6.46 * f;
    let c_l = 3.0 * c_ld / (2.0 * std::f64::consts::PI * re_w.sqrt());
    slip_m_s.cross(vorticity_per_s) * (sphere_volume_m3(d) * rho * c_l)
}

/// Below this `Re = rho d |Ur| / mu` the Magnus lift is Rubinow-Keller's, above it Oesterlé and
/// Bui Dinh's.
pub const RUBINOW_KELLER_MAX_REYNOLDS: f64 = 0.1;

/// Magnus (rotation) lift (N) for slip `slip_m_s`, fluid vorticity `vorticity_per_s` and particle
/// spin `spin_rad_s` (module doc). Zero when `Omega = w_f / 2 - w_p` or the slip is zero.
pub fn magnus_lift_n(slip_m_s: &Vec3, vorticity_per_s: &Vec3, spin_rad_s: &Vec3, diameter_m: f64, air: &Air) -> Vec3 {
    let omega = vorticity_per_s * 0.5 - spin_rad_s;
    let (speed, omega_norm) = (slip_m_s.norm(), omega.norm());
    if speed == 0.0 || omega_norm == 0.0 {
        return Vec3::zeros();
    }
    let (rho, mu, d) = (air.density_kg_m3, air.viscosity_pa_s, diameter_m);
    let r = 0.5 * d;
    let re = rho * d * speed / mu;
    let turn = omega.cross(slip_m_s);
    if re < RUBINOW_KELLER_MAX_REYNOLDS {
        turn * (std::f64::consts::PI * r.powi(3) * rho)
    } else {
        let re_r = omega_norm * d * d * rho / mu;
        let c_lr = 0.45 + (re_r / re - 0.45) * (-0.05684 * re_r.powf(0.4) * re.powf(0.3)).exp();
        turn * (0.5 * rho * std::f64::consts::PI * r * r * c_lr * speed / omega_norm)
    }
}
