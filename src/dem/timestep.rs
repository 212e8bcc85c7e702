//! Time-step limits of soft-sphere DEM.
//!
//! - Rayleigh time (the time a Rayleigh surface wave needs to cross a sphere; Li et al. 2005,
//!   the EDEM/LIGGGHTS rule): `T_R = π R sqrt(ρ/G) / (0.1631 ν + 0.8766)`, `G = E / (2(1+ν))`,
//!   taken at the smallest radius.
//! - Hertz contact time at impact speed v (Johnson 1985, §11.4):
//!   `δ_max = (15 m* v² / (16 E* sqrt(R*)))^{2/5}`, `t_c = 2.94328 δ_max / v`,
//!   taken for two of the smallest spheres at the maximum expected speed (the shortest contact).
//!
//! The paper (§2.2.2) takes dt_DEM ≈ 20% of both; the recommended step here is
//! `safety_fraction × min(T_R, t_c)`.

use std::f64::consts::PI;

use super::contact::{Material, MaterialTable};
use super::particles::ParticleSet;
use super::pipeline::{DemError, DemParams};
use super::walls::WallSet;

/// Rayleigh time of a sphere of radius `radius_m` (s).
pub fn rayleigh_time_s(radius_m: f64, density_kg_m3: f64, material: &Material) -> f64 {
    let nu = material.poisson_ratio;
    let shear_modulus = material.young_modulus_pa / (2.0 * (1.0 + nu));
    PI * radius_m * (density_kg_m3 / shear_modulus).sqrt() / (0.1631 * nu + 0.8766)
}

/// Hertz maximum overlap (m) of an elastic impact at normal speed `speed_m_s`.
pub fn hertz_max_overlap_m(
    effective_mass_kg: f64,
    effective_radius_m: f64,
    effective_young_modulus_pa: f64,
    speed_m_s: f64,
) -> f64 {
    (15.0 * effective_mass_kg * speed_m_s * speed_m_s
        / (16.0 * effective_young_modulus_pa * effective_radius_m.sqrt()))
    .powf(0.4)
}

/// Hertz contact duration (s) of an elastic impact at normal speed `speed_m_s`.
pub fn hertz_contact_time_s(
    effective_mass_kg: f64,
    effective_radius_m: f64,
    effective_young_modulus_pa: f64,
    speed_m_s: f64,
) -> f64 {
    2.94328
        * hertz_max_overlap_m(
            effective_mass_kg,
            effective_radius_m,
            effective_young_modulus_pa,
            speed_m_s,
        )
        / speed_m_s
}

/// Both limits and the recommended step.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TimeStepEstimate {
    pub rayleigh_time_s: f64,
    pub hertz_time_s: f64,
    pub recommended_dt_s: f64,
}

/// Time-step limits for particles of radius `min_radius_m` and density `density_kg_m3` made of
/// material `particle_material`, colliding at up to `max_speed_m_s` with each other and with walls
/// of material `wall_material` (the shorter of the two contact times is reported).
pub fn estimate_time_step(
    materials: &MaterialTable,
    particle_material: usize,
    wall_material: usize,
    min_radius_m: f64,
    density_kg_m3: f64,
    max_speed_m_s: f64,
    safety_fraction: f64,
) -> TimeStepEstimate {
    let t_r = rayleigh_time_s(
        min_radius_m,
        density_kg_m3,
        materials.material(particle_material),
    );
    let mass = density_kg_m3 * 4.0 / 3.0 * PI * min_radius_m.powi(3);
    let pp = materials
        .pair(particle_material, particle_material)
        .effective_young_modulus_pa;
    let pw = materials
        .pair(particle_material, wall_material)
        .effective_young_modulus_pa;
    let t_pp = hertz_contact_time_s(mass / 2.0, min_radius_m / 2.0, pp, max_speed_m_s);
    let t_pw = hertz_contact_time_s(mass, min_radius_m, pw, max_speed_m_s);
    let t_h = t_pp.min(t_pw);
    TimeStepEstimate {
        rayleigh_time_s: t_r,
        hertz_time_s: t_h,
        recommended_dt_s: safety_fraction * t_r.min(t_h),
    }
}

/// Time-step limits of an actual scene: the Rayleigh time of every particle (its own radius,
/// density from mass and radius, material) and the Hertz time at `max_speed_m_s` of every particle
/// against an equal particle and against every wall material; the smallest of each is reported.
/// `params.dt_s` above `max_fraction × min(T_R, t_H)` is refused with both times in the message
/// (the check a case gets before it runs; the paper's rule is 0.2).
pub fn check_time_step(
    particles: &ParticleSet,
    walls: &WallSet,
    params: &DemParams,
    max_speed_m_s: f64,
    max_fraction: f64,
) -> Result<TimeStepEstimate, DemError> {
    let materials = &params.materials;
    let (mut t_r, mut t_h) = (f64::INFINITY, f64::INFINITY);
    for i in 0..particles.len() {
        let (r, m, mat) = (
            particles.radius[i],
            particles.mass[i],
            particles.material[i],
        );
        if mat >= materials.len() {
            return Err(DemError::UnknownMaterial {
                id: particles.id[i],
                material: mat,
                materials: materials.len(),
            });
        }
        let density = m / (4.0 / 3.0 * PI * r.powi(3));
        t_r = t_r.min(rayleigh_time_s(r, density, materials.material(mat)));
        let e_pp = materials.pair(mat, mat).effective_young_modulus_pa;
        t_h = t_h.min(hertz_contact_time_s(0.5 * m, 0.5 * r, e_pp, max_speed_m_s));
        for w in &walls.walls {
            let e_pw = materials.pair(mat, w.material).effective_young_modulus_pa;
            t_h = t_h.min(hertz_contact_time_s(m, r, e_pw, max_speed_m_s));
        }
    }
    let estimate = TimeStepEstimate {
        rayleigh_time_s: t_r,
        hertz_time_s: t_h,
        recommended_dt_s: 0.2 * t_r.min(t_h),
    };
    let limit = max_fraction * t_r.min(t_h);
    if params.dt_s.is_nan() || params.dt_s > limit {
        return Err(DemError::TimeStepTooLarge {
            dt_s: params.dt_s,
            rayleigh_time_s: t_r,
            hertz_time_s: t_h,
            max_fraction,
        });
    }
    Ok(estimate)
}
