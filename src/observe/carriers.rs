//! Observations of the carriers in the air (paper §3.4–3.5, Fig. 16):
//!
//! - the paper's eq. (3) averages, weighted by the solid fraction:
//!   `<x> = ∫ phi x dV / ∫ phi dV`. With the particle volume deposited on the grid, the integral
//!   of `phi x` is, to the deposition kernel's accuracy, the sum over carriers of `V_p x(x_p)`,
//!   so `<x> = sum_p V_p x_p / sum_p V_p`: the slip speed `|u_f - u_p|` at each carrier (the air
//!   velocity it sees, from the coupling) and k at its centre;
//! - the carrier mass left in the dose cup (the test rig's cup: below the chamber floor, y < 0);
//! - the tangential and axial speed of the carriers against the axial position (`y` along the
//!   pipe axis through x = z = 0, bins of [`PROFILE_BIN_M`]), accumulated over the output rows
//!   and written as `carrier_speed_profile.csv`.

use crate::Vec3;
use crate::dem::ParticleSet;

/// Width of the axial bins of the speed profile, m.
pub const PROFILE_BIN_M: f64 = 1e-3;

/// The eq. (3) averages of the carriers: `(slip speed, k)` weighted by particle volume, from
/// the air velocity carrier `i` sees (`fluid_velocity(i)`) and `k` at a point. `None` without
/// carriers.
pub fn solid_weighted_averages(particles: &ParticleSet, fluid_velocity: impl Fn(usize) -> Vec3, k_at: impl Fn(&Vec3) -> f64) -> Option<(f64, f64)> {
    if particles.is_empty() {
        return None;
    }
    let (mut w, mut slip, mut k) = (0.0, 0.0, 0.0);
    for i in 0..particles.len() {
        let v = particles.radius[i].powi(3);
        w += v;
        slip += v * (fluid_velocity(i) - particles.velocity[i]).norm();
        k += v * k_at(&particles.position[i]);
    }
    Some((slip / w, k / w))
}

/// Carrier mass below the chamber floor (y < 0: the test rig's dose cup), kg.
pub fn cup_mass_kg(particles: &ParticleSet) -> f64 {
    (0..particles.len()).filter(|&i| particles.position[i].y < 0.0).map(|i| particles.mass[i]).sum()
}

/// Mean tangential (about the y axis) and axial (y) speed of the carriers per axial bin, over
/// every recorded row.
#[derive(Debug, Clone, Default)]
pub struct SpeedProfile {
    /// Per bin `k` (centre `(k + 1/2) PROFILE_BIN_M + y_min`): samples, sum of tangential speed,
    /// sum of axial velocity.
    bins: std::collections::BTreeMap<i64, (u64, f64, f64)>,
}

impl SpeedProfile {
    /// Adds every carrier of `particles` (one sample each).
    pub fn record(&mut self, particles: &ParticleSet) {
        for i in 0..particles.len() {
            let (x, v) = (particles.position[i], particles.velocity[i]);
            let r = (x.x * x.x + x.z * x.z).sqrt();
            // the tangential unit vector about +y at (x, z): (z, 0, -x) / r
            let tangential = if r > 0.0 { (v.x * x.z - v.z * x.x) / r } else { 0.0 };
            let e = self.bins.entry((x.y / PROFILE_BIN_M).floor() as i64).or_default();
            e.0 += 1;
            e.1 += tangential.abs();
            e.2 += v.y;
        }
    }

    /// Writes `y_mm, samples, mean_tangential_speed_m_s, mean_axial_velocity_m_s` per bin.
    pub fn write_csv(&self, path: &std::path::Path) -> Result<(), String> {
        let err = |e: csv::Error| format!("{}: {e}", path.display());
        let mut w = csv::Writer::from_path(path).map_err(err)?;
        w.write_record(["y_mm", "samples", "mean_tangential_speed_m_s", "mean_axial_velocity_m_s"]).map_err(err)?;
        for (k, (n, vt, vy)) in &self.bins {
            let y_mm = (*k as f64 + 0.5) * PROFILE_BIN_M * 1e3;
            let n_f = *n as f64;
            w.write_record([y_mm.to_string(), n.to_string(), (vt / n_f).to_string(), (vy / n_f).to_string()]).map_err(err)?;
        }
        w.flush().map_err(|e| format!("{}: {e}", path.display()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::SphereSpec;

    /// Law: the eq. (3) weights are the particle volumes: a particle twice the radius counts 8
    /// times; a carrier turning about the axis at speed s reads s tangentially and 0 axially.
    #[test]
    fn averages_weigh_by_volume_and_the_profile_reads_the_swirl() {
        let mut p = ParticleSet::new();
        p.add_sphere(SphereSpec::at_rest(Vec3::new(1e-3, -1e-4, 0.0), 1e-4, 1500.0, 0));
        p.add_sphere(SphereSpec::at_rest(Vec3::new(0.0, 5e-4, 1e-3), 2e-4, 1500.0, 0));
        let air = [Vec3::new(9.0, 0.0, 0.0), Vec3::new(0.0, 0.0, 0.0)];
        p.velocity[1] = Vec3::new(-3.0, 0.0, 0.0);
        let (slip, k) = solid_weighted_averages(&p, |i| air[i], |x| if x.y < 0.0 { 1.0 } else { 10.0 }).unwrap();
        assert!((slip - (9.0 + 8.0 * 3.0) / 9.0).abs() < 1e-12, "{slip}");
        assert!((k - (1.0 + 80.0) / 9.0).abs() < 1e-12, "{k}");
        assert!((cup_mass_kg(&p) - p.mass[0]).abs() == 0.0);
        let mut prof = SpeedProfile::default();
        prof.record(&p);
        let (n, vt, vy) = prof.bins[&0];
        assert_eq!(n, 1);
        assert!((vt - 3.0).abs() < 1e-12 && vy == 0.0, "{vt} {vy}");
    }
}
