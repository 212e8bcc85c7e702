//! Diagnostics: outlet crossings, emitted mass, mass flow, pressure drop, flow rate, collision
//! statistics, the paper's eq. (3) averages, probes and spectra. Filled as the solver stages land.
//!
//! ## Outlet crossings ([`OutletMonitor`])
//!
//! The fluid domain is the device's fluid region cut by its domain box
//! ([`Device::fluid`](crate::geometry::Device::fluid): negative inside). After every DEM step a
//! carrier whose *centre* is outside it (`fluid(x) > 0`) has left the domain, through the
//! boundary whose patch label `fluid(x)` reports at that point (the nearest surface: the one
//! crossed, the step being far shorter than the device's features). It is removed from the DEM
//! ([`ParticleSet::retain`]) and tallied:
//! - through a patch of kind `outlet` (the rig's +y face `outlet`; for an STL device every patch
//!   listed in `geometry.stl.outlets`): **emitted**, its mass added to the emitted mass;
//! - through any other boundary (an inlet, or a wall it tunnelled through): **lost**, counted
//!   apart (mass, count and the patch names), never emitted.
//!
//! So `emitted + lost + remaining = inserted`, particle for particle. A crossing is stamped with
//! the time at the end of the step that carried the centre out: the exact crossing time lies in
//! that step, `(t - dt, t]`.
//!
//! Cost: `fluid(x)` is not evaluated for every particle every step. Each particle keeps the
//! position of its last check and its clearance there, `-fluid(x)`; the clearance is a lower
//! bound on the distance to the domain boundary (exact for boxes and meshes, a lower bound for
//! the rig's CSG union), so while a particle has moved less than its clearance it cannot have
//! left, and it is checked again only once it has (a carrier resting in the cup, touching a
//! wall, has a clearance of about its radius and is almost never re-checked).
//!
//! The outlet mass flow of an output interval is the emitted mass of the interval over its
//! length ([`OutletMonitor::take_interval`]), so its integral over the series (rows times their
//! intervals) is the emitted mass, to round-off.

pub mod carriers;
pub mod estimate;
pub mod relaxation;

use crate::Vec3;
use crate::dem::{ParticleId, ParticleSet};
use crate::geometry::{Device, PatchId, PatchKind};

/// One carrier that left the fluid domain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Crossing {
    pub id: ParticleId,
    /// End of the DEM step in which the centre left, s.
    pub time_s: f64,
    /// Patch label of the boundary crossed.
    pub patch: PatchId,
    pub mass_kg: f64,
    /// Centre when found outside, m.
    pub position: Vec3,
    pub velocity: Vec3,
    /// Through an outlet patch (else lost).
    pub emitted: bool,
}

/// Running totals of the crossings.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct OutletTotals {
    pub emitted_mass_kg: f64,
    pub emitted_particles: u64,
    pub lost_mass_kg: f64,
    pub lost_particles: u64,
    /// Time of the first emission, s.
    pub first_emission_s: Option<f64>,
}

/// What one output interval emitted.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct OutletInterval {
    /// Mass emitted in the interval, kg.
    pub emitted_mass_kg: f64,
    /// `emitted_mass_kg` over the interval's length, kg/s (0 for an interval of no length).
    pub mass_flow_kg_s: f64,
}

/// Finds the carriers that left the domain, removes them and tallies them (module doc).
#[derive(Debug, Clone)]
pub struct OutletMonitor {
    /// Per patch id: whether it is an outlet.
    outlet: Vec<bool>,
    /// Per patch id: its name (for the report of losses).
    names: Vec<String>,
    /// Per particle (storage order, ids): position of the last check and clearance there.
    ids: Vec<ParticleId>,
    checked_at: Vec<Vec3>,
    clearance_m: Vec<f64>,
    pub totals: OutletTotals,
    /// Every crossing, in order.
    pub crossings: Vec<Crossing>,
    /// Start of the current output interval: its time and the emitted mass then.
    interval_start_s: f64,
    interval_start_emitted_kg: f64,
    /// The interval that ended last.
    pub last_interval: OutletInterval,
    /// `fluid(x)` evaluations so far (the cost of the monitor).
    pub evaluations: u64,
}

impl OutletMonitor {
    pub fn new(device: &Device) -> Self {
        Self {
            outlet: device.patches.iter().map(|p| p.kind == PatchKind::Outlet).collect(),
            names: device.patches.iter().map(|p| p.name.clone()).collect(),
            ids: Vec::new(),
            checked_at: Vec::new(),
            clearance_m: Vec::new(),
            totals: OutletTotals::default(),
            crossings: Vec::new(),
            interval_start_s: 0.0,
            interval_start_emitted_kg: 0.0,
            last_interval: OutletInterval::default(),
            evaluations: 0,
        }
    }

    /// Name of a patch id (`patch <id>` when the device has no such patch).
    pub fn patch_name(&self, patch: PatchId) -> String {
        self.names.get(patch as usize).cloned().unwrap_or_else(|| format!("patch {patch}"))
    }

    /// Whether a patch id is an outlet.
    pub fn is_outlet(&self, patch: PatchId) -> bool {
        self.outlet.get(patch as usize).copied().unwrap_or(false)
    }

    /// After a DEM step ending at `time_s`: removes every carrier whose centre is outside the
    /// fluid domain and tallies it; returns how many left.
    pub fn remove_departed(&mut self, particles: &mut ParticleSet, time_s: f64, device: &Device) -> usize {
        if self.ids != particles.id {
            self.realign(particles);
        }
        let n = particles.len();
        let mut leaving: Vec<usize> = Vec::new();
        for i in 0..n {
            let x = particles.position[i];
            // Not further than its clearance from where it was last seen inside: still inside.
            if (x - self.checked_at[i]).norm() < self.clearance_m[i] {
                continue;
            }
            self.evaluations += 1;
            let s = device.fluid(&x);
            if s.distance_m > 0.0 || !s.distance_m.is_finite() {
                leaving.push(i);
                let emitted = self.is_outlet(s.patch);
                let mass_kg = particles.mass[i];
                self.crossings.push(Crossing {
                    id: particles.id[i],
                    time_s,
                    patch: s.patch,
                    mass_kg,
                    position: x,
                    velocity: particles.velocity[i],
                    emitted,
                });
                let t = &mut self.totals;
                if emitted {
                    t.emitted_mass_kg += mass_kg;
                    t.emitted_particles += 1;
                    t.first_emission_s.get_or_insert(time_s);
                } else {
                    t.lost_mass_kg += mass_kg;
                    t.lost_particles += 1;
                }
            } else {
                self.checked_at[i] = x;
                self.clearance_m[i] = -s.distance_m;
            }
        }
        if leaving.is_empty() {
            return 0;
        }
        let mut flags = vec![true; n];
        for &i in &leaving {
            flags[i] = false;
        }
        particles.retain(|i| flags[i]);
        let mut i = 0;
        self.checked_at.retain(|_| {
            i += 1;
            flags[i - 1]
        });
        let mut i = 0;
        self.clearance_m.retain(|_| {
            i += 1;
            flags[i - 1]
        });
        self.ids.clone_from(&particles.id);
        leaving.len()
    }

    /// The particle set changed other than by this monitor (added particles, a fresh bed):
    /// every particle is checked at its next call.
    fn realign(&mut self, particles: &ParticleSet) {
        self.ids.clone_from(&particles.id);
        self.checked_at.clone_from(&particles.position);
        self.clearance_m = vec![f64::NEG_INFINITY; particles.len()];
    }

    /// Ends the output interval at `time_s` (and starts the next): its emitted mass and mass
    /// flow, also kept as [`OutletMonitor::last_interval`].
    pub fn take_interval(&mut self, time_s: f64) -> OutletInterval {
        let emitted = self.totals.emitted_mass_kg - self.interval_start_emitted_kg;
        let length = time_s - self.interval_start_s;
        let interval = OutletInterval { emitted_mass_kg: emitted, mass_flow_kg_s: if length > 0.0 { emitted / length } else { 0.0 } };
        self.interval_start_s = time_s;
        self.interval_start_emitted_kg = self.totals.emitted_mass_kg;
        self.last_interval = interval;
        interval
    }

    /// `name: count` of the lost carriers per patch, in patch order (for summary.json).
    pub fn lost_by_patch(&self) -> Vec<(String, u64)> {
        let mut counts = vec![0u64; self.names.len().max(1)];
        let mut other = 0u64;
        for c in self.crossings.iter().filter(|c| !c.emitted) {
            match counts.get_mut(c.patch as usize) {
                Some(n) => *n += 1,
                None => other += 1,
            }
        }
        let mut out: Vec<(String, u64)> =
            counts.iter().enumerate().filter(|(_, n)| **n > 0).map(|(p, n)| (self.patch_name(p as PatchId), *n)).collect();
        if other > 0 {
            out.push(("unknown".into(), other));
        }
        out
    }
}

/// The time at which the emitted mass first reached `fraction` of `dose_kg` (the crossing that
/// took it there), if it did.
pub fn time_to_emitted_fraction(m: &OutletMonitor, dose_kg: f64, fraction: f64) -> Option<f64> {
    let mut emitted = 0.0;
    m.crossings.iter().filter(|c| c.emitted).find_map(|c| {
        emitted += c.mass_kg;
        (emitted >= fraction * dose_kg).then_some(c.time_s)
    })
}

/// The outlet keys of summary.json: emitted mass (kg and mg) and particles, the emitted fraction
/// of `dose_kg` (the bed handed to the run), the first emission time and the times to 10, 50 and
/// 90 % of the dose emitted, the mean speed of the emitted carriers where they crossed the
/// outlet, the lost mass and particles with the patches they left through, and the monitor's
/// `fluid(x)` evaluations.
pub fn summarise_outlet(m: &OutletMonitor, dose_kg: f64, s: &mut crate::io::Summary) {
    let t = &m.totals;
    for (key, f) in [("time_to_10_percent_emitted_s", 0.1), ("time_to_50_percent_emitted_s", 0.5), ("time_to_90_percent_emitted_s", 0.9)] {
        s.set(key, time_to_emitted_fraction(m, dose_kg, f).map_or(serde_json::Value::Null, Into::into));
    }
    let speeds: Vec<f64> = m.crossings.iter().filter(|c| c.emitted).map(|c| c.velocity.norm()).collect();
    let mean_speed = if speeds.is_empty() { serde_json::Value::Null } else { (speeds.iter().sum::<f64>() / speeds.len() as f64).into() };
    s.set("emitted_mean_outlet_speed_m_s", mean_speed);
    s.set("emitted_mass_kg", t.emitted_mass_kg);
    s.set("emitted_mass_mg", t.emitted_mass_kg * 1e6);
    s.set("emitted_particles", t.emitted_particles);
    s.set("emitted_fraction", if dose_kg > 0.0 { serde_json::Value::from(t.emitted_mass_kg / dose_kg) } else { serde_json::Value::Null });
    s.set("first_emission_time_s", t.first_emission_s.map_or(serde_json::Value::Null, Into::into));
    s.set("lost_mass_kg", t.lost_mass_kg);
    s.set("lost_particles", t.lost_particles);
    let by_patch: serde_json::Map<String, serde_json::Value> = m.lost_by_patch().into_iter().map(|(k, n)| (k, n.into())).collect();
    s.set("lost_particles_by_patch", serde_json::Value::Object(by_patch));
    s.set("outlet_checks", m.evaluations);
}

/// Columns of `crossings.csv` (one row per carrier that left the domain, in order).
pub const CROSSINGS_COLUMNS: [&str; 11] =
    ["id", "time_s", "patch", "emitted", "mass_kg", "x_m", "y_m", "z_m", "vx_m_s", "vy_m_s", "vz_m_s"];

/// Writes `crossings.csv`: id, the step-end time of the crossing, the patch name, 1 when
/// emitted (0 lost), mass, and the centre and velocity when found outside (SI, shortest
/// round-trip decimals).
pub fn write_crossings_csv(path: &std::path::Path, m: &OutletMonitor) -> Result<(), String> {
    let err = |e: csv::Error| format!("{}: {e}", path.display());
    let mut w = csv::Writer::from_path(path).map_err(err)?;
    w.write_record(CROSSINGS_COLUMNS).map_err(err)?;
    for c in &m.crossings {
        let (x, v) = (c.position, c.velocity);
        let rec = [
            c.id.to_string(),
            c.time_s.to_string(),
            m.patch_name(c.patch),
            u8::from(c.emitted).to_string(),
            c.mass_kg.to_string(),
            x.x.to_string(),
            x.y.to_string(),
            x.z.to_string(),
            v.x.to_string(),
            v.y.to_string(),
            v.z.to_string(),
        ];
        w.write_record(&rec).map_err(err)?;
    }
    w.flush().map_err(|e| format!("{}: {e}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::dem::SphereSpec;
    use crate::geometry::{GeometryConfig, build};

    fn rig() -> Device {
        build(&GeometryConfig::default(), std::path::Path::new(".")).expect("the default rig")
    }

    /// Law: a centre past the rig's +y face is emitted, one past the -x face (inlet_1) is lost,
    /// one inside stays; the masses and counts add up exactly (each is one particle's mass).
    #[test]
    fn crossings_are_classified_by_the_patch_crossed() {
        let device = rig();
        let mut p = ParticleSet::new();
        let d = device.domain;
        let inside = Vec3::new(0.0, 20e-3, 0.0);
        let out_top = Vec3::new(0.0, d.max.y + 1e-5, 0.0);
        let out_inlet = Vec3::new(d.min.x - 1e-5, 2e-3, 6.25e-3);
        for x in [inside, out_top, out_inlet] {
            p.add_sphere(SphereSpec::at_rest(x, 150e-6, 1500.0, 0));
        }
        let m = p.mass[0];
        let mut mon = OutletMonitor::new(&device);
        assert_eq!(mon.remove_departed(&mut p, 1e-3, &device), 2);
        assert_eq!(p.id, vec![0]);
        assert_eq!((mon.totals.emitted_particles, mon.totals.lost_particles), (1, 1));
        assert_eq!((mon.totals.emitted_mass_kg, mon.totals.lost_mass_kg), (m, m));
        assert_eq!(mon.totals.first_emission_s, Some(1e-3));
        assert_eq!(mon.lost_by_patch(), vec![("inlet_1".to_string(), 1)]);
        assert_eq!(mon.patch_name(mon.crossings[0].patch), "outlet");
        // The survivor, moved less than its clearance, is not evaluated again.
        let before = mon.evaluations;
        p.position[0].y += 1e-4;
        assert_eq!(mon.remove_departed(&mut p, 2e-3, &device), 0);
        assert_eq!(mon.evaluations, before);
        let i = mon.take_interval(2e-3);
        assert_eq!(i.emitted_mass_kg, m);
        assert_eq!(i.mass_flow_kg_s, m / 2e-3);
        assert_eq!(mon.take_interval(3e-3).mass_flow_kg_s, 0.0);
    }
}
